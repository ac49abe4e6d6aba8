//! `graspline report run.mcap`: counts by stage and reason, latency per
//! stage, the overlays of the recorded objects, and with `--drops` each
//! drop-out with its evidence (by stage, reason, object and time).

use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use anyhow::Context;
use graspline_proto::{DropEvent, ObjectId, ReasonCode, Stage};
use graspline_recorder::report::{DropFilter, Recorded, Report, logged_span, read, write_overlays};

#[derive(clap::Args)]
pub struct ReportArgs {
    /// The recording (its first file; the segments a restarted recorder
    /// wrote beside it are read with it), or a folder of recordings: a
    /// table of its runs, and with a filter each run's drop-outs.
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
    /// List each drop-out with its reason and evidence (any filter below
    /// lists them too, narrowed; with --json, as `drops`).
    #[arg(long)]
    pub drops: bool,
    /// Only drop-outs of this stage (lowering, closing, lifting).
    #[arg(long, value_parser = parse_stage)]
    pub stage: Option<Stage>,
    /// Only drop-outs for this reason code (as in the counts table).
    #[arg(long, value_parser = parse_reason)]
    pub reason: Option<ReasonCode>,
    /// Only drop-outs of this object id.
    #[arg(long)]
    pub object: Option<u64>,
    /// Only drop-outs logged at or after this time, UTC
    /// (2026-12-15, 2026-12-15T08:00:00 or RFC 3339).
    #[arg(long, value_parser = parse_time)]
    pub since: Option<SystemTime>,
    /// Only drop-outs logged before this time, UTC (as --since).
    #[arg(long, value_parser = parse_time)]
    pub until: Option<SystemTime>,
    /// Most drop-outs to list (the rest are counted).
    #[arg(long, default_value_t = 200)]
    pub limit: usize,
}

fn parse_stage(s: &str) -> Result<Stage, String> {
    [
        Stage::Lowering,
        Stage::Closing,
        Stage::Lifting,
        Stage::Source,
    ]
    .into_iter()
    .find(|st| st.as_str() == s)
    .ok_or_else(|| format!("no stage {s:?}: lowering, closing, lifting or source"))
}

fn parse_reason(s: &str) -> Result<ReasonCode, String> {
    ReasonCode::ALL
        .into_iter()
        .find(|r| r.as_str() == s)
        .ok_or_else(|| {
            let all: Vec<&str> = ReasonCode::ALL.iter().map(|r| r.as_str()).collect();
            format!("no reason code {s:?}: one of {}", all.join(", "))
        })
}

/// A day (its midnight), a time without a zone, or RFC 3339; UTC.
fn parse_time(s: &str) -> Result<SystemTime, String> {
    let full = if s.len() == 10 {
        format!("{s}T00:00:00Z")
    } else {
        s.to_owned()
    };
    humantime::parse_rfc3339_weak(&full)
        .map_err(|e| format!("{s:?}: {e} (give 2026-12-15, 2026-12-15T08:00:00 or RFC 3339)"))
}

fn ns_since_epoch(t: SystemTime) -> u64 {
    t.duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// An evidence number to 4 significant digits.
fn short(v: f32) -> String {
    let digits = if v == 0.0 || !v.is_finite() {
        0
    } else {
        (3 - v.abs().log10().floor() as i32).clamp(0, 8) as usize
    };
    format!("{v:.digits$}")
}

fn drop_json(t_ns: u64, d: &DropEvent) -> serde_json::Value {
    serde_json::json!({
        "log_time_ns": t_ns,
        "object": d.id.object.0,
        "index": d.id.index,
        "stage": d.stage.as_str(),
        "reason": d.reason.as_str(),
        "detail": d.detail,
        "evidence": crate::plan::evidence_map(&d.evidence),
    })
}

/// How many of `drops` each stage dropped for each reason: the counts of
/// the drop-outs a filter picked (the report's table counts them all).
fn by_reason(
    drops: &[(u64, &DropEvent)],
) -> std::collections::BTreeMap<(&'static str, &'static str), u64> {
    let mut counts = std::collections::BTreeMap::new();
    for (_, d) in drops {
        *counts
            .entry((d.stage.as_str(), d.reason.as_str()))
            .or_insert(0) += 1;
    }
    counts
}

fn print_drops(recorded: &Recorded, filter: &DropFilter, limit: usize) {
    let all: Vec<(u64, &DropEvent)> = recorded.drops(filter).collect();
    println!();
    println!(
        "{} drop-out(s) match{}",
        all.len(),
        if all.len() > limit {
            format!("; the first {limit} (--limit)")
        } else {
            String::new()
        }
    );
    if all.is_empty() {
        return;
    }
    for ((stage, reason), n) in by_reason(&all) {
        println!("  {stage:<9} {reason:<22} {n:>8}");
    }
    println!(
        "{:<24} {:>20} {:>4} {:<9} {:<22} evidence",
        "logged (UTC)", "object", "id", "stage", "reason"
    );
    for (t, d) in all.iter().take(limit) {
        let when = humantime::format_rfc3339_millis(UNIX_EPOCH + Duration::from_nanos(*t));
        let evidence: Vec<String> = d
            .evidence
            .iter()
            .map(|e| format!("{}={}", e.name, short(e.value)))
            .collect();
        println!(
            "{:<24} {:>20} {:>4} {:<9} {:<22} {}",
            when.to_string(),
            d.id.object.0,
            d.id.index,
            d.stage.as_str(),
            d.reason.as_str(),
            evidence.join(" ")
        );
        if !d.detail.is_empty() {
            println!("{:>24}   {}", "", d.detail);
        }
    }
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
            " (ended without its summary: the recorder was killed, or could not write: its log says which)"
        }
    );
    for d in &r.damaged {
        println!("damaged, read up to the damage: {d}");
    }
    if let Some((first, last)) = r.logged_ns {
        println!(
            "logged {} to {} (UTC)",
            utc_seconds(first),
            utc_seconds(last)
        );
    }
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
    if r.candidates < r.candidates_made {
        println!(
            "{} of the {} candidates the source made were sent unrecorded (the recorder was not \
             listening then; their terminal records are all kept)",
            r.candidates_made - r.candidates,
            r.candidates_made
        );
    }
    if r.unreadable > 0 {
        println!(
            "{} recorded messages could not be read (a recording of another graspline version?) \
             and are left out below",
            r.unreadable
        );
    }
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

