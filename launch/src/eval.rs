//! `graspline eval ...`: each model against the simulator's truth.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, bail};
use graspline_closing::net::ClosingModel;
use graspline_geometry::GripperGeometry;
use graspline_lifting::net::LiftingModel;
use graspline_lowering::bits::TipTable;
use graspline_lowering::elm::{Elm, default_model_path};
use graspline_lowering::eval::{EvalPatch, Method, evaluate, truth_grid};
use graspline_lowering::search::{Optimiser, SearchConfig};
use graspline_nets::mirror::{Mirror, SERVED_VIEWS};
use graspline_sim::dataset::{
    DatasetKind, DatasetSpec, PhysicsWorld, lowering_test_patches, write_dataset,
};
use indicatif::{ProgressBar, ProgressStyle};

#[derive(clap::Subcommand)]
pub enum EvalCommand {
    /// The Lowering Model (GDE3, NSGA-II, NSGA-III) and the exact twin
    /// against grid search, on clean and noisy patches.
    Lowering(LoweringArgs),
    /// The Closing network on the closing dataset's test split.
    Closing(ClosingArgs),
    /// The Lifting network on the simulator's images after closing and on
    /// the Closing network's predictions.
    Lifting(LiftingArgs),
    /// The chain end to end on new parts (the paper's Overall Model),
    /// judged by the simulator on each part's exact outline.
    Overall(crate::overall::OverallArgs),
}

/// Which test set an eval scores.
#[derive(clap::Args)]
pub struct TestSetArgs {
    /// The dataset (`graspline sim dataset --kind closing|lifting --out
    /// DIR`); without it, a test set of `--world` is made first
    /// (`--n-test` samples of `--test-families`' parts, seed `--seed`) and
    /// scored.
    #[arg(long)]
    data: Option<PathBuf>,
    /// The world the test set is drawn from: `presets` (the materials at
    /// 5 mm, 2 N, the presets' friction) or `wide` (1-200 N per tip, 1-20
    /// mm plates up to 1 kg, friction drawn); with `--data`, the set's
    /// manifest must name it.
    #[arg(long)]
    world: Option<PhysicsWorld>,
    /// Families of the test parts made without `--data`.
    #[arg(long, default_value = "training")]
    test_families: graspline_sim::Families,
    /// Samples of the test set made without `--data` (default: the
    /// paper's test sizes, 5,000 for Closing and 2,000 for Lifting).
    #[arg(long)]
    n_test: Option<usize>,
    /// Seed of the test set made without `--data`.
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

#[derive(clap::Args)]
pub struct ClosingArgs {
    #[command(flatten)]
    set: TestSetArgs,
    /// The weights (default: the committed model).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Most samples scored.
    #[arg(long, default_value_t = usize::MAX)]
    limit: usize,
    /// The split to score: `train` scores the first `--limit` training
    /// samples (validation parts among them), to tell a network that
    /// cannot fit its own samples from one that does not generalise.
    #[arg(long, default_value = "test", value_parser = ["test", "train"])]
    split: String,
    /// A PNG of examples: input | prediction | simulator, one row each.
    #[arg(long)]
    png: Option<PathBuf>,
    /// Mirror images each network's prediction averages over (1 to 4: the
    /// first of identity, x, y, both; default as the stage serves: 2 for
    /// the first network, 1 for its refiner).
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=4))]
    mirrors: Option<u8>,
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
pub struct LiftingArgs {
    #[command(flatten)]
    set: TestSetArgs,
    /// The Lifting weights (default: the committed model).
    #[arg(long)]
    model: Option<PathBuf>,
    /// The Closing weights whose predictions it is also scored on.
    #[arg(long)]
    closing_model: Option<PathBuf>,
    /// Mirror images each prediction of both networks averages over (1 to
    /// 4: the first of identity, x, y, both; default: each network's as
    /// the stages serve).
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=4))]
    mirrors: Option<u8>,
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
pub struct LoweringArgs {
    /// Test patches (the lowering dataset's test split).
    #[arg(long, default_value_t = 343)]
    patches: usize,
    /// Seed of the dataset, the noise and the optimisers.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// The ELM weights (default: the committed model).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Individuals per generation.
    #[arg(long, default_value_t = SearchConfig::default().population)]
    population: usize,
    /// Generations.
    #[arg(long, default_value_t = SearchConfig::default().generations)]
    generations: usize,
    /// Only these methods (gde3, nsga2, nsga3, exact), comma-separated.
    #[arg(long, value_delimiter = ',')]
    methods: Vec<String>,
    /// Clearance the tips keep, mm, in every method and in the grid
    /// search and whole-part truth they are scored against (the paper's
    /// protocol had none; serving keeps 2).
    #[arg(long, default_value_t = graspline_proto::DEFAULT_CLEARANCE_M * 1e3,
          value_parser = crate::stages::clearance_mm)]
    clearance_mm: f32,
    /// The gripper whose tips every method searches and the truth judges
    /// (a gripper file, `graspline plan --gripper`; default the design
    /// gripper): another gripper's ELM is trained for its tips.
    #[arg(long, value_name = "FILE")]
    gripper: Option<PathBuf>,
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
}

