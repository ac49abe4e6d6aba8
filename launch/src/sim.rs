//! `graspline sim ...`: the simulator from the command line.

use std::time::Instant;

use anyhow::bail;
use graspline_sim::calibrate::{Split, SqueezeSpread, calibration_report};
use graspline_sim::objects::default_set;
use graspline_sim::{GraspReport, GripperSpec, Outcome, SimConfig};
use indicatif::{ProgressBar, ProgressStyle};

#[derive(clap::Subcommand)]
pub enum SimCommand {
    /// The outcome split over random grasps on the default object set.
    Calibrate(CalibrateArgs),
    /// Grasp simulations per second on one core.
    Bench(BenchArgs),
    /// Write a training and test set for one model.
    Dataset(DatasetArgs),
}

#[derive(clap::Args)]
pub struct DatasetArgs {
    /// Which model the data is for.
    #[arg(long, value_enum)]
    kind: KindArg,
    /// Training samples, half positive (default: the paper's size).
    #[arg(long)]
    n: Option<usize>,
    /// Test samples (default: the paper's size).
    #[arg(long)]
    n_test: Option<usize>,
    /// Training parts (default 110); the test parts (44) stay the same
    /// whatever this is, so models trained on more parts score on the same
    /// test split.
    #[arg(long)]
    parts: Option<usize>,
    /// Test parts (default 44). A test split's grasps of one part
    /// succeed or fail together, so its score owes much to which parts
    /// were drawn (`eval` gives the interval over them); more parts,
    /// fewer grasps each, tell the network's score closer. The first 44
    /// are the default split's parts.
    #[arg(long)]
    test_parts: Option<usize>,
    /// Seed; the same seed writes byte-identical files.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Output directory.
    #[arg(long)]
    out: std::path::PathBuf,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Which camera draws the Closing and Lifting images: `gripper` (the
    /// paper's camera between the tips; Closing sets also keep the
    /// serving chain's image) or `ceiling` (both images through the
    /// serving chain from the 2 mm ceiling mask).
    #[arg(long, value_enum, default_value_t = CameraArg::Gripper)]
    camera: CameraArg,
    /// Closing sets: simulate each grasp this many more times with the
    /// gripper moved by less than its camera resolves (0.37 mm, 0.008
    /// rad) and write the share of runs that end closed (`closed_share`),
    /// which `graspline train closing --closed-share` learns from.
    #[arg(long, default_value_t = 0)]
    closed_share_runs: usize,
    /// Other physics than the presets: a test set of a world the networks
    /// did not learn, for `graspline eval`.
    #[command(flatten)]
    physics: PhysicsArgs,
    /// Draw each Closing or Lifting sample's tip and table friction anew
    /// (tip 0.15-0.75, table 0.15-0.6, a third kept at the presets), for
    /// networks that serve any cell's friction; --mu-tip / --mu-table
    /// still fix theirs.
    #[arg(long)]
    vary_friction: bool,
    /// Draw each Closing or Lifting sample's grip force anew (1-4 N per
    /// tip, a third kept at --force-n or the gripper's 2 N), for networks
    /// that serve any gripper's force.
    #[arg(long)]
    vary_force: bool,
    /// The physics the samples are drawn from: `presets` (the parts'
    /// materials at 5 mm, the gripper's force, and the friction the flags
    /// above give) or `wide` (the range of real cells: 1-200 N per tip,
    /// 1-20 mm plates of at most 1 kg, friction drawn as --vary-friction
    /// draws it, a third of the samples at the presets), which the
    /// committed networks are trained on.
    #[arg(long, default_value = "presets")]
    world: graspline_sim::dataset::PhysicsWorld,
    /// How each split is made half positive: `overall` (one quota over
    /// the split) or, for a set of varied friction or force,
    /// `per-physics` (pairs that share one draw, one grasp that ends each
    /// way: no physics teaches its own share of positives as a prior; the
    /// Lifting network trained on such a set scored no better, RESULTS.md
    /// "Session 27").
    #[arg(long, value_enum, default_value_t = BalanceArg::Overall)]
    balance: BalanceArg,
    /// Families of the test split's parts: `training` (the networks'
    /// own), `held-out` (kinds no network saw in training: splines, cut
    /// edges, fine teeth) or `all`. The training split always draws the
    /// training families.
    #[arg(long, default_value = "training")]
    families: graspline_sim::Families,
}

/// The simulator's physics where it should differ from the presets.
#[derive(clap::Args)]
pub struct PhysicsArgs {
    /// Grip force per tip, N (default: the gripper preset's).
    #[arg(long)]
    force_n: Option<f32>,
    /// Tip-part friction coefficient (default: the material presets').
    #[arg(long)]
    mu_tip: Option<f32>,
    /// Part-table friction coefficient (default: the material presets').
    #[arg(long)]
    mu_table: Option<f32>,
    /// Clearance the lowered tips keep from the exact outline, mm.
    #[arg(long, default_value_t = graspline_proto::DEFAULT_CLEARANCE_M * 1e3,
          value_parser = crate::stages::clearance_mm)]
    clearance_mm: f32,
}