impl ReportArgs {
    fn filter(&self) -> DropFilter {
        DropFilter {
            stage: self.stage,
            reason: self.reason,
            object: self.object.map(ObjectId),
            since_ns: self.since.map(ns_since_epoch),
            until_ns: self.until.map(ns_since_epoch),
        }
    }
}

/// The report as JSON, with the drop-outs `filter` picks (at most
/// `limit` listed, all counted).
fn report_json(
    recorded: &Recorded,
    filter: &DropFilter,
    limit: usize,
) -> anyhow::Result<serde_json::Value> {
    let mut v = serde_json::to_value(&recorded.report)?;
    let drops: Vec<_> = recorded
        .drops(filter)
        .take(limit)
        .map(|(t, d)| drop_json(t, d))
        .collect();
    let matching: Vec<(u64, &DropEvent)> = recorded.drops(filter).collect();
    v["drops_matching"] = matching.len().into();
    v["drops_by_reason"] = by_reason(&matching)
        .into_iter()
        .map(|((stage, reason), count)| {
            serde_json::json!({"stage": stage, "reason": reason, "count": count})
        })
        .collect::<Vec<_>>()
        .into();
    v["drops"] = drops.into();
    Ok(v)
}

pub fn run(args: &ReportArgs) -> anyhow::Result<()> {
    if args.recording.is_dir() {
        return run_folder(args);
    }
    let recorded = read(&args.recording)?;
    let filter = args.filter();
    // A filter asks for the list too.
    let list = args.drops || filter != DropFilter::default();
    if list && args.json {
        let v = report_json(&recorded, &filter, args.limit)?;
        println!(
            "{}",
            serde_json::to_string(&v).context("writing the report")?
        );
    } else {
        print_report(&recorded.report, args.json)?;
        if list {
            print_drops(&recorded, &filter, args.limit);
        }
    }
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

/// The runs a folder holds, oldest first: each run's first file
/// (`run.mcap`, or `run.<began>.mcap` for one an earlier `up` kept), not
/// the `-N` segments a restarted recorder wrote after one.
fn runs_in(dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    let is_segment = |p: &Path| {
        let stem = p.file_stem().unwrap_or_default().to_string_lossy();
        stem.rsplit_once('-').is_some_and(|(base, n)| {
            n.parse::<u32>().is_ok() && p.with_file_name(format!("{base}.mcap")).is_file()
        })
    };
    files.retain(|p| !is_segment(p));
    // A run's first file was last written when that run ended (or was
    // restarted): that order is the runs' order.
    files.sort_by_key(|p| {
        (
            std::fs::metadata(p).and_then(|m| m.modified()).ok(),
            p.clone(),
        )
    });
    Ok(files)
}

/// `graspline report DIR`: one line per run, and with a filter each
/// run's drop-outs.
fn run_folder(args: &ReportArgs) -> anyhow::Result<()> {
    let dir = &args.recording;
    let runs = runs_in(dir)?;
    anyhow::ensure!(
        !runs.is_empty(),
        "{}: no MCAP recordings (*.mcap) in this folder",
        dir.display()
    );
    let filter = args.filter();
    let list = args.drops || filter != DropFilter::default();
    let (since, until) = (filter.since_ns, filter.until_ns);
    let mut rows = Vec::new();
    let mut listed = Vec::new();
    // A broken file does not hide the folder's other runs: it is named,
    // and the exit is non-zero once the rest are reported.
    let mut unreadable = Vec::new();
    let outside = |(first, last): (u64, u64)| {
        since.is_some_and(|t| last < t) || until.is_some_and(|t| first >= t)
    };
    for path in &runs {
        // A finished run's summary says when it ran: one wholly outside
        // --since / --until is not read at all.
        if logged_span(path).is_some_and(outside) {
            continue;
        }
        // One run at a time: a folder of days is never in memory at once.
        let recorded = match read(path) {
            Ok(recorded) => recorded,
            Err(e) => {
                unreadable.push(e.to_string());
                continue;
            }
        };
        let r = &recorded.report;
        // Runs wholly outside --since / --until are left out.
        if r.logged_ns.is_some_and(outside) {
            continue;
        }
        if args.json {
            listed.push(if list {
                report_json(&recorded, &filter, args.limit)?
            } else {
                serde_json::to_value(r)?
            });
        } else {
            rows.push(run_row(r));
            if list {
                println!("\n{}", r.file);
                print_drops(&recorded, &filter, args.limit);
            }
        }
    }
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "folder": dir.display().to_string(),
                "runs": listed,
                "unreadable": unreadable,
            })
        );
    } else {
        print_runs(dir, &rows, runs.len() - unreadable.len(), list);
    }
    anyhow::ensure!(
        unreadable.is_empty(),
        "{} of {} recordings in {} could not be read: {}",
        unreadable.len(),
        runs.len(),
        dir.display(),
        unreadable.join("; ")
    );
    Ok(())
}

