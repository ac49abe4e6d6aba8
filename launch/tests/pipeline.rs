//! The running pipeline, as real processes: `graspline up` on a launch
//! file of its own root per test, the recording read back. Nothing here
//! waits a fixed time for something to happen: every wait is for a state
//! the pipeline reports (a ledger count, a member's heartbeat, an exit).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use graspline_bus::{Bus, BusConfig};
use graspline_pipeline::ObjectFeed;
use graspline_proto::{LedgerStatus, MemberBeat, Root, Stage, topics};

const EXE: &str = env!("CARGO_BIN_EXE_graspline");

/// `graspline ARGS`, which must succeed: its stdout as JSON.
fn json_of(args: &[&str]) -> serde_json::Value {
    let out = Command::new(EXE)
        .args(args)
        .output()
        .expect("run graspline");
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("JSON on stdout")
}

/// A test's own directory and topic root.
struct Run {
    root: String,
    dir: PathBuf,
}

impl Run {
    fn new(name: &str) -> Self {
        let root = format!("t{}-{name}", std::process::id());
        let dir = std::env::temp_dir().join(format!("graspline-{root}"));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Self { root, dir }
    }

    fn launch_file(&self, objects: u64, lowering: &str, lowering_instances: u16) -> PathBuf {
        self.launch_file_with(objects, lowering, lowering_instances, "")
    }

    /// With more lines of `[source]`.
    fn launch_file_with(
        &self,
        objects: u64,
        lowering: &str,
        lowering_instances: u16,
        source: &str,
    ) -> PathBuf {
        let text = format!(
            r#"
[bus]
root = "{root}"
[source]
objects = {objects}
seed = 3
{source}
[stages.lowering]
implementation = "{lowering}"
instances = {lowering_instances}
[stages.closing]
implementation = "learned"
[stages.lifting]
implementation = "learned"
[recorder]
out = "{out}"
"#,
            root = self.root,
            out = self.recording().display(),
        );
        let path = self.dir.join("launch.toml");
        std::fs::write(&path, text).unwrap();
        path
    }

    fn recording(&self) -> PathBuf {
        self.dir.join("run.mcap")
    }

    fn up(&self, launch: &Path) -> Up {
        self.up_with(launch, &[])
    }

    fn up_with(&self, launch: &Path, env: &[(&str, &Path)]) -> Up {
        let mut up = Command::new(EXE);
        // A job of its own, as a shell runs it: Ctrl-C signals its group.
        std::os::unix::process::CommandExt::process_group(&mut up, 0);
        up.envs(env.iter().copied())
            .arg("up")
            .arg(launch)
            .arg("--until-done")
            .arg("--logs")
            .arg(self.dir.join("logs"))
            // The recorder says in its log when it heard the stop and when
            // its file was finished: what an unfinished recording needs.
            .env("RUST_LOG", "warn,graspline_recorder=info");
        Up::start(up)
    }

    /// What the recorder processes wrote to their logs.
    fn recorder_logs(&self) -> String {
        let mut text = String::new();
        for entry in std::fs::read_dir(self.dir.join("logs"))
            .into_iter()
            .flatten()
            .flatten()
        {
            let name = entry.file_name().to_string_lossy().into_owned();
            if name.starts_with("recorder") {
                let log = std::fs::read_to_string(entry.path()).unwrap_or_default();
                text.push_str(&format!("--- {name}\n{log}"));
            }
        }
        text
    }

    fn bus(&self) -> Bus {
        let config = BusConfig {
            root: Root::new(&self.root).unwrap(),
            ..BusConfig::default()
        };
        Bus::open(&config, &format!("test-{}", std::process::id())).unwrap()
    }
}

/// `graspline up`, stopped and reaped whatever happens to the test.
struct Up {
    child: Option<Child>,
    /// Its stderr, read as it comes: a pipe left unread blocks `up` once
    /// it has written a pipe's worth.
    stderr: Option<std::thread::JoinHandle<String>>,
}

impl Up {
    /// Starts `up`, its stderr read as it comes.
    fn start(mut command: Command) -> Self {
        let child = command
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        Self::new(child)
    }

    fn new(mut child: Child) -> Self {
        let mut pipe = child.stderr.take().unwrap();
        let stderr = std::thread::spawn(move || {
            let mut err = String::new();
            use std::io::Read;
            let _ = pipe.read_to_string(&mut err);
            err
        });
        Self {
            child: Some(child),
            stderr: Some(stderr),
        }
    }

    fn pid(&self) -> i32 {
        self.child.as_ref().expect("running").id() as i32
    }

    fn wait(self, limit: Duration) -> String {
        let (success, err) = self.exit(limit);
        assert!(success, "graspline up failed\n{err}");
        err
    }

