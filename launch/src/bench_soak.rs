//! `graspline bench soak`: the plant at full rate for a long while (20
//! minutes by default), with a peer flooding every topic with junk and
//! oversize messages all along. It prints each process's peak resident
//! memory (VmHWM) at the end against its peak at a baseline minute, and
//! checks from the recording that nothing was lost.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context;
use graspline_bus::Bus;
use graspline_pipeline::StopFlag;
use graspline_proto::{ControlRequest, Evidence, MemberBeat, MemberState, Stage, codec, fixtures};
use rand::{Rng, SeedableRng};

use crate::launchfile::{LaunchFile, RecorderSection};
use crate::stages::Role;
use crate::supervisor::{Supervisor, SupervisorOptions};

#[derive(clap::Args)]
pub struct BenchSoakArgs {
    /// Minutes to run.
    #[arg(long, default_value_t = 20.0, value_parser = crate::stages::positive_minutes)]
    minutes: f64,
    /// The minute whose memory is each process's baseline.
    #[arg(long, default_value_t = 5.0, value_parser = crate::stages::positive_minutes)]
    baseline_minute: f64,
    /// Junk and oversize messages a second, all topics together.
    #[arg(long, default_value_t = 2000)]
    junk_per_s: u32,
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
}

/// Payloads a hostile or broken peer sends: random bytes, a cut message
/// and messages over the size limits (`graspline_proto::limits`), each of
/// which, were it taken, would make a message built from it too large to
/// send: heartbeats named with 40 KB, a candidate and drop-outs of the
/// first `objects` objects with 56 KB of evidence, a swap to a 60 KB
/// implementation.
pub fn junk(seed: u64, objects: u64) -> Vec<Vec<u8>> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let evidence = |n: usize| {
        (0..n)
            .map(|i| Evidence {
                stage: Stage::Closing,
                name: format!("e{i}_{}", "x".repeat(60)),
                value: i as f32,
            })
            .collect::<Vec<_>>()
    };
    let mut candidate = fixtures::candidate_with_patch(0, 1);
    candidate.evidence = evidence(800);
    let beat = |member| MemberBeat {
        stage: Stage::Closing,
        member,
        implementation: "i".repeat(40_000),
        state: MemberState::Serving,
        pid: 1,
        processed: 0,
        rejected: 0,
    };
    let swap = ControlRequest::Swap {
        stage: Stage::Lowering,
        implementation: "i".repeat(60_000),
        id: 1,
    };
    let mut out = vec![
        codec::encode(&candidate),
        // Two, so that a ledger listing both would be too large to send.
        codec::encode(&beat(998)),
        codec::encode(&beat(999)),
        codec::encode(&swap),
    ];
    for object in 0..objects {
        for index in 0..4 {
            let mut drop = fixtures::drop_event(object, index);
            drop.evidence = evidence(800);
            out.push(codec::encode(&drop));
        }
    }
    let cut = codec::encode(&fixtures::object_image(1));
    out.push(cut[..cut.len() / 2].to_vec());
    for _ in 0..8 {
        let n = rng.random_range(0..2048);
        out.push((0..n).map(|_| rng.random()).collect());
    }
    out
}

/// Publishes [`junk`] round-robin on every topic of `bus`, `per_s` a
/// second in all, until `quit`; counts what it sent into `sent`.
pub fn flood(
    bus: &Bus,
    per_s: u32,
    quit: Arc<AtomicBool>,
    sent: Arc<AtomicU64>,
) -> anyhow::Result<std::thread::JoinHandle<()>> {
    let root = &bus.config().root;
    let publishers = graspline_proto::topics::ALL
        .iter()
        .map(|(suffix, _)| bus.raw_publisher(&format!("{root}/{suffix}")))
        .collect::<Result<Vec<_>, _>>()?;
    let payloads = junk(7, 200);
    let every = Duration::from_secs_f64(publishers.len() as f64 / f64::from(per_s.max(1)));
    Ok(std::thread::spawn(move || {
        let (mut k, mut next) = (0, Instant::now());
        while !quit.load(Ordering::Relaxed) {
            for p in &publishers {
                if p.publish_bytes(&payloads[k % payloads.len()]).is_ok() {
                    sent.fetch_add(1, Ordering::Relaxed);
                }
                k += 1;
            }
            next += every;
            std::thread::sleep(next.saturating_duration_since(Instant::now()));
        }
    }))
}

/// A process's resident memory, bytes: now (`VmRSS`) or its peak so far
/// (`VmHWM`).
fn resident(pid: u32, field: &str) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with(field))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib << 10)
}

/// One process's memory through the soak: its peak resident memory
/// (VmHWM) at the baseline minute and at the end, their ratio, and its
/// resident memory at the end.
#[derive(Debug, serde::Serialize)]
struct Process {
    role: &'static str,
    pid: u32,
    peak_at_baseline_mib: Option<f64>,
    peak_at_end_mib: f64,
    ratio: Option<f64>,
    resident_at_end_mib: f64,
}

#[derive(Debug, serde::Serialize)]
struct Soak {
    minutes: f64,
    baseline_minute: f64,
    objects_done: u64,
    candidates: usize,
    terminal_records: usize,
    missing: usize,
    junk_sent: u64,
    restarts: u32,
    processes: Vec<Process>,
    worst_ratio: Option<f64>,
}