/// The table of a folder's runs: `read` of them were read (the rest of
/// those were outside --since / --until).
fn print_runs(dir: &Path, rows: &[String], read: usize, list: bool) {
    println!(
        "\n{}: {} of {} run(s){}",
        dir.display(),
        rows.len(),
        read,
        if rows.len() < read {
            " (the rest lie outside --since / --until)"
        } else {
            ""
        }
    );
    println!(
        "{:<20} {:<20} {:>8} {:>10} {:>8} {:>8} {:>7}  file",
        "began (UTC)", "ended (UTC)", "objects", "candidates", "accepted", "dropped", "missing"
    );
    for row in rows {
        println!("{row}");
    }
    if list {
        println!(
            "(each run's drop-outs above; `graspline report FILE` for one run's latency and overlays)"
        );
    }
}

/// A log time (ns since the epoch) to the second, UTC.
fn utc_seconds(ns: u64) -> String {
    humantime::format_rfc3339_seconds(UNIX_EPOCH + Duration::from_nanos(ns)).to_string()
}

fn run_row(r: &Report) -> String {
    let when = |ns: Option<u64>| ns.map_or("-".to_owned(), utc_seconds);
    let dropped: u64 = r.dropped.iter().map(|d| d.count).sum();
    format!(
        "{:<20} {:<20} {:>8} {:>10} {:>8} {:>8} {:>7}  {}{}",
        when(r.logged_ns.map(|l| l.0)),
        when(r.logged_ns.map(|l| l.1)),
        r.objects,
        r.candidates,
        r.accepted,
        dropped,
        r.missing,
        r.file,
        if r.complete { "" } else { " (unfinished)" }
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A folder's runs are the first files, oldest first: a kept run's
    /// segments and the live run's are not runs of their own.
    #[test]
    fn a_folders_runs_are_their_first_files_oldest_first() {
        let dir = tempfile::tempdir().unwrap();
        let at = |name: &str, secs: u64| {
            let f = std::fs::File::create(dir.path().join(name)).unwrap();
            f.set_modified(UNIX_EPOCH + Duration::from_secs(secs))
                .unwrap();
        };
        at("run.mcap", 300);
        at("run-1.mcap", 310);
        at("run.2026-12-24T06-00-12Z.mcap", 100);
        at("run.2026-12-24T06-00-12Z-1.mcap", 200);
        at("run.2026-12-23T06-00-00Z.mcap", 50);
        // A stray `-N` with no first file beside it is a run of its own.
        at("probe-7.mcap", 400);
        at("notes.txt", 500);
        let names: Vec<String> = runs_in(dir.path())
            .unwrap()
            .iter()
            .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        assert_eq!(
            names,
            [
                "run.2026-12-23T06-00-00Z.mcap",
                "run.2026-12-24T06-00-12Z.mcap",
                "run.mcap",
                "probe-7.mcap"
            ]
        );
    }
}
