//! `graspline demo`: the README's main job. Starts the local pipeline
//! (learned stages, shipped weights, simulated objects, iceoryx2, a
//! recorder), streams N objects through it, prints the summary and says
//! where the recording and the pictures are.

use std::path::PathBuf;

use anyhow::Context;
use graspline_pipeline::StopFlag;

use crate::launchfile::{LaunchFile, RecorderSection};
use crate::report::print_report;
use crate::supervisor::{Supervisor, SupervisorOptions};

#[derive(clap::Args)]
pub struct DemoArgs {
    /// Simulated objects to stream.
    #[arg(long, default_value_t = 20)]
    pub objects: u64,
    /// Seed of the objects.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Lowering instances (the slow stage).
    #[arg(long, default_value_t = 1)]
    pub lowering_instances: u16,
    /// Where the recording, logs and overlays go.
    #[arg(long, default_value = "runs/demo")]
    pub out: PathBuf,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: &DemoArgs) -> anyhow::Result<()> {
    anyhow::ensure!(args.objects > 0, "--objects must be at least 1");
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let recording = args.out.join("run.mcap");
    for stale in std::fs::read_dir(&args.out)?.flatten() {
        let name = stale.file_name().to_string_lossy().into_owned();
        if name.starts_with("run") && name.ends_with(".mcap") {
            std::fs::remove_file(stale.path())?;
        }
    }
    let mut launch = LaunchFile::default();
    // A root of its own: a demo never mixes with a pipeline already up.
    launch.bus.root = format!("demo-{}", std::process::id());
    launch.source.objects = args.objects;
    launch.source.seed = args.seed;
    if let Some(l) = launch.stages.get_mut("lowering") {
        l.instances = args.lowering_instances.max(1);
    }
    launch.recorder = Some(RecorderSection {
        out: recording.clone(),
        host: "local".into(),
        rotate_minutes: None,
        keep_days: None,
        keep_gib: None,
        min_free_mib: None,
    });
    let stop = StopFlag::from_signals()?;
    eprintln!(
        "graspline demo: {} simulated objects through lowering -> closing -> lifting (learned stages, iceoryx2)",
        args.objects
    );
    let mut supervisor = Supervisor::start(
        launch,
        SupervisorOptions {
            command: "demo",
            host: "local".into(),
            log_dir: args.out.join("logs"),
            until_done: true,
            status: true,
            give_up_after: Some(3),
        },
    )?;
    supervisor.run(&stop)?;
    drop(supervisor);
    let recorded = graspline_recorder::report::read(&recording)?;
    let overlays = args.out.join("overlays");
    let n = graspline_recorder::report::write_overlays(&recorded, &overlays, 20)?;
    print_report(&recorded.report, args.json)?;
    if !args.json {
        println!(
            "(the demo streams its parts as fast as the pipeline admits them, so these \
             latencies include the wait in each stage's queue; `graspline bench pipeline` \
             times one part alone)"
        );
        println!(
            "recording: {} (open in Foxglove; `graspline report {} --drops` lists each drop-out with its evidence)",
            recording.display(),
            recording.display()
        );
        println!(
            "overlays:  {} ({n} objects; green accepted, red lowering, orange closing, blue lifting; labels: candidate ids)",
            overlays.display()
        );
        println!("logs:      {}", args.out.join("logs").display());
    }
    Ok(())
}