pub fn run(command: &EvalCommand) -> anyhow::Result<()> {
    match command {
        EvalCommand::Lowering(args) => lowering(args),
        EvalCommand::Closing(args) => closing(args),
        EvalCommand::Lifting(args) => lifting(args),
        EvalCommand::Overall(args) => crate::overall::run(args),
    }
}

fn methods(names: &[String]) -> anyhow::Result<Vec<Method>> {
    if names.is_empty() {
        return Ok(Method::ALL.to_vec());
    }
    names
        .iter()
        .map(|n| match n.as_str() {
            "exact" => Ok(Method::Exact),
            other => Optimiser::parse(other)
                .map(Method::Model)
                .with_context(|| format!("unknown method {other:?}: gde3, nsga2, nsga3 or exact")),
        })
        .collect()
}

fn lowering(args: &LoweringArgs) -> anyhow::Result<()> {
    if args.patches == 0 || args.population < 4 || args.generations == 0 {
        bail!("--patches and --generations must be positive and --population at least 4");
    }
    let methods = methods(&args.methods)?;
    let path = args.model.clone().unwrap_or_else(default_model_path);
    let elm = Elm::load(&path)?;
    let geometry = match &args.gripper {
        Some(file) => GripperGeometry::from(crate::gripper::GripperFile::load(file)?.tips()),
        None => GripperGeometry::default(),
    };
    let started = Instant::now();
    let table = TipTable::for_clearance(
        &elm,
        &geometry,
        args.clearance_mm / 1e3,
        graspline_lowering::bits::default_cache_dir().as_deref(),
    );
    let table_s = started.elapsed().as_secs_f64();
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let patches: Vec<EvalPatch> = lowering_test_patches(
        args.seed,
        args.patches,
        geometry,
        args.clearance_mm / 1e3,
        threads,
        &|_| {},
    )?
    .into_iter()
    .map(|p| EvalPatch {
        patch: p.patch,
        m_per_px: p.m_per_px,
        part_truth: Some(p.part_truth),
        clearance_m: args.clearance_mm / 1e3,
    })
    .collect();
    let progress = ProgressBar::new((patches.len() * methods.len() * 2) as u64).with_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} lowering searches, eta {eta}")
            .expect("valid template"),
    );
    let config = SearchConfig {
        population: args.population,
        generations: args.generations,
        ..SearchConfig::default()
    };
    let report = evaluate(
        &patches,
        &table,
        &geometry,
        &config,
        &methods,
        args.seed,
        &|| progress.inc(1),
    )?;
    progress.finish_and_clear();
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
        return Ok(());
    }
    let grid = truth_grid();
    println!(
        "{} patches, {} lowerable by grid search (theta every {:.0} deg, t every {:.1} mm over +-{:.0} cm, exact b, {:.1} mm clearance); the whole-part truth agrees on {}",
        report.patches,
        report.truth_positives,
        grid.theta_step_rad.to_degrees(),
        grid.t_step_m * 1e3,
        grid.t_max_m * 1e2,
        args.clearance_mm,
        report.part_truth_agrees
    );
    println!(
        "model: {} ({} hidden units; tip table {:.1} MB ready in {table_s:.2} s, read from the cache or built); population {}, {} generations; one thread",
        path.display(),
        elm.hidden(),
        table.bytes() as f64 / 1e6,
        config.population,
        config.generations
    );
    println!(
        "{:<7} {:<6} {:>5} {:>5} {:>5} {:>5} {:>7} {:>10} {:>10}",
        "method", "noisy", "tp", "fp", "fn", "tn", "mcc", "median ms", "p99 ms"
    );
    for r in &report.results {
        println!(
            "{:<7} {:<6} {:>5} {:>5} {:>5} {:>5} {:>7.3} {:>10.3} {:>10.3}",
            r.method, r.noisy, r.tp, r.fp, r.fn_, r.tn, r.mcc, r.median_ms, r.p99_ms
        );
    }
    Ok(())
}

