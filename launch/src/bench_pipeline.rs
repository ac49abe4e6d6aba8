//! `graspline bench pipeline`: the running pipeline's throughput with one
//! and two Lowering instances, and one object's latency end to end as
//! separate processes against the same stages called in-process on one
//! thread, with each step's share.

use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use graspline_bus::Bus;
use graspline_closing::net::ClosingModel;
use graspline_closing::stage::ClosingStage;
use graspline_lifting::net::LiftingModel;
use graspline_lifting::stage::LiftingStage;
use graspline_lowering::bits::TipTable;
use graspline_lowering::elm::Elm;
use graspline_lowering::search::Optimiser;
use graspline_lowering::stage::LoweringStage;
use graspline_pipeline::ObjectFeed;
use graspline_proto::{Candidate, ObjectId, Verdict, topics};

use crate::launchfile::LaunchFile;
use crate::plan::PlanClient;
use crate::stages::{SimFeed, make_candidates};
use crate::supervisor::{Supervisor, SupervisorOptions};

#[derive(clap::Args)]
pub struct BenchPipelineArgs {
    /// Objects streamed per throughput run.
    #[arg(long, default_value_t = 60)]
    objects: u64,
    /// Objects sent one at a time for the latency (after one more,
    /// untimed, that warms the processes up).
    #[arg(long, default_value_t = 40)]
    latency_objects: u64,
    /// Seed of the objects.
    #[arg(long, default_value_t = 7)]
    seed: u64,
    /// Lowering implementation for the throughput runs (learned-nsga2
    /// makes Lowering the bottleneck, where a second instance shows).
    #[arg(long, default_value = "learned")]
    lowering: String,
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
}

fn percentile(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * p).round() as usize]
}

fn launch(root: &str, objects: u64, seed: u64, lowering: u16, implementation: &str) -> LaunchFile {
    let mut l = LaunchFile::default();
    l.bus.root = root.to_owned();
    l.source.objects = objects;
    l.source.seed = seed;
    if let Some(s) = l.stages.get_mut("lowering") {
        s.instances = lowering;
        s.implementation = implementation.to_owned();
    }
    l
}

fn options(root: &str) -> SupervisorOptions {
    SupervisorOptions {
        command: "bench",
        host: "local".into(),
        log_dir: std::env::temp_dir().join(format!("graspline-{root}")),
        until_done: true,
        status: false,
        give_up_after: Some(3),
    }
}