pub fn run(args: &BenchSoakArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.baseline_minute < args.minutes,
        "--baseline-minute {} must come before the end at minute {}",
        args.baseline_minute,
        args.minutes
    );
    let root = format!("soak-{}", std::process::id());
    let dir: PathBuf = std::env::temp_dir().join(format!("graspline-{root}"));
    let recording = dir.join("run.mcap");
    let mut launch = LaunchFile::default();
    launch.bus.root = root.clone();
    // More than the line can do in the time: the feed never runs dry.
    launch.source.objects = (args.minutes * 60.0 * 100.0) as u64;
    launch.recorder = Some(RecorderSection {
        out: recording.clone(),
        host: "local".into(),
        rotate_minutes: Some(5.0),
        keep_days: None,
        keep_gib: None,
        min_free_mib: None,
    });
    launch.check()?;
    let stop = StopFlag::from_signals()?;
    let mut s = Supervisor::start(
        launch,
        SupervisorOptions {
            command: "bench",
            host: "local".into(),
            log_dir: dir.join("logs"),
            until_done: false,
            status: false,
            give_up_after: Some(3),
        },
    )?;
    let bus = Bus::open(
        s.bus_config(),
        &format!("soak-flood-{}", std::process::id()),
    )?;
    let (quit, sent) = (
        Arc::new(AtomicBool::new(false)),
        Arc::new(AtomicU64::new(0)),
    );
    let flooding = flood(&bus, args.junk_per_s, Arc::clone(&quit), Arc::clone(&sent))?;
    eprintln!(
        "graspline bench soak: {} min at full rate, {} junk messages/s on every topic; logs and recording in {}",
        args.minutes,
        args.junk_per_s,
        dir.display()
    );
    let (started, end) = (
        Instant::now(),
        Instant::now() + Duration::from_secs_f64(args.minutes * 60.0),
    );
    let baseline_at = started + Duration::from_secs_f64(args.baseline_minute * 60.0);
    let roles = [
        Role::Source,
        Role::Lowering,
        Role::Closing,
        Role::Lifting,
        Role::Recorder,
    ];
    // (role, pid) -> (peak at the baseline minute, latest peak, latest
    // resident).
    let mut memory: std::collections::BTreeMap<(&'static str, u32), (Option<u64>, u64, u64)> =
        Default::default();
    let mut next_sample = Instant::now();
    let result = (|| -> anyhow::Result<()> {
        while Instant::now() < end && !stop.is_set() {
            s.step()?;
            let now = Instant::now();
            if now >= next_sample {
                next_sample = now + Duration::from_secs(5);
                let mut all: Vec<(&'static str, u32)> = vec![("supervisor", std::process::id())];
                for role in roles {
                    all.extend(s.pids(role).into_iter().map(|pid| (role.as_str(), pid)));
                }
                for key in all {
                    let (Some(peak), Some(rss)) =
                        (resident(key.1, "VmHWM:"), resident(key.1, "VmRSS:"))
                    else {
                        continue;
                    };
                    let entry = memory.entry(key).or_insert((None, 0, 0));
                    // The first sample at or after the baseline minute.
                    if now >= baseline_at && entry.0.is_none() {
                        entry.0 = Some(peak);
                    }
                    (entry.1, entry.2) = (peak, rss);
                }
                if let Some(l) = s.ledger() {
                    eprint!(
                        "\r{:>5.1} min  {} objects done  {} junk sent   ",
                        started.elapsed().as_secs_f64() / 60.0,
                        l.objects_done,
                        sent.load(Ordering::Relaxed)
                    );
                }
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        Ok(())
    })();
    eprintln!();
    quit.store(true, Ordering::Relaxed);
    let _ = flooding.join();
    drop(bus);
    let restarts = s.restarts();
    let objects_done = s.ledger().map_or(0, |l| l.objects_done);
    s.shutdown()?;
    result?;
    let recorded = graspline_recorder::report::read(&recording)
        .with_context(|| format!("reading {}", recording.display()))?
        .report;
    let mib = |b: u64| b as f64 / f64::from(1 << 20);
    let processes: Vec<Process> = memory
        .into_iter()
        .map(|((role, pid), (baseline, peak, rss))| Process {
            role,
            pid,
            peak_at_baseline_mib: baseline.map(mib),
            peak_at_end_mib: mib(peak),
            ratio: baseline.map(|b| peak as f64 / b as f64),
            resident_at_end_mib: mib(rss),
        })
        .collect();
    let soak = Soak {
        minutes: args.minutes,
        baseline_minute: args.baseline_minute,
        objects_done,
        candidates: recorded.candidates_made,
        terminal_records: recorded.terminal_unique,
        missing: recorded.missing,
        junk_sent: sent.load(Ordering::Relaxed),
        restarts,
        worst_ratio: processes.iter().filter_map(|p| p.ratio).reduce(f64::max),
        processes,
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&soak)?);
    } else {
        println!(
            "{:.1} min, {} objects done, {} candidates, {} terminal records ({} missing), {} junk messages, {} restarts",
            soak.minutes,
            soak.objects_done,
            soak.candidates,
            soak.terminal_records,
            soak.missing,
            soak.junk_sent,
            soak.restarts
        );
        println!(
            "\nprocess       pid   peak RSS MiB at min {:<5}   at the end   ratio   RSS at the end",
            soak.baseline_minute
        );
        for p in &soak.processes {
            println!(
                "{:<10} {:>6}   {:>24}   {:>10.1}   {:>5}   {:>14.1}",
                p.role,
                p.pid,
                p.peak_at_baseline_mib
                    .map_or("(started later)".into(), |b| format!("{b:.1}")),
                p.peak_at_end_mib,
                p.ratio.map_or("-".into(), |r| format!("{r:.3}")),
                p.resident_at_end_mib
            );
        }
    }
    // The recording and logs were for reading while it ran; the numbers
    // are printed.
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}