/// Where a test set of `--data` / `--world` lies: the given set, its
/// manifest checked against the world asked for, or one made for it in a
/// folder removed with the returned guard.
struct TestSet {
    dir: PathBuf,
    world: PhysicsWorld,
    _made: Option<tempfile::TempDir>,
}

impl TestSet {
    fn of(kind: DatasetKind, args: &TestSetArgs) -> anyhow::Result<Self> {
        let world = args.world;
        if let Some(dir) = &args.data {
            let path = dir.join("manifest.json");
            let text = std::fs::read_to_string(&path)
                .with_context(|| format!("reading {}", path.display()))?;
            let manifest: serde_json::Value = serde_json::from_str(&text)
                .with_context(|| format!("{}: not JSON", path.display()))?;
            // Sets of the presets do not write the field.
            let made_in = match manifest["spec"]["world"].as_str() {
                Some(w) => w
                    .parse()
                    .map_err(|e: String| anyhow::anyhow!("{}: {e}", path.display()))?,
                None => PhysicsWorld::Presets,
            };
            if let Some(want) = world
                && want != made_in
            {
                bail!(
                    "{}: the set was made in the {made_in} world, not {want} (`graspline sim dataset --world {want}`)",
                    dir.display()
                );
            }
            return Ok(Self {
                dir: dir.clone(),
                world: made_in,
                _made: None,
            });
        }
        let world = world.unwrap_or_default();
        let n_test = args.n_test.unwrap_or(kind.paper_sizes().1);
        anyhow::ensure!(n_test > 0, "--n-test must be positive");
        let made = tempfile::Builder::new()
            .prefix("graspline-eval-")
            .tempdir()
            .context("making a folder for the test set")?;
        let mut spec = DatasetSpec::new(kind, args.seed);
        (spec.n_train, spec.n_test) = (0, n_test);
        spec.world = world;
        spec.test_families = args.test_families;
        let progress = ProgressBar::new(n_test as u64).with_style(
            ProgressStyle::with_template("{bar:30} {pos}/{len} test samples, eta {eta}")
                .expect("valid template"),
        );
        write_dataset(&spec, made.path(), &|_| progress.inc(1))?;
        progress.finish_and_clear();
        Ok(Self {
            dir: made.path().to_path_buf(),
            world,
            _made: Some(made),
        })
    }
}

/// `scores` as JSON with the world it was scored in.
fn with_world(scores: &impl serde::Serialize, world: PhysicsWorld) -> anyhow::Result<String> {
    let mut json = serde_json::to_value(scores)?;
    json["world"] = serde_json::Value::String(world.to_string());
    Ok(serde_json::to_string(&json)?)
}