impl PhysicsArgs {
    /// Refuses a force that is not positive or a friction below 0.
    fn check(&self) -> anyhow::Result<()> {
        let positive = |v: Option<f32>| v.is_none_or(|v| v.is_finite() && v > 0.0);
        let friction = |v: Option<f32>| v.is_none_or(|v| v.is_finite() && v >= 0.0);
        if !positive(self.force_n) || !friction(self.mu_tip) || !friction(self.mu_table) {
            bail!("--force-n must be a positive number, --mu-tip and --mu-table numbers >= 0");
        }
        Ok(())
    }

    /// The gripper with the force given.
    fn gripper(&self, mut gripper: GripperSpec) -> GripperSpec {
        gripper.force_n = self.force_n.unwrap_or(gripper.force_n);
        gripper.clearance_m = self.clearance_mm / 1e3;
        gripper
    }
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum BalanceArg {
    Overall,
    PerPhysics,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum CameraArg {
    Gripper,
    Ceiling,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum KindArg {
    Lowering,
    Closing,
    Lifting,
}

#[derive(clap::Args)]
pub struct BenchArgs {
    /// Grasps that pass lowering to time closing and lifting on.
    #[arg(long, default_value_t = 500)]
    n: usize,
    /// Seed of the parts and the grasps.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
pub struct CalibrateArgs {
    /// Random grasps to simulate.
    #[arg(long, default_value_t = 2000)]
    n: usize,
    /// Parts in the default object set.
    #[arg(long, default_value_t = 55)]
    parts: usize,
    /// Seed of the parts and the grasps.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    #[command(flatten)]
    physics: PhysicsArgs,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Print `{"n":N,"split":{...}}` instead of a table.
    #[arg(long)]
    json: bool,
}

pub fn run(command: &SimCommand) -> anyhow::Result<()> {
    match command {
        SimCommand::Calibrate(args) => calibrate(args),
        SimCommand::Bench(args) => bench(args),
        SimCommand::Dataset(args) => dataset(args),
    }
}

/// Times the steps on one thread: lowering on every drawn grasp, closing
/// and lifting on those that pass lowering (the expensive part).
fn bench(args: &BenchArgs) -> anyhow::Result<()> {
    use graspline_sim::calibrate::random_grasp;
    use graspline_sim::{closing, lifting, lowering};
    use rand::SeedableRng;

    if args.n == 0 {
        bail!("--n must be at least 1");
    }
    let parts = default_set(55, args.seed);
    let (gripper, config) = (GripperSpec::default(), SimConfig::default());
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(args.seed);
    let mut free = Vec::new();
    let mut lowered = 0usize;
    let t0 = Instant::now();
    while free.len() < args.n {
        let part = &parts[lowered % parts.len()];
        let grasp = random_grasp(part, &gripper, &mut rng);
        lowered += 1;
        if !lowering::lower(part, &grasp, &gripper).collides {
            free.push((part, grasp));
        }
    }
    let lowering_s = t0.elapsed().as_secs_f64();
    let progress = ProgressBar::new(free.len() as u64);
    let t1 = Instant::now();
    let mut steps = 0.0;
    for (part, grasp) in &free {
        let c = closing::close(part, grasp, &gripper, &config);
        steps += f64::from(c.settle_time_s / config.dt_s);
        if !c.pushed_out {
            std::hint::black_box(lifting::lift(part, &c, &gripper, &config));
        }
        progress.inc(1);
    }
    progress.finish_and_clear();
    let closing_s = t1.elapsed().as_secs_f64();
    let lowering_per_s = lowered as f64 / lowering_s;
    let closing_per_s = free.len() as f64 / closing_s;
    let mean_steps = steps / free.len() as f64;
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "lowering_per_s": lowering_per_s,
                "closing_lifting_per_s": closing_per_s,
                "mean_closing_steps": mean_steps,
            })
        );
    } else {
        println!("one thread, seed {}", args.seed);
        println!("{:<22} {:>12}", "step", "grasps/s");
        println!("{:<22} {:>12.0}", "lowering (exact)", lowering_per_s);
        println!(
            "{:<22} {:>12.0}   ({mean_steps:.0} steps of {:.1} ms each on average)",
            "closing + lifting",
            closing_per_s,
            config.dt_s * 1e3
        );
    }
    Ok(())
}

