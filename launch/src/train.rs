//! `graspline train ...`: the project's own models, from its own simulator.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use graspline_geometry::GripperGeometry;
use graspline_lowering::elm::{Elm, ElmConfig, pixel_errors};
use graspline_lowering::tip_image::PatchSpec;
use indicatif::{ProgressBar, ProgressStyle};

#[derive(clap::Subcommand)]
pub enum TrainCommand {
    /// The Lowering Model's gripper-image ELM.
    Lowering(LoweringArgs),
}

#[derive(clap::Args)]
pub struct LoweringArgs {
    /// Where to write the weights.
    #[arg(long, default_value = "models/lowering_elm.safetensors")]
    out: PathBuf,
    /// Hidden units.
    #[arg(long, default_value_t = ElmConfig::default().hidden)]
    hidden: usize,
    /// Spread of the random input weights.
    #[arg(long, default_value_t = ElmConfig::default().input_scale)]
    input_scale: f64,
    /// Ridge penalty.
    #[arg(long, default_value_t = ElmConfig::default().ridge)]
    ridge: f64,
    /// Seed of the random hidden layer.
    #[arg(long, default_value_t = ElmConfig::default().seed)]
    seed: u64,
    /// Random (b, theta) test patterns for the error report.
    #[arg(long, default_value_t = 2000)]
    test: usize,
}

pub fn run(command: &TrainCommand) -> anyhow::Result<()> {
    match command {
        TrainCommand::Lowering(args) => lowering(args),
    }
}

fn lowering(args: &LoweringArgs) -> anyhow::Result<()> {
    let config = ElmConfig {
        hidden: args.hidden,
        input_scale: args.input_scale,
        ridge: args.ridge,
        seed: args.seed,
        ..ElmConfig::default()
    };
    anyhow::ensure!(
        config.hidden > 0 && config.ridge > 0.0,
        "--hidden and --ridge must be positive"
    );
    let geometry = GripperGeometry::default();
    let progress = ProgressBar::new(1000).with_style(
        ProgressStyle::with_template("{bar:30} {percent}% training the ELM, eta {eta}")
            .expect("valid template"),
    );
    let started = Instant::now();
    let elm = Elm::train(&config, &geometry, PatchSpec::default(), &|f| {
        progress.set_position((f * 1000.0) as u64)
    });
    progress.finish_and_clear();
    let trained_s = started.elapsed().as_secs_f64();
    if let Some(dir) = args.out.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    elm.save(&args.out)
        .with_context(|| format!("writing {}", args.out.display()))?;
    let (mean, worst) = pixel_errors(&elm, &geometry, args.test, args.seed.wrapping_add(1));
    println!(
        "ELM with {} hidden units trained in {trained_s:.1} s, written to {}",
        elm.hidden(),
        args.out.display()
    );
    println!(
        "wrong pixels per pattern over {} random (b, theta): mean {mean:.2}, max {worst}",
        args.test
    );
    Ok(())
}