fn closing(args: &ClosingArgs) -> anyhow::Result<()> {
    let set = TestSet::of(DatasetKind::Closing, &args.set)?;
    let data = &set.dir;
    let path = args
        .model
        .clone()
        .unwrap_or_else(graspline_closing::net::default_model_path);
    let model = ClosingModel::load(&path)?.with_views(args.mirrors.map_or(&[][..], Mirror::first));
    let scores = graspline_closing::eval::evaluate_on(&model, data, &args.split, args.limit)?;
    if let Some(png) = &args.png {
        closing_examples(&model, data, png)?;
    }
    if args.json {
        println!("{}", with_world(&scores, set.world)?);
        return Ok(());
    }
    println!(
        "{} test samples; model {} ({}); the first network's estimate the mean over {} mirror images{}",
        scores.samples,
        path.display(),
        if scores.refined {
            "with its refiner"
        } else {
            "no refiner"
        },
        scores.mirrors,
        if scores.refined {
            format!(", the refiner's correction over {}", scores.refiner_mirrors)
        } else {
            String::new()
        }
    );
    println!(
        "IoU both channels {:.4}, gripper {:.4}, object {:.4} (the simulator's own motion drawn the same way: {:.4})",
        scores.iou, scores.iou_gripper, scores.iou_object, scores.iou_ceiling
    );
    println!(
        "mean IoU of the covered and the empty pixels (segmentation's usual mean over classes): {:.4}",
        scores.iou_mean_with_background
    );
    if let (Some(both), Some(object)) = (scores.iou_unrefined, scores.iou_object_unrefined) {
        println!("the Closing network without its refiner: IoU {both:.4}, object {object:.4}");
    }
    println!(
        "the predicted motion with the simulator's width: {:.4}; the simulator's width, no motion: {:.4}",
        scores.iou_true_width, scores.iou_still
    );
    println!(
        "IoU where the simulator closed {:.4}, where it pushed out {:.4}",
        scores.iou_closed, scores.iou_pushed_out
    );
    println!(
        "IoU / MCC where the part lies wholly in view {:.4} / {:.4}, where it reaches past the edge {:.4} / {:.4} ({} of {} samples)",
        scores.iou_whole_in_view,
        scores.mcc_whole_in_view,
        scores.iou_past_the_edge,
        scores.mcc_past_the_edge,
        scores.past_the_edge,
        scores.samples
    );
    for (density, d) in &scores.by_density {
        println!(
            "parts of {density} kg/m^3: IoU {:.4}, MCC {:.4} ({} samples)",
            d.iou, d.mcc, d.samples
        );
    }
    println!(
        "closed vs pushed out: tp {} fp {} fn {} tn {}, MCC {:.4}",
        scores.tp, scores.fp, scores.fn_, scores.tn, scores.mcc
    );
    println!(
        "over test sets of {} parts redrawn from these (95 %): IoU {:.4}-{:.4}, MCC {:.4}-{:.4}",
        scores.parts,
        scores.iou_interval[0],
        scores.iou_interval[1],
        scores.mcc_interval[0],
        scores.mcc_interval[1]
    );
    if let Some(m) = &scores.moved_gripper {
        println!(
            "the simulator run again with the gripper moved by less than its camera resolves: its majority against the label MCC {:.4}; {} samples unsure, the model's MCC on the other {} {:.4}",
            m.mcc_simulator,
            m.unsure,
            scores.samples - m.unsure,
            m.mcc_where_sure
        );
    }
    if let Some(s) = &scores.serving {
        println!(
            "from the serving chain's images before closing (2 mm ceiling mask): IoU {:.4} (gripper {:.4}, object {:.4}; the simulator's own motion {:.4}), tp {} fp {} fn {} tn {}, MCC {:.4}",
            s.iou, s.iou_gripper, s.iou_object, s.iou_ceiling, s.tp, s.fp, s.fn_, s.tn, s.mcc
        );
    }
    Ok(())
}