/// Objects per second once the first object is done (start-up excluded).
fn throughput(objects: u64, seed: u64, lowering: u16, implementation: &str) -> anyhow::Result<f64> {
    let root = format!("bench-{}-{lowering}", std::process::id());
    let launch = launch(&root, objects, seed, lowering, implementation);
    launch.check()?;
    let mut s = Supervisor::start(launch, options(&root))?;
    let mut first: Option<(Instant, u64)> = None;
    let deadline = Instant::now() + Duration::from_secs(900);
    while !s.done() {
        s.step()?;
        if first.is_none()
            && let Some(l) = s.ledger()
            && l.objects_done > 0
        {
            first = Some((Instant::now(), l.objects_done));
        }
        anyhow::ensure!(
            Instant::now() < deadline,
            "the run did not finish in 15 min"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    let end = Instant::now();
    s.shutdown()?;
    s.remove_logs();
    let (t0, n0) = first.context("no object finished")?;
    Ok((objects - n0) as f64 / end.duration_since(t0).as_secs_f64())
}

/// Milliseconds per object through the running processes, one at a time,
/// after `warm_up` (untimed: each process's first network pass costs
/// several times a later one, page faults and first allocations).
fn latency_processes(
    warm_up: &graspline_proto::ObjectImage,
    objects: &[graspline_proto::ObjectImage],
) -> anyhow::Result<Vec<f64>> {
    let root = format!("bench-{}-latency", std::process::id());
    let mut s = Supervisor::start(launch(&root, 0, 1, 1, "learned"), options(&root))?;
    let bus = Bus::open(s.bus_config(), &format!("bench-{}", std::process::id()))?;
    // Wait until every stage serves, so start-up is not measured.
    let mut ledger = bus.subscriber(topics::LEDGER)?;
    loop {
        s.step()?;
        if let Some(l) = ledger.recv_timeout(Duration::from_millis(50))?
            && l.members.len() >= 3
        {
            break;
        }
    }
    drop(ledger);
    let mut client = PlanClient::new(&bus)?;
    client.run(warm_up, Duration::from_secs(120), &mut || s.step())?;
    let mut ms = Vec::new();
    for o in objects {
        let t0 = Instant::now();
        client.run(o, Duration::from_secs(120), &mut || s.step())?;
        ms.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    s.shutdown()?;
    s.remove_logs();
    Ok(ms)
}

/// The in-process steps, in order.
const STEPS: [&str; 4] = ["candidates", "lowering", "closing", "lifting"];

/// One object's milliseconds in one process: end to end, then each step's
/// share (making the candidates, Lowering, Closing, Lifting), and how
/// many candidates each step decided.
struct InProcess {
    total: f64,
    steps: [f64; 4],
    decided: [usize; 3],
}

/// One in-process step over all timed objects.
#[derive(serde::Serialize)]
struct StepSummary {
    step: &'static str,
    mean_ms: f64,
    p50_ms: f64,
    /// Candidates it decided per object (none for making them).
    candidates_per_object: Option<f64>,
}

/// The same stages called one after another in this process, per object,
/// after `warm_up` (untimed).
fn latency_in_process(
    warm_up: &graspline_proto::ObjectImage,
    objects: &[graspline_proto::ObjectImage],
    seed: u64,
) -> anyhow::Result<Vec<InProcess>> {
    let elm = Elm::load(&graspline_lowering::elm::default_model_path())?;
    let table = TipTable::for_elm_cached(
        &elm,
        graspline_lowering::bits::default_cache_dir().as_deref(),
    );
    let lowering = LoweringStage::learned_shared(Arc::new(elm), Arc::new(table), Optimiser::Gde3);
    let closing = ClosingStage::new(ClosingModel::load(
        &graspline_closing::net::default_model_path(),
    )?);
    let lifting = LiftingStage::new(LiftingModel::load(
        &graspline_lifting::net::default_model_path(),
    )?);
    let passed = |vs: Vec<Verdict>| -> Vec<Candidate> {
        vs.into_iter()
            .filter_map(|v| match v {
                Verdict::Pass(c) => Some(*c),
                _ => None,
            })
            .collect()
    };
    let ms = |t: Instant| t.elapsed().as_secs_f64() * 1e3;
    let mut out = Vec::new();
    for (k, o) in std::iter::once(warm_up).chain(objects).enumerate() {
        let t0 = Instant::now();
        let candidates = make_candidates(o, seed);
        let made = ms(t0);
        let t = Instant::now();
        let after_lowering = passed(candidates.iter().map(|c| lowering.process(c)).collect());
        let lowered = ms(t);
        let t = Instant::now();
        let after_closing = passed(closing.decide(&after_lowering));
        let closed = ms(t);
        let t = Instant::now();
        std::hint::black_box(lifting.decide(&after_closing));
        let lifted = ms(t);
        if k == 0 {
            continue;
        }
        out.push(InProcess {
            total: ms(t0),
            steps: [made, lowered, closed, lifted],
            decided: [candidates.len(), after_lowering.len(), after_closing.len()],
        });
    }
    Ok(out)
}

pub fn run(args: &BenchPipelineArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.objects > 1 && args.latency_objects > 0,
        "need objects to stream"
    );
    let one = throughput(args.objects, args.seed, 1, &args.lowering)?;
    let two = throughput(args.objects, args.seed, 2, &args.lowering)?;
    let mut feed = SimFeed::new(
        args.latency_objects + 1,
        args.seed,
        crate::gripper::GripperFile::default(),
    );
    // Request ids (a running source's own count from 0); the same ids,
    // hence the same candidates, for both measurements.
    let objects: Vec<_> = std::iter::from_fn(|| feed.next_object())
        .enumerate()
        .map(|(i, mut o)| {
            o.object_id = ObjectId((1 << 62) + i as u64);
            o
        })
        .collect();
    let (warm_up, objects) = objects.split_first().context("no objects to time")?;
    let mut processes = latency_processes(warm_up, objects)?;
    let in_process = latency_in_process(warm_up, objects, 1)?;
    let (p50, p99) = (
        percentile(&mut processes, 0.5),
        percentile(&mut processes, 0.99),
    );
    let mut totals: Vec<f64> = in_process.iter().map(|o| o.total).collect();
    let (i50, i99) = (percentile(&mut totals, 0.5), percentile(&mut totals, 0.99));
    let n = in_process.len() as f64;
    let steps: Vec<StepSummary> = STEPS
        .iter()
        .enumerate()
        .map(|(k, &step)| {
            let mut v: Vec<f64> = in_process.iter().map(|o| o.steps[k]).collect();
            StepSummary {
                step,
                mean_ms: v.iter().sum::<f64>() / n,
                p50_ms: percentile(&mut v, 0.5),
                candidates_per_object: (k > 0)
                    .then(|| in_process.iter().map(|o| o.decided[k - 1]).sum::<usize>() as f64 / n),
            }
        })
        .collect();
    let overhead = p50 / i50 - 1.0;
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "objects_per_s": {"lowering_1": one, "lowering_2": two},
                "lowering": args.lowering,
                "latency_ms": {
                    "processes": {"p50": p50, "p99": p99},
                    "in_process": {"p50": i50, "p99": i99, "steps": steps},
                    "overhead_p50": overhead,
                },
                "objects": args.objects,
                "latency_objects": args.latency_objects,
            })
        );
        return Ok(());
    }
    println!(
        "throughput, {} simulated objects, lowering {}, learned closing and lifting, iceoryx2",
        args.objects, args.lowering
    );
    println!("{:<22} {:>10}", "lowering instances", "objects/s");
    println!("{:<22} {:>10.2}", "1", one);
    println!("{:<22} {:>10.2}  ({:.2}x)", "2", two, two / one);
    println!();
    println!(
        "one object end to end, {} objects one at a time",
        args.latency_objects
    );
    println!("{:<22} {:>10} {:>10}", "", "p50 ms", "p99 ms");
    println!("{:<22} {:>10.1} {:>10.1}", "processes (iceoryx2)", p50, p99);
    println!("{:<22} {:>10.1} {:>10.1}", "in-process", i50, i99);
    println!("overhead at p50: {:+.1} %", overhead * 100.0);
    println!();
    println!("in-process, where an object's time goes");
    println!(
        "{:<22} {:>10} {:>10} {:>12}",
        "step", "mean ms", "p50 ms", "candidates"
    );
    for s in &steps {
        println!(
            "{:<22} {:>10.2} {:>10.2} {:>12}",
            s.step,
            s.mean_ms,
            s.p50_ms,
            s.candidates_per_object
                .map_or_else(String::new, |c| format!("{c:.1}")),
        );
    }
    Ok(())
}