fn calibrate(args: &CalibrateArgs) -> anyhow::Result<()> {
    if args.n == 0 || args.parts == 0 {
        bail!("--n and --parts must be at least 1");
    }
    args.physics.check()?;
    let mut parts = default_set(args.parts, args.seed);
    let p = &args.physics;
    for part in &mut parts {
        part.physics.mu_tip = p.mu_tip.unwrap_or(part.physics.mu_tip);
        part.physics.mu_table = p.mu_table.unwrap_or(part.physics.mu_table);
    }
    let gripper = p.gripper(GripperSpec::default());
    let config = SimConfig::default();
    let threads = args
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .max(1);
    let progress = ProgressBar::new(args.n as u64).with_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} grasps {per_sec} eta {eta}")
            .expect("valid template"),
    );
    let started = Instant::now();
    let mut reports: Vec<Option<GraspReport>> = vec![None; args.n];
    std::thread::scope(|scope| {
        for (t, chunk) in reports.chunks_mut(args.n.div_ceil(threads)).enumerate() {
            let (parts, progress) = (&parts, &progress);
            let first = t * args.n.div_ceil(threads);
            scope.spawn(move || {
                for (k, slot) in chunk.iter_mut().enumerate() {
                    *slot = Some(calibration_report(
                        parts,
                        first + k,
                        args.seed,
                        &gripper,
                        &config,
                    ));
                    progress.inc(1);
                }
            });
        }
    });
    progress.finish_and_clear();
    let reports: Vec<GraspReport> = reports.into_iter().flatten().collect();
    let seconds = started.elapsed().as_secs_f64();
    let outcomes: Vec<Outcome> = reports.iter().map(|r| r.outcome).collect();
    let split = Split::from_outcomes(&outcomes);
    let squeeze = SqueezeSpread::of(&reports, gripper.force_n);
    if args.json {
        println!(
            "{}",
            serde_json::json!({ "n": args.n, "split": split, "squeeze": squeeze })
        );
    } else {
        println!(
            "{} random grasps on {} parts (seed {}), {:.0} grasps/s on {threads} thread(s)",
            args.n,
            args.parts,
            args.seed,
            args.n as f64 / seconds
        );
        println!("{:<12} {:>6}", "outcome", "share");
        for (name, share) in [
            ("collision", split.collision),
            ("pushed_out", split.pushed_out),
            ("slipped", split.slipped),
            ("success", split.success),
        ] {
            println!("{name:<12} {:>5.1}%", share * 100.0);
        }
        println!(
            "settled squeeze of the {} grasps reaching lifting, both tips over 2 x {} N: median {:.3}, p90 {:.3}, p99 {:.3}, max {:.3}",
            squeeze.grasps, gripper.force_n, squeeze.p50, squeeze.p90, squeeze.p99, squeeze.max
        );
    }
    Ok(())
}