/// Eight test samples, half closed, half pushed out: input | predicted |
/// simulator, gripper in red, object in green.
fn closing_examples(
    model: &ClosingModel,
    dir: &std::path::Path,
    out: &std::path::Path,
) -> anyhow::Result<()> {
    let split = graspline_nets::data::Split::open(dir, "test")?;
    let (inputs, _) = split.u8s("input")?;
    let (targets, _) = split.u8s("target")?;
    let (labels, _) = split.u8s("label")?;
    let physics = graspline_closing::net::physics(&split, dir)?;
    let pick: Vec<usize> = (0..split.len)
        .filter(|&i| labels[i] == 1)
        .take(4)
        .chain((0..split.len).filter(|&i| labels[i] == 0).take(4))
        .collect();
    let side = graspline_closing::net::SIDE as u32;
    let plane = (side * side) as usize;
    let (gap, scale) = (4u32, 2u32);
    let tile = side * scale;
    let mut img = image::RgbImage::from_pixel(
        3 * (tile + gap) + gap,
        pick.len() as u32 * (tile + gap) + gap,
        image::Rgb([40, 40, 40]),
    );
    let outcomes = model.predict_bytes(inputs, &physics, &pick)?;
    let (view, geometry) = (
        graspline_camera::GripperView::default(),
        GripperGeometry::default(),
    );
    for (row, (&i, o)) in pick.iter().zip(&outcomes).enumerate() {
        let before = &inputs[i * 2 * plane..(i + 1) * 2 * plane];
        let after = graspline_closing::after::render(
            &before[plane..],
            o,
            &view,
            &geometry,
            graspline_closing::net::VIEW_M_PER_PX,
        );
        let target = &targets[i * 2 * plane..(i + 1) * 2 * plane];
        for (col, data) in [before, &after[..], target].iter().enumerate() {
            for y in 0..tile {
                for x in 0..tile {
                    let k = ((y / scale) * side + x / scale) as usize;
                    img.put_pixel(
                        gap + col as u32 * (tile + gap) + x,
                        gap + row as u32 * (tile + gap) + y,
                        image::Rgb([data[k], data[plane + k], 0]),
                    );
                }
            }
        }
    }
    img.save_with_format(out, image::ImageFormat::Png)
        .with_context(|| format!("writing {}", out.display()))?;
    Ok(())
}

fn lifting(args: &LiftingArgs) -> anyhow::Result<()> {
    let path = args
        .model
        .clone()
        .unwrap_or_else(graspline_lifting::net::default_model_path);
    let model =
        LiftingModel::load(&path)?.with_views(Mirror::first(args.mirrors.unwrap_or(SERVED_VIEWS)));
    let closing_path = args
        .closing_model
        .clone()
        .unwrap_or_else(graspline_closing::net::default_model_path);
    let closing =
        ClosingModel::load(&closing_path)?.with_views(args.mirrors.map_or(&[][..], Mirror::first));
    let set = TestSet::of(DatasetKind::Lifting, &args.set)?;
    // What the Lifting stage sees when serving: the Closing network's
    // rendering of the image after closing.
    let scores = graspline_lifting::eval::evaluate(&model, &set.dir, &|before, physics, parts| {
        closing.predict_after_bytes(before, physics, parts)
    })?;
    if args.json {
        let mut json = serde_json::to_value(&scores)?;
        json["mirrors"] = model.views().len().into();
        json["closing_mirrors"] = closing.views().len().into();
        json["closing_refined"] = closing.refined().into();
        json["world"] = set.world.to_string().into();
        println!("{json}");
        return Ok(());
    }
    println!(
        "{} test samples; model {} (the mean over {} mirror images), closing model {} ({}, {} mirror images)",
        scores.samples,
        path.display(),
        model.views().len(),
        closing_path.display(),
        if closing.refined() {
            "with its refiner"
        } else {
            "no refiner"
        },
        closing.views().len()
    );
    println!(
        "{:<28} {:>5} {:>5} {:>5} {:>5} {:>7} {:>15}",
        "images", "tp", "fp", "fn", "tn", "mcc", "95 % over parts"
    );
    for (name, c, [lo, hi]) in [
        (
            "simulator after closing",
            scores.on_sim,
            scores.mcc_interval,
        ),
        (
            "Closing network's prediction",
            scores.predicted,
            scores.mcc_on_predicted_interval,
        ),
    ] {
        println!(
            "{name:<28} {:>5} {:>5} {:>5} {:>5} {:>7.4} {lo:>7.4}-{hi:.4}",
            c.tp,
            c.fp,
            c.fn_,
            c.tn,
            c.mcc()
        );
    }
    println!(
        "(the interval: test sets of {} parts redrawn from these, with replacement)",
        scores.parts
    );
    println!(
        "simulator after closing, parts wholly in view: MCC {:.4} ({} samples); cut by the view's edge: {:.4} ({})",
        scores.mcc_whole_in_view,
        scores.samples as u32 - scores.past_the_edge,
        scores.mcc_past_the_edge,
        scores.past_the_edge
    );
    for (d, c) in &scores.by_density {
        println!(
            "parts of {d} kg/m^3, simulator after closing: MCC {:.4} ({} samples)",
            c.mcc, c.samples
        );
    }
    Ok(())
}
