//! `graspline eval ...`: each model against the simulator's truth.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, bail};
use graspline_geometry::GripperGeometry;
use graspline_lowering::bits::TipTable;
use graspline_lowering::elm::{Elm, default_model_path};
use graspline_lowering::eval::{EvalPatch, Method, evaluate, truth_grid};
use graspline_lowering::search::{Optimiser, SearchConfig};
use graspline_sim::dataset::lowering_test_patches;
use indicatif::{ProgressBar, ProgressStyle};

#[derive(clap::Subcommand)]
pub enum EvalCommand {
    /// The Lowering Model (GDE3, NSGA-II, NSGA-III) and the exact twin
    /// against grid search, on clean and noisy patches.
    Lowering(LoweringArgs),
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
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
}

pub fn run(command: &EvalCommand) -> anyhow::Result<()> {
    match command {
        EvalCommand::Lowering(args) => lowering(args),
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
    let started = Instant::now();
    let table = TipTable::for_elm(&elm);
    let table_s = started.elapsed().as_secs_f64();
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let patches: Vec<EvalPatch> = lowering_test_patches(args.seed, args.patches, threads, &|_| {})?
        .into_iter()
        .map(|p| EvalPatch {
            patch: p.patch,
            m_per_px: p.m_per_px,
            part_truth: Some(p.part_truth),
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
        &GripperGeometry::default(),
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
        "{} patches, {} lowerable by grid search (theta every {:.0} deg, t every {:.1} mm over +-{:.0} cm, exact b); the whole-part truth agrees on {}",
        report.patches,
        report.truth_positives,
        grid.theta_step_rad.to_degrees(),
        grid.t_step_m * 1e3,
        grid.t_max_m * 1e2,
        report.part_truth_agrees
    );
    println!(
        "model: {} ({} hidden units; tip table {:.1} MB built in {table_s:.2} s); population {}, {} generations; one thread",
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
