//! The `graspline` command line: one entry point for the user. Each
//! subcommand lives in its own module; this file only parses and dispatches.

mod bench_bus;
mod bench_lowering;
mod bench_pipeline;
pub mod bench_soak;
mod demo;
mod eval;
pub mod forceclosure;
pub mod gripper;
pub mod launchfile;
pub mod overall;
mod peers;
pub mod plan;
mod report;
mod sim;
pub mod stages;
pub mod supervisor;
mod train;
mod up;

use std::ffi::OsString;
use std::io::Write;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "graspline",
    version,
    about = "Explainable grasp planning for a parallel-jaw gripper"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// The main job: stream simulated objects through the local pipeline
    /// and show what happened to every candidate.
    Demo(demo::DemoArgs),
    /// Plan grasps on part images through the pipeline.
    Plan(plan::PlanArgs),
    /// Run the processes of a launch file (supervised).
    Up(up::UpArgs),
    /// Replace a running stage's implementation, losing nothing.
    Swap(up::SwapArgs),
    /// Change how many instances of a stage run.
    Scale(up::ScaleArgs),
    /// What a recording says: counts, reasons, latency, overlays.
    Report(report::ReportArgs),
    /// Run one pipeline process (what `up` starts; by hand on other hosts).
    Stage(stages::StageArgs),
    /// Measure parts of the system.
    Bench {
        #[command(subcommand)]
        what: BenchCommand,
    },
    /// The paper's force-closure check of the grasps the chain accepts
    /// on a part image.
    Forceclosure(forceclosure::ForceClosureArgs),
    /// Score a model against the simulator's truth.
    Eval {
        #[command(subcommand)]
        what: eval::EvalCommand,
    },
    /// List the pipeline nodes alive on the bus.
    Peers(peers::PeersArgs),
    /// The simulator: calibration, benchmarks.
    Sim {
        #[command(subcommand)]
        what: sim::SimCommand,
    },
    /// Train a model from the simulator (seeded, reproducible).
    Train {
        #[command(subcommand)]
        what: train::TrainCommand,
    },
}

#[derive(Subcommand)]
enum BenchCommand {
    /// Cross-process latency and throughput of the bus, both transports.
    Bus(bench_bus::BenchBusArgs),
    /// Time per candidate of the Lowering exact twin on simulated parts.
    Lowering(bench_lowering::BenchLoweringArgs),
    /// The running pipeline: objects/s with 1 and 2 Lowering instances,
    /// one object's latency as processes and in-process (one thread, per step).
    Pipeline(bench_pipeline::BenchPipelineArgs),
    /// The plant at full rate for minutes under a junk flood on every
    /// topic: each process's peak memory against its own at a baseline
    /// minute, and nothing lost.
    Soak(bench_soak::BenchSoakArgs),
    /// The echo half of `bench bus` (started by it; not for people).
    #[command(hide = true)]
    BusEcho(bench_bus::EchoArgs),
}

/// The weights files' names, as the stages look for them in a models
/// folder.
const MODEL_FILES: [&str; 3] = [
    "lowering_elm.safetensors",
    "closing.safetensors",
    "lifting.safetensors",
];

/// A `models` folder beside the executable `exe` holding any of the
/// weights files: where an installed copy of the binary finds them (the
/// default otherwise is the source tree compiled in, which a copy on
/// another machine does not have).
pub fn models_beside(exe: &std::path::Path) -> Option<std::path::PathBuf> {
    let dir = exe.parent()?.join("models");
    MODEL_FILES
        .iter()
        .any(|f| dir.join(f).is_file())
        .then_some(dir)
}

/// The exit code of a recorder stopped for want of disk space: its
/// supervisor waits for room before it starts another (one started at
/// once would stop again, and again).
pub const EXIT_DISK_FULL: i32 = 3;

/// Runs the CLI on `args` and returns the process exit code: 0 on success,
/// [`EXIT_DISK_FULL`] for a recorder out of disk space, 2 with a one-line
/// error on stderr otherwise.
pub fn main_with_args(args: impl IntoIterator<Item = OsString>) -> i32 {
    let cli = match Cli::try_parse_from(args) {
        Ok(cli) => cli,
        Err(e) => {
            // clap prints help and version to stdout with code 0, mistakes
            // to stderr with code 2.
            let _ = e.print();
            return e.exit_code();
        }
    };
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        // A stage's log on a full disk: its default reports the failed
        // write with `eprintln!`, which panics on that same stderr.
        .log_internal_errors(false)
        // A stage's stderr is its log file: colour codes only on a terminal.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .init();
    let result = match cli.command {
        Command::Bench {
            what: BenchCommand::Bus(args),
        } => bench_bus::run(&args),
        Command::Bench {
            what: BenchCommand::BusEcho(args),
        } => bench_bus::echo(&args),
        Command::Bench {
            what: BenchCommand::Lowering(args),
        } => bench_lowering::run(&args),
        Command::Bench {
            what: BenchCommand::Pipeline(args),
        } => bench_pipeline::run(&args),
        Command::Bench {
            what: BenchCommand::Soak(args),
        } => bench_soak::run(&args),
        Command::Eval { what } => eval::run(&what),
        Command::Forceclosure(args) => forceclosure::run(&args),
        Command::Demo(args) => demo::run(&args),
        Command::Plan(args) => plan::run(&args),
        Command::Up(args) => up::up(&args),
        Command::Swap(args) => up::swap(&args),
        Command::Scale(args) => up::scale(&args),
        Command::Report(args) => report::run(&args),
        Command::Stage(args) => stages::run(&args),
        Command::Peers(args) => peers::run(&args),
        Command::Sim { what } => sim::run(&what),
        Command::Train { what } => train::run(&what),
    };
    match result {
        Ok(()) => 0,
        Err(e) => {
            // Not `eprintln!`: it panics where stderr cannot be written (a
            // stage's log on a full disk), and the exit code would be 101.
            let _ = writeln!(std::io::stderr(), "graspline: {e:#}");
            let disk_full = e.chain().any(|c| {
                c.downcast_ref::<graspline_recorder::RecordError>()
                    .is_some_and(graspline_recorder::RecordError::is_disk_full)
            });
            if disk_full { EXIT_DISK_FULL } else { 2 }
        }
    }
}