fn dataset(args: &DatasetArgs) -> anyhow::Result<()> {
    use anyhow::Context;
    use graspline_sim::dataset::{Balance, DatasetKind, DatasetSpec, ViewCamera, write_dataset};

    let kind = match args.kind {
        KindArg::Lowering => DatasetKind::Lowering,
        KindArg::Closing => DatasetKind::Closing,
        KindArg::Lifting => DatasetKind::Lifting,
    };
    let mut spec = DatasetSpec::new(kind, args.seed);
    spec.n_train = args.n.unwrap_or(spec.n_train);
    spec.n_test = args.n_test.unwrap_or(spec.n_test);
    spec.parts_train = args.parts.unwrap_or(spec.parts_train);
    spec.parts_test = args.test_parts.unwrap_or(spec.parts_test);
    spec.camera = match args.camera {
        CameraArg::Gripper => ViewCamera::Gripper,
        CameraArg::Ceiling => ViewCamera::Ceiling,
    };
    spec.closed_share_runs = args.closed_share_runs;
    args.physics.check()?;
    spec.gripper = args.physics.gripper(spec.gripper);
    spec.mu_tip = args.physics.mu_tip;
    spec.mu_table = args.physics.mu_table;
    spec.vary_friction = args.vary_friction;
    spec.vary_force = args.vary_force;
    spec.world = args.world;
    spec.test_families = args.families;
    spec.balance = match args.balance {
        BalanceArg::Overall => Balance::Overall,
        BalanceArg::PerPhysics => Balance::PerPhysics,
    };
    if spec.balance == Balance::PerPhysics && kind == DatasetKind::Lowering {
        bail!(
            "--balance per-physics is for closing and lifting sets (a lowering set has no physics)"
        );
    }
    if spec.closed_share_runs > 0 && kind != DatasetKind::Closing {
        bail!("--closed-share-runs is for closing sets only");
    }
    if spec.parts_train == 0 || spec.parts_test == 0 {
        bail!("--parts and --test-parts must be at least 1");
    }
    if let Some(t) = args.threads {
        spec.threads = t.max(1);
    }
    if spec.n_train + spec.n_test == 0 {
        bail!("nothing to write: --n and --n-test are both 0");
    }
    let progress = ProgressBar::new((spec.n_train + spec.n_test) as u64).with_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} samples {per_sec} eta {eta}")
            .expect("valid template"),
    );
    let started = Instant::now();
    let manifest = write_dataset(&spec, &args.out, &|n| progress.inc(n as u64))
        .with_context(|| format!("writing the {kind:?} dataset to {}", args.out.display()))?;
    progress.finish_and_clear();
    println!(
        "{:?} dataset in {} ({:.0} s)",
        kind,
        args.out.display(),
        started.elapsed().as_secs_f64()
    );
    println!(
        "{:<6} {:>8} {:>9} {:>9} {:>8} {:>7}",
        "split", "samples", "positive", "negative", "drawn", "parts"
    );
    for (name, s) in [("train", &manifest.train), ("test", &manifest.test)] {
        println!(
            "{name:<6} {:>8} {:>9} {:>9} {:>8} {:>7}",
            s.samples,
            s.positives,
            s.negatives,
            s.drawn,
            s.object_ids.len()
        );
    }
    if spec.balance == Balance::PerPhysics {
        println!(
            "balanced within each friction and force draw; physics given up after {} grasps without both outcomes: {} train, {} test",
            graspline_sim::dataset::PAIR_DRAWS,
            manifest.train.physics_given_up,
            manifest.test.physics_given_up
        );
    }
    println!("manifest.json and contact_sheet.png beside the shards");
    Ok(())
}