    /// Whether `up` succeeded, and what it said, once it exits.
    fn exit(mut self, limit: Duration) -> (bool, String) {
        let mut child = self.child.take().unwrap();
        let deadline = Instant::now() + limit;
        loop {
            if let Some(status) = child.try_wait().unwrap() {
                let err = self.stderr.take().unwrap().join().unwrap();
                return (status.success(), format!("{status}\n{err}"));
            }
            assert!(
                Instant::now() < deadline,
                "graspline up still running after {limit:?}"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

impl Drop for Up {
    fn drop(&mut self) {
        if let Some(c) = &mut self.child {
            let _ = nix::sys::signal::kill(
                nix::unistd::Pid::from_raw(c.id() as i32),
                nix::sys::signal::Signal::SIGTERM,
            );
            let deadline = Instant::now() + Duration::from_secs(60);
            while c.try_wait().ok().flatten().is_none() && Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(50));
            }
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

impl Drop for Run {
    fn drop(&mut self) {
        // Every process of the root is gone by now: nothing may be left in
        // shared memory (the per-root node counter is removed first).
        let config = BusConfig {
            root: Root::new(&self.root).unwrap(),
            ..BusConfig::default()
        };
        Bus::remove_root_leftovers(&config);
        let left = Bus::root_files(&config);
        if !std::thread::panicking() {
            assert!(left.is_empty(), "left behind by the root: {left:?}");
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

/// The pid of the `role` process of the pipeline on `root`.
fn pid_of(role: &str, root: &str) -> u32 {
    match stage_processes(role, root).first() {
        Some(&(pid, ..)) => pid,
        None => panic!("no {role} process on {root}"),
    }
}

/// Waits until the ledger satisfies `pred`; returns that status.
fn ledger_until(bus: &Bus, limit: Duration, pred: impl Fn(&LedgerStatus) -> bool) -> LedgerStatus {
    let mut sub = bus.subscriber(topics::LEDGER).unwrap();
    let deadline = Instant::now() + limit;
    loop {
        if let Some(s) = sub.recv_timeout(Duration::from_millis(200)).unwrap()
            && pred(&s)
        {
            return s;
        }
        assert!(Instant::now() < deadline, "ledger never reached the state");
    }
}

/// The pid of a member of `stage` that is serving now.
fn serving_pid(bus: &Bus, stage: Stage, not: &[u32]) -> u32 {
    let mut sub = bus.subscriber(topics::MEMBERS).unwrap();
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        if let Some(b) = sub.recv_timeout(Duration::from_millis(200)).unwrap() {
            let b: MemberBeat = b;
            if b.stage == stage && !not.contains(&b.pid) {
                return b.pid;
            }
        }
        assert!(Instant::now() < deadline, "no member of {stage:?}");
    }
}

/// Every candidate the source made has exactly one terminal record. The
/// recorder keeps every terminal record but may miss a sending while it
/// lags (the swap test once recorded 1,116 of 1,158 on a loaded CI run),
/// so the count is the source's, from its done records.
fn assert_one_terminal_each(report: &graspline_recorder::report::Report, objects: usize) {
    assert_eq!(report.objects_done, objects, "{report:?}");
    assert!(report.candidates_made > objects, "{report:?}");
    // The source sends nothing before the recorder beats, so every
    // object's picture and every sending is recorded too.
    assert_eq!(report.objects, objects, "{report:?}");
    assert_each_admitted_terminal(report, "");
}

/// Every object recorded is done, and each candidate it made was sent
/// and has exactly one terminal record (`context` says which run).
fn assert_each_admitted_terminal(report: &graspline_recorder::report::Report, context: &str) {
    assert_eq!(report.objects_done, report.objects, "{context}{report:?}");
    assert_eq!(
        report.candidates, report.candidates_made,
        "{context}{report:?}"
    );
    assert_eq!(
        report.terminal, report.candidates_made,
        "{context}{report:?}"
    );
    assert_eq!(
        report.terminal_unique, report.candidates_made,
        "{context}{report:?}"
    );
    assert_eq!(report.missing, 0, "{context}{report:?}");
}

#[test]
fn two_hundred_objects_flow_end_to_end_and_the_recording_reads_in_python() {
    let run = Run::new("e2e");
    let up = run.up(&run.launch_file(200, "learned", 1));
    // What `up` said (a process it had to kill, say) is part of a failure.
    let said = up.wait(Duration::from_secs(900));
    let recorded = graspline_recorder::report::read(&run.recording()).unwrap();
    let r = &recorded.report;
    assert!(r.complete, "{r:?}\n{said}\n{}", run.recorder_logs());
    assert_one_terminal_each(r, 200);
    // Every stage dropped some and some were accepted: all three steps ran.
    assert!(r.accepted > 0);
    for stage in ["closing", "lifting"] {
        assert!(r.dropped.iter().any(|d| d.stage == stage), "{r:?}");
    }

    // `graspline report --json` says the same.
    let (overlays, recording) = (run.dir.join("overlays"), run.recording());
    let report = |filters: &[&str]| -> serde_json::Value {
        let mut args = vec!["report", "--json", "--limit", "100000", "--overlays"];
        args.push(overlays.to_str().unwrap());
        args.extend(filters);
        args.push(recording.to_str().unwrap());
        json_of(&args)
    };
    let json = report(&[]);
    assert_eq!(json["terminal"], r.terminal);
    assert_eq!(json["accepted"], r.accepted);
    assert!(run.dir.join("overlays/object-0.png").exists());

    // `--stage closing` lists every Closing drop-out, each with its
    // reason and the numbers behind it; a day with nothing lists none.
    let closing = report(&["--stage", "closing"]);
    let counted: u64 = r
        .dropped
        .iter()
        .filter(|d| d.stage == "closing")
        .map(|d| d.count)
        .sum();
    let drops = closing["drops"].as_array().unwrap();
    assert_eq!(drops.len() as u64, counted);
    assert_eq!(closing["drops_matching"], counted);
    let tallied: u64 = closing["drops_by_reason"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| {
            assert_eq!(t["stage"], "closing", "{t}");
            t["count"].as_u64().unwrap()
        })
        .sum();
    assert_eq!(tallied, counted);
    for d in drops {
        assert_eq!(d["stage"], "closing", "{d}");
        assert!(d["evidence"]["closing.p_closed"].is_number(), "{d}");
        assert!(!d["detail"].as_str().unwrap().is_empty(), "{d}");
    }
    let object = drops[0]["object"].as_u64().unwrap();
    let one = report(&["--object", &object.to_string()]);
    let listed = one["drops"].as_array().unwrap();
    assert!(!listed.is_empty() && listed.iter().all(|d| d["object"] == object));
    assert_eq!(report(&["--until", "2000-01-01"])["drops_matching"], 0);

    // Its folder: one run, with the same counts and the time it spans;
    // none before it began.
    let folder = |filters: &[&str]| -> serde_json::Value {
        let mut args = vec!["report", "--json"];
        args.extend(filters);
        args.push(recording.parent().unwrap().to_str().unwrap());
        json_of(&args)
    };
    let all = folder(&[]);
    let runs = all["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 1, "{all}");
    assert_eq!(runs[0]["terminal"], r.terminal, "{all}");
    let (first, last) = r.logged_ns.unwrap();
    assert!(first < last, "{r:?}");
    let none = folder(&["--until", "2000-01-01"]);
    assert_eq!(none["runs"], serde_json::json!([]), "{none}");

    // The mcap Python package reads every channel, schema and count.
    let script = r#"
import json, sys, collections
from mcap.reader import make_reader
with open(sys.argv[1], "rb") as f:
    reader = make_reader(f)
    summary = reader.get_summary()
    schemas = {s.name: s.encoding for s in summary.schemas.values()}
    counts = collections.Counter()
    terminal = set()
    for schema, channel, message in reader.iter_messages():
        counts[channel.topic] += 1
        if channel.topic == "/terminal":
            t = json.loads(message.data)
            o = t["outcome"]
            body = o.get("Accepted") or o.get("Dropped")
            terminal.add((body["id"]["object"], body["id"]["index"]))
    print(json.dumps({"schemas": schemas, "counts": counts, "terminal_unique": len(terminal)}))
"#;
    let out = Command::new("python3")
        .arg("-c")
        .arg(script)
        .arg(run.recording())
        .output()
        .expect("python3 runs");
    assert!(
        out.status.success(),
        "python mcap reader failed (pip install mcap): {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let py: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for (topic, n) in &r.channels {
        assert_eq!(py["counts"][topic], *n, "{topic}");
    }
    assert_eq!(py["terminal_unique"], r.terminal_unique);
    assert_eq!(py["schemas"]["Terminal"], "jsonschema");
    assert_eq!(py["schemas"]["foxglove.RawImage"], "jsonschema");
    assert_eq!(py["counts"]["/objects/image"], 200);
    assert_eq!(py["counts"]["/objects/annotations"], 200);
}

#[test]
fn any_process_killed_mid_run_is_restarted_and_nothing_is_lost_or_doubled() {
    let run = Run::new("kill");
    // Enough objects that the run is still going after the last kill.
    let objects = 100;
    // A journal summed up every few objects (2 KiB each): the killed
    // source's successor takes over a summary and what followed it.
    let launch = run.launch_file_with(objects, "learned", 1, "journal_rewrite_kib = 16");
    let up = run.up(&launch);
    let bus = run.bus();
    let mut killed = Vec::new();
    for (stage, after) in [
        (Stage::Lowering, 10),
        (Stage::Closing, 20),
        (Stage::Lifting, 30),
    ] {
        ledger_until(&bus, Duration::from_secs(300), |s| s.objects_done >= after);
        let pid = serving_pid(&bus, stage, &killed);
        nix::sys::signal::kill(
            nix::unistd::Pid::from_raw(pid as i32),
            nix::sys::signal::Signal::SIGKILL,
        )
        .unwrap();
        killed.push(pid);
        // The supervisor restarts it: a new member of the stage beats.
        serving_pid(&bus, stage, &killed);
    }
    // And the source itself, which holds the ledger: its successor takes
    // over the journal.
    let old = ledger_until(&bus, Duration::from_secs(300), |s| s.objects_done >= 35);
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(old.pid as i32),
        nix::sys::signal::Signal::SIGKILL,
    )
    .unwrap();
    // And the recorder: its successor writes run-1.mcap and gets the
    // records it missed from the source.
    ledger_until(&bus, Duration::from_secs(300), |s| s.objects_done >= 40);
    let recorder = pid_of("recorder", &run.root);
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(recorder as i32),
        nix::sys::signal::Signal::SIGKILL,
    )
    .unwrap();
    // The successor counts the objects its predecessor finished as done.
    ledger_until(&bus, Duration::from_secs(300), |s| {
        s.pid != old.pid && s.objects_done == objects
    });
    let err = up.wait(Duration::from_secs(120));
    assert!(err.matches("restarting").count() >= 5, "{err}");
    let r = graspline_recorder::report::read(&run.recording())
        .unwrap()
        .report;
    assert_eq!(r.files.len(), 2, "{r:?}");
    // What the recorder missed of the other streams while down is gone;
    // the terminal records are complete. Count the candidates the source
    // made, independently of the recording.
    let mut feed =
        graspline::stages::SimFeed::new(objects, 3, graspline::gripper::GripperFile::default());
    let expected: usize = std::iter::from_fn(|| feed.next_object())
        .map(|o| graspline::stages::make_candidates(&o, 3).len())
        .sum();
    assert_eq!(r.terminal, expected, "{r:?}");
    assert_eq!(r.terminal_unique, expected, "{r:?}");
    assert!(r.replayed > 0);
    // The journal the run ends with is a summary and its tail, and holds
    // the whole run's accounting; a finished run moves it aside.
    assert!(!run.dir.join("logs/source.journal").exists());
    let entries =
        graspline_pipeline::journal::read(&run.dir.join("logs/source.journal.finished")).unwrap();
    let admitted = entries
        .iter()
        .filter(|e| matches!(e, graspline_pipeline::journal::Entry::Admitted { .. }))
        .count();
    assert!(
        matches!(entries[0], graspline_pipeline::journal::Entry::Snapshot(_)) && admitted < 20,
        "{} records, {admitted} objects",
        entries.len()
    );
    let mut ledger = graspline_pipeline::Ledger::new(Default::default());
    let from_feed = ledger.restore(
        entries,
        &|o| graspline::stages::make_candidates(o, 3),
        Instant::now(),
    );
    let s = ledger.status(0);
    assert_eq!(from_feed, objects);
    assert_eq!((s.objects_admitted, s.objects_done), (objects, objects));
    assert_eq!(s.candidates_in_flight, 0);
    let recorded = s.accepted + s.dropped.iter().map(|d| d.count).sum::<u64>();
    assert_eq!(recorded as usize, expected);
}

#[test]
fn swapping_a_stage_mid_run_loses_and_doubles_nothing_and_two_instances_share_the_load() {
    let run = Run::new("swap");
    // Enough objects that the swap (about a second) ends mid-run.
    let objects = 80;
    let up = run.up(&run.launch_file(objects, "learned", 2));
    let bus = run.bus();
    // Both learned instances take work.
    let shared = ledger_until(&bus, Duration::from_secs(300), |s| {
        s.objects_done >= 5
            && s.members
                .iter()
                .filter(|m| m.stage == Stage::Lowering)
                .count()
                == 2
    });
    assert!(
        shared.objects_done < objects,
        "swap came too late to be mid-run"
    );
    let swap = Command::new(EXE)
        .args(["swap", "lowering", "exact", "--root", &run.root])
        .output()
        .unwrap();
    assert!(
        swap.status.success(),
        "{}",
        String::from_utf8_lossy(&swap.stderr)
    );
    let after = ledger_until(&bus, Duration::from_secs(60), |s| {
        s.members
            .iter()
            .filter(|m| m.stage == Stage::Lowering)
            .all(|m| m.implementation == "exact")
    });
    assert!(
        after.objects_done < objects,
        "the swap finished after the run: {after:?}"
    );
    up.wait(Duration::from_secs(600));
    let recorded = graspline_recorder::report::read(&run.recording()).unwrap();
    assert_one_terminal_each(&recorded.report, objects as usize);
    // Both implementations decided candidates of this run (the learned
    // one's evidence counts its evaluations, the twin's does not), and
    // each learned instance took a share before it drained.
    let bytes = std::fs::read(run.recording()).unwrap();
    let mut by = [0, 0];
    let mut learned_processed = std::collections::HashMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
        if m.channel.topic == "/terminal" {
            let text = v.to_string();
            if text.contains("\"Lowering\"") {
                by[text.contains("\"evaluations\"") as usize] += 1;
            }
        }
        if m.channel.topic == "/control/members"
            && v["stage"] == "Lowering"
            && v["implementation"] == "learned"
        {
            let n = v["processed"].as_u64().unwrap();
            let e = learned_processed
                .entry(v["member"].as_u64().unwrap())
                .or_insert(0);
            *e = n.max(*e);
        }
    }
    assert!(by[0] > 0 && by[1] > 0, "learned {} exact {}", by[1], by[0]);
    assert_eq!(learned_processed.len(), 2, "{learned_processed:?}");
    assert!(
        learned_processed.values().all(|&n| n > 0),
        "{learned_processed:?}"
    );
}

#[test]
fn a_swap_to_weights_that_do_not_load_is_refused_and_the_old_instance_finishes_the_run() {
    let run = Run::new("badswap");
    let models = run.dir.join("models");
    std::fs::create_dir_all(&models).unwrap();
    let committed = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models");
    for f in [
        "lowering_elm.safetensors",
        "closing.safetensors",
        "lifting.safetensors",
    ] {
        std::fs::copy(committed.join(f), models.join(f)).unwrap();
    }
    // Enough objects that the swap's failure (a process start) comes
    // mid-run.
    let objects = 100;
    let up = run.up_with(
        &run.launch_file(objects, "learned", 1),
        &[("GRASPLINE_MODELS", &models)],
    );
    let bus = run.bus();
    ledger_until(&bus, Duration::from_secs(300), |s| s.objects_done >= 5);
    // "Retrained" Closing weights that are another network's: the
    // serving instance has its own in memory; a new one cannot start.
    std::fs::copy(
        models.join("lifting.safetensors"),
        models.join("closing.safetensors"),
    )
    .unwrap();
    let swap = Command::new(EXE)
        .args(["swap", "closing", "learned", "--root", &run.root])
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&swap.stderr);
    assert_eq!(swap.status.code(), Some(2), "{said}");
    assert!(
        said.contains("the new closing instance exited")
            && said.contains("records no terms for a closing network (it holds a lifting")
            && said.contains("the old ones go on serving"),
        "{said}"
    );
    // (The refusal came from the supervisor, which `--until-done` ends
    // with the run: the swap was tried mid-run.)
    // The failed instance is not restarted into the same failure (under
    // `--until-done` three such exits would end the run), and the old
    // one decides every candidate of the run.
    let err = up.wait(Duration::from_secs(600));
    assert!(!err.contains("restarting"), "{err}");
    let recorded = graspline_recorder::report::read(&run.recording()).unwrap();
    assert_one_terminal_each(&recorded.report, objects as usize);
}

#[test]
fn a_run_until_done_whose_stage_cannot_start_fails_with_the_stages_error() {
    let run = Run::new("nomodels");
    let models = run.dir.join("no-models");
    std::fs::create_dir_all(&models).unwrap();
    let up = run.up_with(
        &run.launch_file(5, "learned", 1),
        &[("GRASPLINE_MODELS", &models)],
    );
    // Every learned stage exits as it starts: `up` gives up on the first
    // to do so three times in a row, instead of restarting it until done
    // never comes.
    let (success, err) = up.exit(Duration::from_secs(300));
    assert!(!success, "{err}");
    let last = err.lines().last().unwrap_or_default();
    assert!(
        last.contains("stage exits as it starts") && last.contains(&models.display().to_string()),
        "{err}"
    );
}

/// The `role` stage processes of the pipeline on `root`: (pid, parent
/// pid, arguments).
/// Ctrl-C at the terminal (SIGINT to `up`'s process group) and a stop of
/// the whole cgroup (SIGTERM to every process of the run, as systemd's
/// default stop sends) mid-run: every candidate admitted gets exactly one
/// terminal record, and nothing new is admitted after the stop.
#[test]
fn a_group_sigint_or_a_cgroup_sigterm_mid_run_leaves_every_admitted_candidate_terminal() {
    use nix::sys::signal::{Signal, kill};
    use nix::unistd::Pid;
    for (name, signal) in [("sigint", Signal::SIGINT), ("sigterm", Signal::SIGTERM)] {
        let run = Run::new(&format!("stop-{name}"));
        let objects = 3000;
        let up = run.up(&run.launch_file(objects, "learned", 1));
        let bus = run.bus();
        ledger_until(&bus, Duration::from_secs(300), |s| {
            s.objects_done >= 5 && s.candidates_in_flight > 0
        });
        if signal == Signal::SIGINT {
            kill(Pid::from_raw(-up.pid()), signal).unwrap();
        } else {
            let mut pids = vec![up.pid()];
            for role in ["source", "lowering", "closing", "lifting", "recorder"] {
                pids.extend(stage_processes(role, &run.root).iter().map(|p| p.0 as i32));
            }
            assert!(pids.len() >= 6, "{pids:?}");
            for pid in pids {
                let _ = kill(Pid::from_raw(pid), signal);
            }
        }
        let (_, err) = up.exit(Duration::from_secs(300));
        drop(bus);
        let report = graspline_recorder::report::read(&run.recording())
            .unwrap()
            .report;
        assert!(
            report.objects < objects as usize,
            "{name}: not stopped mid-run\n{err}"
        );
        assert_each_admitted_terminal(&report, &format!("{name}: {err}\n"));
    }
}

/// `up` killed with SIGKILL mid-run (its host lost, say), then a new `up`
/// on the same launch file: the new run takes the journal over, finishes
/// what the first admitted and goes on with the feed; over both
/// recordings each candidate has exactly one terminal record.
#[test]
fn kill_9_of_up_then_a_new_up_finishes_the_run_with_one_terminal_each() {
    use nix::sys::signal::{Signal, kill};
    use nix::unistd::Pid;
    let run = Run::new("up-kill9");
    let objects = 60;
    let launch = run.launch_file(objects, "learned", 1);
    let up = run.up(&launch);
    let bus = run.bus();
    ledger_until(&bus, Duration::from_secs(300), |s| {
        s.objects_done >= 5 && s.candidates_in_flight > 0
    });
    kill(Pid::from_raw(up.pid()), Signal::SIGKILL).unwrap();
    let _ = up.exit(Duration::from_secs(60));
    // Its children see it gone and stop on their own; wait for that.
    let deadline = Instant::now() + Duration::from_secs(120);
    while ["source", "lowering", "closing", "lifting", "recorder"]
        .iter()
        .any(|r| !stage_processes(r, &run.root).is_empty())
    {
        assert!(Instant::now() < deadline, "the orphans did not stop");
        std::thread::sleep(Duration::from_millis(100));
    }
    drop(bus);
    let again = run.up(&launch);
    let err = again.wait(Duration::from_secs(600));
    assert!(err.contains("holds an unfinished run"), "{err}");
    // The first recording was moved aside; every file of the dir counts.
    let mut terminals: std::collections::HashMap<graspline_proto::CandidateId, u32> =
        Default::default();
    let (mut files, mut made) = (0, 0);
    for entry in std::fs::read_dir(&run.dir).unwrap().flatten() {
        let path = entry.path();
        if path.extension().is_some_and(|e| e == "mcap") {
            files += 1;
            // Each object is done in one run or the other.
            made += graspline_recorder::report::read(&path)
                .unwrap()
                .report
                .candidates_made;
            graspline_recorder::report::each_terminal_in(&path, |t, _| {
                *terminals.entry(t.outcome.id()).or_default() += 1;
            });
        }
    }
    assert!(files >= 2, "{files} recordings");
    let doubled: Vec<_> = terminals.iter().filter(|&(_, &n)| n > 1).collect();
    assert!(doubled.is_empty(), "doubled: {doubled:?}");
    let objects_with_terminals: std::collections::HashSet<_> =
        terminals.keys().map(|id| id.object).collect();
    assert_eq!(objects_with_terminals.len(), objects as usize);
    assert_eq!(terminals.len(), made, "a candidate without its record");
    // The finished run leaves no journal behind.
    assert!(!run.dir.join("logs/source.journal").exists());
}

fn stage_processes(role: &str, root: &str) -> Vec<(u32, u32, Vec<String>)> {
    let mut found = Vec::new();
    for entry in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let (Ok(cmdline), Ok(status)) = (
            std::fs::read(entry.path().join("cmdline")),
            std::fs::read_to_string(entry.path().join("status")),
        ) else {
            continue;
        };
        let args: Vec<String> = cmdline
            .split(|&b| b == 0)
            .map(|a| String::from_utf8_lossy(a).into_owned())
            .collect();
        let has = |a: &str| args.iter().any(|x| x == a);
        let parent = status
            .lines()
            .find_map(|l| l.strip_prefix("PPid:"))
            .and_then(|p| p.trim().parse().ok());
        if has("stage")
            && has(role)
            && has(root)
            && let Some(parent) = parent
        {
            found.push((pid, parent, args));
        }
    }
    found
}

/// A loopback zenoh endpoint on a port nothing listens on now.
fn free_endpoint() -> String {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .unwrap()
        .port();
    format!("tcp/127.0.0.1:{port}")
}

#[test]
fn on_two_hosts_over_zenoh_a_swap_or_scale_changes_the_stage_only_where_it_runs() {
    // `launch/zenoh-two-hosts.toml`'s split, both hosts on loopback, each
    // supervisor on its own port: the line PC runs the source and
    // Lowering, the box the networks.
    let run = Run::new("twohosts");
    let (line, net_box) = (free_endpoint(), free_endpoint());
    let launch = run.dir.join("two-hosts.toml");
    std::fs::write(
        &launch,
        format!(
            r#"
[bus]
transport = "zenoh"
root = "{root}"
zenoh_connect = ["{line}", "{net_box}"]
[source]
objects = 0
host = "line-pc"
[stages.lowering]
host = "line-pc"
[stages.closing]
host = "net-box"
[stages.lifting]
host = "net-box"
"#,
            root = run.root
        ),
    )
    .unwrap();
    let up = |host: &str, listen: &str| {
        let mut up = Command::new(EXE);
        up.arg("up")
            .arg(&launch)
            .args(["--host", host, "--zenoh-listen", listen, "--logs"])
            .arg(run.dir.join(format!("logs-{host}")))
            .env("RUST_LOG", "warn");
        Up::start(up)
    };
    let line_pc = up("line-pc", &line);
    let box_up = up("net-box", &net_box);
    let box_pid = box_up.child.as_ref().unwrap().id();
    let bus = Bus::open(
        &BusConfig {
            transport: graspline_bus::Transport::Zenoh,
            root: Root::new(&run.root).unwrap(),
            zenoh: graspline_bus::ZenohEndpoints {
                listen: Vec::new(),
                connect: vec![line.clone()],
            },
            ..BusConfig::default()
        },
        &format!("test-{}", std::process::id()),
    )
    .unwrap();
    let serving = |s: &LedgerStatus, stage: Stage| {
        s.members
            .iter()
            .filter(|m| m.stage == stage && m.state == graspline_proto::MemberState::Serving)
            .count()
    };
    ledger_until(&bus, Duration::from_secs(300), |s| {
        [Stage::Lowering, Stage::Closing, Stage::Lifting]
            .iter()
            .all(|&st| serving(s, st) == 1)
    });
    // A command run on the line PC's side, which must succeed.
    let control = |args: &[&str]| {
        let out = Command::new(EXE)
            .args(args)
            .args(["--root", &run.root, "--transport", "zenoh"])
            .args(["--zenoh-connect", &line])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        out
    };
    // Both supervisors hear the request; the box's alone acts on it (the
    // line PC's used to start two Closing instances of its own as well).
    control(&["scale", "closing", "2"]);
    let closing = stage_processes("closing", &run.root);
    assert_eq!(closing.len(), 2, "{closing:?}");
    assert!(closing.iter().all(|p| p.1 == box_pid), "{closing:?}");
    control(&["swap", "lifting", "sim"]);
    let lifting = stage_processes("lifting", &run.root);
    assert_eq!(lifting.len(), 1, "{lifting:?}");
    assert_eq!(lifting[0].1, box_pid, "{lifting:?}");
    assert!(lifting[0].2.iter().any(|a| a == "sim"), "{lifting:?}");
    let lowering = stage_processes("lowering", &run.root);
    assert_eq!(lowering.len(), 1, "{lowering:?}");
    assert_ne!(lowering[0].1, box_pid, "{lowering:?}");
    // Asked on the line PC, `peers` lists both hosts' nodes, not only the
    // supervisor it dials (as it often did before it waited for gossip).
    let out = control(&["peers", "--json"]);
    let listed: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let mut kinds: Vec<&str> = listed["peers"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["name"].as_str().unwrap().split('-').next().unwrap())
        .collect();
    kinds.sort_unstable();
    assert_eq!(
        kinds,
        [
            "closing",
            "closing",
            "lifting",
            "lowering",
            "source",
            "supervisor",
            "supervisor",
            "test"
        ],
        "{listed}"
    );
    // Over zenoh too, each node says where it runs: the Closing nodes
    // listed are the Closing processes found, on this host.
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname").unwrap();
    let mut listed_closing: Vec<u64> = listed["peers"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|p| p["name"].as_str().unwrap().starts_with("closing"))
        .inspect(|p| assert_eq!(p["host"].as_str(), Some(host.trim()), "{listed}"))
        .map(|p| p["process_id"].as_u64().unwrap())
        .collect();
    listed_closing.sort_unstable();
    let mut found_closing: Vec<u64> = closing.iter().map(|p| u64::from(p.0)).collect();
    found_closing.sort_unstable();
    assert_eq!(listed_closing, found_closing, "{listed}");
    // A part planned on the line PC goes through the box's stages and back.
    let png = run.dir.join("bar.png");
    image::GrayImage::from_fn(40, 110, |x, y| {
        image::Luma([if (10..30).contains(&x) && (10..100).contains(&y) {
            255
        } else {
            0
        }])
    })
    .save(&png)
    .unwrap();
    let plan = control(&["plan", png.to_str().unwrap(), "--mm-per-px", "1"]);
    let said = String::from_utf8_lossy(&plan.stderr);
    assert!(!said.contains("starting a local one"), "{said}");
    let table = String::from_utf8_lossy(&plan.stdout);
    assert!(table.contains("candidates accepted"), "{table}");
    // The source's host first, as a plant would stop the line.
    drop(line_pc);
    drop(box_up);
    assert!(stage_processes("closing", &run.root).is_empty());
}

/// Whether this machine lets a test mount a small file system of its own
/// (an unprivileged user and mount namespace, as `unshare -rm` makes).
fn can_mount_a_tmpfs() -> bool {
    Command::new("unshare")
        .args(["-rm", "sh", "-c", "mount -t tmpfs -o size=1m none /mnt"])
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// The recorder's disk fills mid-run (a 12 MiB tmpfs, filled but for 5.5
/// MiB, the recorder keeping 4 free): it finishes its file and stops with
/// one clear error; the line holds, admitting nothing, and the recorder
/// is not restarted into the same failure; once room is made it records
/// on, and over its files every candidate has exactly one terminal record
/// and every object its end.
#[test]
fn a_full_disk_stops_the_recording_holds_the_line_and_room_lets_it_go_on() {
    if !can_mount_a_tmpfs() {
        eprintln!("SKIPPED: this machine refuses `unshare -rm` and a tmpfs mount");
        return;
    }
    let run = Run::new("diskfull");
    let (disk, out) = (run.dir.join("disk"), run.dir.join("out"));
    std::fs::create_dir_all(&disk).unwrap();
    std::fs::create_dir_all(&out).unwrap();
    let objects = 150;
    let launch = run.dir.join("launch.toml");
    std::fs::write(
        &launch,
        format!(
            "[bus]\nroot = \"{root}\"\n[source]\nobjects = {objects}\nseed = 3\n\
             [stages.lowering]\n[stages.closing]\n[stages.lifting]\n\
             [recorder]\nout = \"{out}\"\nmin_free_mib = 4\n",
            root = run.root,
            out = disk.join("run.mcap").display()
        ),
    )
    .unwrap();
    // `up` in a mount namespace of its own, its recording on the small
    // disk there; the files copied out once it ends (the disk goes with
    // the namespace).
    let script = r#"mount -t tmpfs -o size=12m none "$1" && head -c 6656k /dev/zero > "$1/filler" || exit 9
"$2" up "$3" --until-done --logs "$4"; rc=$?; cp "$1"/*.mcap "$5"/; exit $rc"#;
    let mut command = Command::new("unshare");
    std::os::unix::process::CommandExt::process_group(&mut command, 0);
    command
        .args(["-rm", "sh", "-c", script, "sh"])
        .args([&disk, Path::new(EXE), &launch, &run.dir.join("logs"), &out])
        .env("RUST_LOG", "warn,graspline_recorder=info");
    let up = Up::start(command);
    // The namespace's view of the disk, from outside it.
    let seen_disk = PathBuf::from(format!("/proc/{}/root{}", up.pid(), disk.display()));
    let bus = run.bus();
    let recorder_serves = |s: &LedgerStatus| {
        s.members
            .iter()
            .any(|m| m.stage == Stage::Recorder && m.state == graspline_proto::MemberState::Serving)
    };
    // Held: nothing in flight, objects left, no recorder.
    let held = ledger_until(&bus, Duration::from_secs(300), |s| {
        s.objects_done > 0
            && s.candidates_in_flight == 0
            && s.objects_left > 0
            && !recorder_serves(s)
    });
    assert!(held.objects_admitted < objects, "{held:?}");
    assert!(
        run.recorder_logs()
            .contains("under the 4 MiB the recorder keeps free"),
        "{}",
        run.recorder_logs()
    );
    std::fs::remove_file(seen_disk.join("filler")).unwrap();
    let err = up.wait(Duration::from_secs(600));
    drop(bus);
    assert_eq!(
        err.matches("the recorder stopped: its disk is full")
            .count(),
        1,
        "{err}"
    );
    assert!(err.contains("has room again"), "{err}");
    assert!(!err.contains("restarting"), "{err}");
    // The file the full disk stopped was finished (it has a summary),
    // and with its successor it reads as one recording.
    let first = out.join("run.mcap");
    let summary = mcap::Summary::read(&std::fs::read(&first).unwrap()).unwrap();
    assert!(summary.is_some_and(|s| s.stats.is_some_and(|s| s.message_count > 0)));
    let recorded = graspline_recorder::report::read(&first).unwrap();
    assert!(graspline_recorder::segments(&first).len() >= 2);
    assert!(recorded.report.damaged.is_empty(), "{:?}", recorded.report);
    assert_one_terminal_each(&recorded.report, objects as usize);
}

/// A peer floods every topic with junk and oversize messages
/// (`bench_soak::junk`) through a run: no process ends or is restarted,
/// and every candidate has exactly one terminal record.
#[test]
fn a_flood_of_junk_and_oversize_messages_on_every_topic_loses_nothing() {
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
    let run = Run::new("junk");
    let objects = 40;
    let up = run.up(&run.launch_file(objects, "learned", 1));
    let bus = run.bus();
    ledger_until(&bus, Duration::from_secs(300), |s| s.objects_admitted > 0);
    let quit = Arc::new(AtomicBool::new(false));
    let sent = Arc::new(AtomicU64::new(0));
    // About a thousand a second: the line still moves on two cores.
    let flood =
        graspline::bench_soak::flood(&bus, 1000, Arc::clone(&quit), Arc::clone(&sent)).unwrap();
    let err = up.wait(Duration::from_secs(600));
    quit.store(true, Ordering::Relaxed);
    flood.join().unwrap();
    drop(bus);
    assert!(sent.load(Ordering::Relaxed) > 1000, "{sent:?}");
    assert!(!err.contains("restarting"), "a process ended: {err}");
    let recorded = graspline_recorder::report::read(&run.recording()).unwrap();
    assert_one_terminal_each(&recorded.report, objects as usize);
}

/// Mid-run, every stage is swapped to the simulator twin and Closing is
/// scaled to two: the twins' new instances meet candidates of objects
/// published before they subscribed, and must wait for or be given those
/// objects, never drop the candidates as unknown (`invalid_candidate`,
/// a false reason in a record that looks complete).
#[test]
fn swapping_and_scaling_every_stage_to_the_twin_mid_run_gives_no_false_reason() {
    let run = Run::new("twinswap");
    // The twins decide a candidate in up to 0.1 s: few objects, swapped
    // early, still leave most of the run to them.
    let objects = 36;
    let up = run.up(&run.launch_file(objects, "learned", 1));
    let bus = run.bus();
    ledger_until(&bus, Duration::from_secs(300), |s| s.objects_done >= 2);
    for args in [
        &["swap", "lowering", "sim"][..],
        &["scale", "closing", "2"],
        &["swap", "closing", "sim"],
        &["swap", "lifting", "sim"],
    ] {
        let out = Command::new(EXE)
            .args(args)
            .args(["--root", &run.root])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let after = ledger_until(&bus, Duration::from_secs(120), |s| {
        let of = |stage| s.members.iter().filter(move |m| m.stage == stage);
        [Stage::Lowering, Stage::Closing, Stage::Lifting]
            .iter()
            .all(|&st| of(st).count() > 0 && of(st).all(|m| m.implementation == "sim"))
    });
    assert!(
        after.objects_done < objects,
        "the swaps ended after the run"
    );
    up.wait(Duration::from_secs(600));
    drop(bus);
    let recorded = graspline_recorder::report::read(&run.recording()).unwrap();
    assert_one_terminal_each(&recorded.report, objects as usize);
    let false_reasons: Vec<_> = recorded
        .terminals
        .iter()
        .filter_map(|(_, t)| match &t.outcome {
            graspline_proto::Outcome::Dropped(d)
                if d.reason == graspline_proto::ReasonCode::InvalidCandidate =>
            {
                Some(d.detail.clone())
            }
            _ => None,
        })
        .collect();
    assert!(false_reasons.is_empty(), "{false_reasons:?}");
}
