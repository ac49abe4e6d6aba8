//! `graspline report run.mcap`: counts by stage and reason, latency per
//! stage, and the overlays of the recorded objects.

use std::path::PathBuf;

use graspline_recorder::report::{Report, read, write_overlays};

#[derive(clap::Args)]
pub struct ReportArgs {
    /// The recording.
    pub recording: PathBuf,
    /// Print JSON instead of tables.
    #[arg(long)]
    pub json: bool,
    /// Write object overlays here (default: <recording>-overlays/).
    #[arg(long)]
    pub overlays: Option<PathBuf>,
    /// Most overlays to write.
    #[arg(long, default_value_t = 50)]
    pub max_overlays: usize,
}

pub fn print_report(r: &Report, json: bool) -> anyhow::Result<()> {
    if json {
        println!("{}", serde_json::to_string(r)?);
        return Ok(());
    }
    println!(
        "{}{}",
        r.file,
        if r.complete {
            ""
        } else {
            " (ended without its summary: the recorder was killed)"
        }
    );
    println!(
        "{} objects ({} done), {} candidates, {} terminal records ({} distinct, {} missing), {} replayed",
        r.objects,
        r.objects_done,
        r.candidates,
        r.terminal,
        r.terminal_unique,
        r.missing,
        r.replayed
    );
    println!();
    println!("{:<10} {:<24} {:>8}", "stage", "outcome", "count");
    println!("{:<10} {:<24} {:>8}", "-", "accepted", r.accepted);
    for d in &r.dropped {
        println!("{:<10} {:<24} {:>8}", d.stage, d.reason, d.count);
    }
    println!();
    println!(
        "{:<12} {:>8} {:>10} {:>10}",
        "latency", "n", "p50 ms", "p99 ms"
    );
    for (stage, l) in &r.latency {
        println!(
            "{:<12} {:>8} {:>10.2} {:>10.2}",
            stage, l.n, l.p50_ms, l.p99_ms
        );
    }
    if let Some(l) = &r.end_to_end {
        println!(
            "{:<12} {:>8} {:>10.2} {:>10.2}",
            "end to end", l.n, l.p50_ms, l.p99_ms
        );
    }
    Ok(())
}

pub fn run(args: &ReportArgs) -> anyhow::Result<()> {
    let recorded = read(&args.recording)?;
    print_report(&recorded.report, args.json)?;
    let dir = args.overlays.clone().unwrap_or_else(|| {
        let stem = args
            .recording
            .file_stem()
            .map_or("run".into(), |s| s.to_string_lossy().into_owned());
        args.recording.with_file_name(format!("{stem}-overlays"))
    });
    let n = write_overlays(&recorded, &dir, args.max_overlays)?;
    if !args.json {
        println!("\n{n} overlays in {}", dir.display());
    }
    Ok(())
}
