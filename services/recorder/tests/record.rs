//! The recorder in-process on iceoryx2: what was heard before the stop is
//! written and the file is finished; a peer that goes on publishing after
//! it does not keep the recorder open; a candidate's terminal record is
//! written once however often it is published.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::Duration;

use graspline_bus::{Bus, BusConfig};
use graspline_pipeline::StopFlag;
use graspline_proto::{Outcome, Root, Terminal, codec, fixtures, topics};
use graspline_recorder::{RecordError, RecordOptions, RecordReport, record, report};

/// A root and folder of the test's own, removed with it.
struct Scratch {
    config: BusConfig,
    dir: PathBuf,
}

impl Scratch {
    fn new(tag: &str) -> Self {
        let root = format!("t{}-rec-{tag}", std::process::id());
        let dir = std::env::temp_dir().join(format!("graspline-{root}"));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let config = BusConfig {
            root: Root::new(&root).unwrap(),
            ..BusConfig::default()
        };
        Self { config, dir }
    }

    fn recording(&self) -> PathBuf {
        self.dir.join("run.mcap")
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        // Every node of the root is gone by now: nothing may be left in
        // shared memory (the per-root node counter is removed first).
        Bus::remove_root_leftovers(&self.config);
        if !std::thread::panicking() {
            let left = Bus::root_files(&self.config);
            assert!(left.is_empty(), "left behind by the root: {left:?}");
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

/// A recorder on its own bus node and thread.
fn start(
    config: &BusConfig,
    path: &Path,
    stop: &StopFlag,
) -> JoinHandle<Result<RecordReport, RecordError>> {
    start_as(config, path, stop, false)
}

/// The same, `resume`d as a restarted recorder is.
fn start_as(
    config: &BusConfig,
    path: &Path,
    stop: &StopFlag,
    resume: bool,
) -> JoinHandle<Result<RecordReport, RecordError>> {
    let options = RecordOptions {
        resume,
        member: 1,
        ..RecordOptions::default()
    };
    start_with(config, path, stop, options)
}

fn start_with(
    config: &BusConfig,
    path: &Path,
    stop: &StopFlag,
    options: RecordOptions,
) -> JoinHandle<Result<RecordReport, RecordError>> {
    let (config, path, stop) = (config.clone(), path.to_owned(), stop.clone());
    std::thread::spawn(move || {
        let bus = Bus::open(&config, "recorder").unwrap();
        record(&bus, &path, &stop, options)
    })
}

/// Candidate `index` of object 7 dropped, as record number `seq`.
fn record_of(seq: u64, index: u16) -> Terminal {
    Terminal {
        seq,
        outcome: Outcome::Dropped(fixtures::drop_event(7, index)),
        attempts: 1,
        latency_us: 10,
    }
}

/// Joins the recorder, failing rather than hanging if it never returns.
fn join(recorder: JoinHandle<Result<RecordReport, RecordError>>) -> RecordReport {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || tx.send(recorder.join()));
    rx.recv_timeout(Duration::from_secs(120))
        .expect("the recorder returns after the stop")
        .expect("the recorder thread does not panic")
        .expect("the recording succeeds")
}

#[test]
fn everything_heard_before_the_stop_is_in_a_finished_file() {
    let scratch = Scratch::new("all");
    let stop = StopFlag::new();
    let recorder = start(&scratch.config, &scratch.recording(), &stop);
    {
        let bus = Bus::open(&scratch.config, "peer").unwrap();
        // Images are the slowest messages to write (JSON, base64), so the
        // recorder's queue is still long when the stop comes: a recorder
        // that cut the queue 2 s after the stop wrote 2,065 of these.
        let objects = bus.publisher(topics::OBJECTS).unwrap();
        objects
            .wait_for_subscriber(Duration::from_secs(60))
            .unwrap();
        for seq in 0..3000 {
            objects.publish(&fixtures::object_image(seq)).unwrap();
        }
        stop.stop();
        let returned = join(recorder);
        assert_eq!(returned.messages, 3000, "{returned:?}");
    }
    let recorded = report::read(&scratch.recording()).unwrap();
    assert!(recorded.report.complete, "{:?}", recorded.report);
    assert_eq!(recorded.report.channels["/objects"], 3000);
    // The finished file's summary says when it was logged, as reading it
    // all does.
    let span = report::logged_span(&scratch.recording());
    assert!(span.is_some(), "{:?}", recorded.report);
    assert_eq!(span, recorded.report.logged_ns);
}

#[test]
fn a_peer_that_goes_on_publishing_garbage_does_not_hold_the_stop() {
    let scratch = Scratch::new("beat");
    let stop = StopFlag::new();
    let recorder = start(&scratch.config, &scratch.recording(), &stop);
    let quit = Arc::new(AtomicBool::new(false));
    let config = scratch.config.clone();
    let (ready_tx, ready) = mpsc::channel();
    let peer = {
        let quit = Arc::clone(&quit);
        std::thread::spawn(move || {
            let bus = Bus::open(&config, "peer").unwrap();
            let name = format!("{}/{}", config.root, topics::DROPPED.suffix());
            let dropped = bus.raw_publisher(&name).unwrap();
            dropped
                .wait_for_subscriber(Duration::from_secs(60))
                .unwrap();
            // A hundred records, then only bytes that do not decode (the
            // recorder counts and skips them) for as long as the test
            // runs: the recorder is never quiet and writes nothing after
            // the stop.
            let event = codec::encode(&fixtures::drop_event(0, 0));
            let mut sent = 0;
            while !quit.load(Ordering::Relaxed) {
                let bytes: &[u8] = if sent < 100 {
                    &event
                } else {
                    b"\xff not a message"
                };
                dropped.publish_bytes(bytes).unwrap();
                sent += 1;
                if sent == 100 {
                    ready_tx.send(()).unwrap();
                }
                std::thread::sleep(Duration::from_millis(5));
            }
        })
    };
    ready.recv_timeout(Duration::from_secs(60)).unwrap();
    stop.stop();
    let returned = join(recorder);
    quit.store(true, Ordering::Relaxed);
    peer.join().unwrap();
    assert_eq!(returned.messages, 100, "{returned:?}");
    assert!(returned.undecodable > 0, "{returned:?}");
    assert!(report::read(&scratch.recording()).unwrap().report.complete);
}

#[test]
fn a_candidates_terminal_record_is_written_once_whatever_its_number() {
    let scratch = Scratch::new("once");
    let stop = StopFlag::new();
    let recorder = start(&scratch.config, &scratch.recording(), &stop);
    {
        let bus = Bus::open(&scratch.config, "peer").unwrap();
        let terminals = bus.publisher(topics::TERMINAL).unwrap();
        terminals
            .wait_for_subscriber(Duration::from_secs(60))
            .unwrap();
        // Candidate 0 as a killed source published it, candidate 1 under
        // the same number by its successor (which had not journaled 0),
        // 0 again replayed by the successor, and 1 again in a resend.
        for t in [
            record_of(4, 0),
            record_of(4, 1),
            record_of(6, 0),
            record_of(4, 1),
        ] {
            terminals.publish(&t).unwrap();
        }
        stop.stop();
        join(recorder);
    }
    let r = report::read(&scratch.recording()).unwrap().report;
    assert_eq!((r.terminal, r.terminal_unique), (2, 2), "{r:?}");
}

#[test]
fn a_restarted_recorder_asks_for_what_follows_its_files_and_writes_none_they_hold() {
    let scratch = Scratch::new("resume");
    let first = StopFlag::new();
    let recorder = start(&scratch.config, &scratch.recording(), &first);
    {
        let bus = Bus::open(&scratch.config, "peer").unwrap();
        let terminals = bus.publisher(topics::TERMINAL).unwrap();
        terminals
            .wait_for_subscriber(Duration::from_secs(60))
            .unwrap();
        terminals.publish(&record_of(4, 0)).unwrap();
        first.stop();
        join(recorder);
    }
    let second = StopFlag::new();
    {
        let bus = Bus::open(&scratch.config, "peer").unwrap();
        // Where the source would hear the restarted recorder's ask.
        let mut asks = bus.subscriber(topics::RESEND).unwrap();
        let recorder = start_as(&scratch.config, &scratch.recording(), &second, true);
        let ask = asks
            .recv_timeout(Duration::from_secs(60))
            .unwrap()
            .expect("the restarted recorder asks for the gap");
        assert_eq!(ask.after_seq, Some(4));
        let terminals = bus.publisher(topics::TERMINAL).unwrap();
        terminals
            .wait_for_subscriber(Duration::from_secs(60))
            .unwrap();
        // Candidate 0 again, replayed by a source that took over a killed
        // one's journal while the recorder was down, and candidate 1.
        terminals.publish(&record_of(6, 0)).unwrap();
        terminals.publish(&record_of(7, 1)).unwrap();
        second.stop();
        join(recorder);
    }
    let r = report::read(&scratch.recording()).unwrap().report;
    assert_eq!(r.files.len(), 2, "{r:?}");
    assert_eq!((r.terminal, r.terminal_unique), (2, 2), "{r:?}");

    // A new run (the line started again next morning) keeps this one's
    // two files under the time it began, and reports on them as before.
    let third = StopFlag::new();
    let recorder = start(&scratch.config, &scratch.recording(), &third);
    third.stop();
    join(recorder);
    let mut names: Vec<String> = std::fs::read_dir(&scratch.dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names.len(), 3, "{names:?}");
    assert!(names.contains(&"run.mcap".to_owned()), "{names:?}");
    let first = names
        .iter()
        .find(|n| n.starts_with("run.20") && !n.ends_with("-1.mcap"))
        .unwrap();
    let kept = scratch.dir.join(first);
    let stamp = first
        .strip_prefix("run.")
        .and_then(|n| n.strip_suffix(".mcap"))
        .unwrap();
    assert!(names.contains(&format!("run.{stamp}-1.mcap")), "{names:?}");
    assert!(
        humantime::parse_rfc3339(&format!(
            "{}:{}:{}",
            &stamp[..13],
            &stamp[14..16],
            &stamp[17..]
        ))
        .is_ok(),
        "{stamp}"
    );
    let r = report::read(&kept).unwrap().report;
    assert_eq!(r.files.len(), 2, "{r:?}");
    assert_eq!((r.terminal, r.terminal_unique), (2, 2), "{r:?}");
    let fresh = report::read(&scratch.recording()).unwrap().report;
    assert_eq!((fresh.files.len(), fresh.terminal), (1, 0), "{fresh:?}");
}

/// A recorder that goes on into a new segment at every flush: each
/// message is in one of its files, every file is finished (its summary
/// says when it was logged), and the report reads them as one run.
#[test]
fn a_rotating_recorders_segments_are_finished_and_read_as_one_run() {
    let scratch = Scratch::new("rotate");
    let stop = StopFlag::new();
    let options = RecordOptions {
        resume: false,
        member: 1,
        rotate_every: Some(Duration::ZERO),
        ..RecordOptions::default()
    };
    let recorder = start_with(&scratch.config, &scratch.recording(), &stop, options);
    {
        let bus = Bus::open(&scratch.config, "peer").unwrap();
        let terminals = bus.publisher(topics::TERMINAL).unwrap();
        terminals
            .wait_for_subscriber(Duration::from_secs(60))
            .unwrap();
        for i in 0..100 {
            terminals.publish(&record_of(i, i as u16)).unwrap();
        }
        // Some records before a rotation, some after it.
        let second = scratch.dir.join("run-1.mcap");
        let deadline = std::time::Instant::now() + Duration::from_secs(60);
        while !second.exists() {
            assert!(std::time::Instant::now() < deadline, "no rotation");
            std::thread::sleep(Duration::from_millis(20));
        }
        for i in 100..200 {
            terminals.publish(&record_of(i, i as u16)).unwrap();
        }
        stop.stop();
        join(recorder);
    }
    let recorded = report::read(&scratch.recording()).unwrap();
    let r = &recorded.report;
    assert!(r.files.len() >= 2 && r.complete, "{r:?}");
    assert_eq!((r.terminal, r.terminal_unique), (200, 200), "{r:?}");
    assert_eq!(report::logged_span(&scratch.recording()), r.logged_ns);
}

/// A rotating recorder that keeps almost nothing (retention of a few
/// bytes): each rotation deletes the older segments, never the one being
/// written, and what is left still reads as a recording, its first file
/// gone.
#[test]
fn retention_deletes_the_oldest_segments_and_the_rest_reads_on() {
    let scratch = Scratch::new("retention");
    let stop = StopFlag::new();
    let options = RecordOptions {
        resume: false,
        member: 1,
        rotate_every: Some(Duration::ZERO),
        retention: graspline_recorder::Retention {
            keep_for: None,
            keep_bytes: Some(1),
        },
        ..RecordOptions::default()
    };
    let recorder = start_with(&scratch.config, &scratch.recording(), &stop, options);
    {
        let bus = Bus::open(&scratch.config, "peer").unwrap();
        let terminals = bus.publisher(topics::TERMINAL).unwrap();
        terminals
            .wait_for_subscriber(Duration::from_secs(60))
            .unwrap();
        // Until the third segment is begun: the first two are deleted.
        let third = scratch.dir.join("run-2.mcap");
        let deadline = std::time::Instant::now() + Duration::from_secs(60);
        let mut i = 0;
        while !third.exists() {
            assert!(std::time::Instant::now() < deadline, "no rotation");
            terminals.publish(&record_of(i, i as u16)).unwrap();
            i += 1;
            std::thread::sleep(Duration::from_millis(20));
        }
        terminals.publish(&record_of(i, i as u16)).unwrap();
        stop.stop();
        join(recorder);
    }
    assert!(!scratch.recording().exists());
    assert!(!scratch.dir.join("run-1.mcap").exists());
    let left = graspline_recorder::segments(&scratch.recording());
    assert!(!left.is_empty(), "the newest is kept");
    let recorded = report::read(&scratch.recording()).unwrap();
    assert!(recorded.report.terminal >= 1, "{:?}", recorded.report);
}
