//! The recorder: every stream of a run into one MCAP file that Foxglove
//! opens, and the report that explains each drop-out from it.
//!
//! Channels are the bus topics (`/objects`, `/lowering/in`, ...,
//! `/terminal`, `/control/ledger`), each message as JSON with a JSON
//! Schema derived from the wire types (images as base64 strings), plus two
//! Foxglove views: `/objects/image` (foxglove.RawImage of each object)
//! and `/objects/annotations` (foxglove.ImageAnnotations: every candidate
//! of a finished object as a circle coloured by the stage that dropped
//! it, green when accepted). Chunks are closed every 250 ms, so a killed
//! recorder leaves a file readable up to its last quarter second.
#![warn(missing_docs)]

mod files;
mod json;
mod messages;
pub mod overlay;
pub mod report;

use std::cell::Cell;
use std::collections::HashMap;
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use graspline_bus::{Bus, BusError};
use graspline_pipeline::StopFlag;
use graspline_pipeline::recent::{REMEMBER_FOR, RecentIds};
use graspline_proto::{CandidateId, MemberBeat, MemberState, ObjectImage, Outcome, Stage, topics};

pub use files::{Retention, apply_retention, free_bytes, fresh_path, recording_folder, segments};
pub use json::{message_json, schema_json};

/// Why a recording failed.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The bus refused a subscription.
    #[error(transparent)]
    Bus(#[from] BusError),
    /// The file could not be written.
    #[error("{path}: {error}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        error: std::io::Error,
    },
    /// A subscriber or the heartbeat of the recorder failed mid-run: the
    /// file is finished, and the recorder exits for its supervisor to
    /// start one that resumes (a recorder deaf to a topic, or silent to a
    /// source that awaits it, must not run on looking healthy).
    #[error(transparent)]
    Helper(#[from] graspline_pipeline::PipelineError),
    /// The recording's file system has less room than the recorder keeps
    /// free: the file is finished, and the recorder stops.
    #[error(
        "{folder}: {free_mib} MiB free, under the {min_mib} MiB the recorder keeps free; \
         the recording stops here, its files finished"
    )]
    LowOnSpace {
        /// The recording's folder.
        folder: String,
        /// MiB free.
        free_mib: u64,
        /// MiB it keeps free.
        min_mib: u64,
    },
    /// The MCAP writer failed.
    #[error("{path}: MCAP: {error}")]
    Mcap {
        /// The file.
        path: String,
        /// Why.
        error: mcap::McapError,
    },
}

impl RecordError {
    /// Whether the recording stopped for want of disk space: a recorder
    /// restarted at once would stop again, so its supervisor waits for
    /// room instead (and the line holds meanwhile).
    pub fn is_disk_full(&self) -> bool {
        match self {
            Self::LowOnSpace { .. } => true,
            Self::Io { error, .. } => matches!(
                error.kind(),
                std::io::ErrorKind::StorageFull | std::io::ErrorKind::QuotaExceeded
            ),
            _ => false,
        }
    }
}

/// mcap's writer finishes its file when dropped, so a recording cut short
/// by an error (the bus gone, say) is still a whole file. After a write
/// that failed part-way (the disk full) finishing panics instead (mcap
/// 0.24 has lost its chunk writer), so that file is left unfinished, as
/// a killed recorder leaves one (`report` reads those).
struct McapFile<'a, W: Write + Seek> {
    writer: Option<mcap::Writer<W>>,
    write_failed: &'a Cell<bool>,
    /// The file again (a second handle), to sync what the writer handed
    /// the OS: mcap's writer does not lend its own.
    file: Option<File>,
}

impl<W: Write + Seek> McapFile<'_, W> {
    /// Syncs to disk what was flushed: a chunk reported written survives
    /// the host's power loss, not only the recorder's.
    fn sync_to_disk(&self) -> std::io::Result<()> {
        self.file.as_ref().map_or(Ok(()), File::sync_data)
    }
}

impl<W: Write + Seek> std::ops::Deref for McapFile<'_, W> {
    type Target = mcap::Writer<W>;

    fn deref(&self) -> &Self::Target {
        self.writer
            .as_ref()
            .expect("taken only by close, never used after it, or on drop")
    }
}

impl<W: Write + Seek> std::ops::DerefMut for McapFile<'_, W> {
    fn deref_mut(&mut self) -> &mut Self::Target {
        self.writer
            .as_mut()
            .expect("taken only by close, never used after it, or on drop")
    }
}

impl<W: Write + Seek> Drop for McapFile<'_, W> {
    fn drop(&mut self) {
        if let Some(writer) = self.writer.take()
            && self.write_failed.get()
        {
            std::mem::forget(writer);
        }
    }
}

impl McapFile<'_, BufWriter<File>> {
    /// Finishes the file (its summary and footer) and hands it to the OS,
    /// saying where either fails.
    fn close(&mut self, path: &Path) -> Result<(), RecordError> {
        let failed = self.write_failed;
        self.finish()
            .map_err(|e| mcap_error(&path.display().to_string(), failed, e))?;
        let mut file = self.writer.take().expect("closed once").into_inner();
        file.flush()
            .and_then(|()| file.get_ref().sync_all())
            .map_err(|error| RecordError::Io {
                path: path.display().to_string(),
                error,
            })
    }
}

/// An MCAP writer's error on `name`, the file marked failed (so that it
/// is left unfinished rather than finished twice).
fn mcap_error(name: &str, write_failed: &Cell<bool>, error: mcap::McapError) -> RecordError {
    write_failed.set(true);
    match error {
        // Its own words say only "I/O error from writing": the system's
        // say which ("No space left on device").
        mcap::McapError::Io(error) => RecordError::Io {
            path: name.to_owned(),
            error,
        },
        error => RecordError::Mcap {
            path: name.to_owned(),
            error,
        },
    }
}

/// Creates `path` (and its folder) and adds every channel: the bus
/// topics, each with its JSON Schema, and the two Foxglove views.
fn open_file<'a>(
    path: &Path,
    write_failed: &'a Cell<bool>,
) -> Result<(McapFile<'a, BufWriter<File>>, Channels), RecordError> {
    let name = path.display().to_string();
    let io = |error| RecordError::Io {
        path: name.clone(),
        error,
    };
    let mc = |error| mcap_error(&name, write_failed, error);
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(io)?;
    }
    let file = File::create(path).map_err(io)?;
    let again = file.try_clone().map_err(io)?;
    let mut writer = McapFile {
        writer: Some(
            mcap::WriteOptions::new()
                .profile("graspline")
                .compression(Some(mcap::Compression::Zstd))
                .create(BufWriter::new(file))
                .map_err(mc)?,
        ),
        write_failed,
        file: Some(again),
    };
    let mut channels = Channels {
        ids: HashMap::new(),
        image: 0,
        annotations: 0,
    };
    for (suffix, kind) in topics::ALL {
        let schema = writer
            .add_schema(kind.name(), "jsonschema", &schema_json(kind))
            .map_err(mc)?;
        let id = writer
            .add_channel(schema, &format!("/{suffix}"), "json", &Default::default())
            .map_err(mc)?;
        channels.ids.insert(suffix, id);
    }
    let raw = writer
        .add_schema(
            "foxglove.RawImage",
            "jsonschema",
            json::RAW_IMAGE_SCHEMA.as_bytes(),
        )
        .map_err(mc)?;
    channels.image = writer
        .add_channel(raw, "/objects/image", "json", &Default::default())
        .map_err(mc)?;
    let ann = writer
        .add_schema(
            "foxglove.ImageAnnotations",
            "jsonschema",
            json::IMAGE_ANNOTATIONS_SCHEMA.as_bytes(),
        )
        .map_err(mc)?;
    channels.annotations = writer
        .add_channel(ann, "/objects/annotations", "json", &Default::default())
        .map_err(mc)?;
    Ok((writer, channels))
}

/// How the recorder runs.
#[derive(Debug, Clone, Copy, Default)]
pub struct RecordOptions {
    /// A restart within a run: write the next segment and ask the source
    /// to resend what the earlier ones miss (else a new run: an earlier
    /// run's files are kept aside, [`keep_earlier_run`]).
    pub resume: bool,
    /// Its member number among the recorders.
    pub member: u32,
    /// Go on into the next segment (`run-N.mcap`) after this long, so
    /// that a long run is in bounded files (none: one file per start).
    pub rotate_every: Option<Duration>,
    /// Which earlier files it deletes, at its start and at each rotation.
    pub retention: Retention,
    /// Bytes it keeps free on the recording's file system: below them it
    /// finishes its file and stops ([`RecordError::LowOnSpace`]), rather
    /// than write on until a write fails part-way and the chunk in hand
    /// is lost (0: no check).
    pub min_free_bytes: u64,
}

/// What the recorder wrote.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RecordReport {
    /// Messages written, all channels.
    pub messages: u64,
    /// Messages that did not decode (written nowhere, counted here).
    pub undecodable: u64,
    /// Messages shed, the writer [`MAX_QUEUED_BYTES`] behind.
    pub shed: u64,
    /// Candidates whose object was unfinished [`REMEMBER_FOR`] after
    /// they came: left out of the annotations (their records are written).
    pub aged_out: u64,
}

/// The most the recorder's writer may be behind its subscribers: a
/// minute of a full-rate line (about 1 MiB/s) many times over.
pub const MAX_QUEUED_BYTES: u64 = 256 << 20;

/// How long after the stop a recorder still takes newly heard messages
/// (those heard before it are all written).
const STOP_GRACE: Duration = Duration::from_secs(2);

/// Whether `bytes` are this recorder's own heartbeat.
fn is_own_beat(bytes: &[u8], member: u32) -> bool {
    graspline_proto::codec::decode::<MemberBeat>(bytes).is_ok_and(|b| {
        b.stage == Stage::Recorder && b.member == member && b.pid == std::process::id()
    })
}

/// How often the recorder beats (as the stages do).
const BEAT_EVERY: Duration = Duration::from_millis(100);

/// How long a source must be silent (no ledger) before an orphaned
/// recorder takes it for gone.
const SOURCE_SILENT: Duration = Duration::from_secs(2);

/// How often a chunk is closed and flushed.
const FLUSH_EVERY: Duration = Duration::from_millis(250);

struct Channels {
    ids: HashMap<&'static str, u16>,
    image: u16,
    annotations: u16,
}

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// The candidates of objects not yet finished, for the annotations.
#[derive(Default)]
struct Pending {
    points: HashMap<CandidateId, [f32; 2]>,
    outcomes: HashMap<CandidateId, Option<Stage>>,
    /// When each point came, oldest first: an object whose end never
    /// comes (its source killed and not replaced) is forgotten after
    /// [`REMEMBER_FOR`] rather than kept for the run.
    order: std::collections::VecDeque<(Instant, CandidateId)>,
}

impl Pending {
    fn point(&mut self, id: CandidateId, point: [f32; 2], now: Instant) {
        if self.points.insert(id, point).is_none() {
            self.order.push_back((now, id));
        }
    }

    /// Forgets what came longer ago than [`REMEMBER_FOR`]; gives how many
    /// candidates were still unfinished among them.
    fn forget_old(&mut self, now: Instant) -> u64 {
        let mut aged = 0;
        while let Some(&(t, id)) = self.order.front() {
            if now.saturating_duration_since(t) <= REMEMBER_FOR {
                break;
            }
            self.order.pop_front();
            aged += u64::from(self.points.remove(&id).is_some());
            self.outcomes.remove(&id);
        }
        aged
    }
}

/// Moves an earlier run's files out of `path`'s way, so that a new run
/// never overwrites them: `run.mcap`, `run-1.mcap`, ... become
/// `run.<T>.mcap`, `run.<T>-1.mcap`, ..., `T` the UTC time the earlier run
/// began (its first file's birth time, or where the file system keeps
/// none its last write), `2026-12-24T06-00-12Z`. `graspline report` reads
/// the kept run under its new name, segments and all. Gives its new name.
pub fn keep_earlier_run(path: &Path) -> Result<Option<PathBuf>, RecordError> {
    let files = report::segments(path);
    let Some(first) = files.first() else {
        return Ok(None);
    };
    let io = |p: &Path| {
        let path = p.display().to_string();
        move |error| RecordError::Io { path, error }
    };
    let meta = std::fs::metadata(first).map_err(io(first))?;
    let began = meta
        .created()
        .or_else(|_| meta.modified())
        .map_err(io(first))?;
    let stamp = humantime::format_rfc3339_seconds(began)
        .to_string()
        .replace(':', "-");
    let (stem, ext) = files::stem_and_extension(path);
    // Two runs begun within one second: the second kept gets a number.
    let kept_stem = std::iter::once(format!("{stem}.{stamp}"))
        .chain((1..).map(|i| format!("{stem}.{stamp}.{i}")))
        .find(|s| !path.with_file_name(format!("{s}.{ext}")).exists())
        .expect("some name is free");
    for (i, file) in files.iter().enumerate() {
        let name = match i {
            0 => format!("{kept_stem}.{ext}"),
            i => format!("{kept_stem}-{i}.{ext}"),
        };
        std::fs::rename(file, file.with_file_name(name)).map_err(io(file))?;
    }
    let kept = path.with_file_name(format!("{kept_stem}.{ext}"));
    tracing::info!(
        "kept the earlier run's recording ({} file(s)) as {}",
        files.len(),
        kept.display()
    );
    Ok(Some(kept))
}

/// Records every topic of `bus` into `path` until `stop` is set. A new
/// run (`options.resume` false) first moves an earlier run's files at
/// `path` aside ([`keep_earlier_run`]); a restarted recorder (`resume`)
/// writes the next free sibling and asks the source to resend every
/// terminal record after the last one the earlier files hold; with
/// `rotate_every` it goes on into the next sibling every so often.
/// Once subscribed to every topic it beats as `options.member` of
/// [`Stage::Recorder`] every 100 ms, so that a source told to await it
/// sends nothing it would miss.
pub fn record(
    bus: &Bus,
    path: &Path,
    stop: &StopFlag,
    options: RecordOptions,
) -> Result<RecordReport, RecordError> {
    let RecordOptions { resume, member, .. } = options;
    // A candidate's record is written once: one heard live and again in
    // the resend, or published by a killed source and again by its
    // successor (under another number), is the same candidate's; a
    // restarted recorder knows those its earlier segments hold. Each is
    // remembered for as long as a duplicate can come.
    let mut terminal_ids = RecentIds::new(REMEMBER_FOR);
    let after_seq = if resume {
        let (now, recent_from) = (
            Instant::now(),
            now_ns().saturating_sub(REMEMBER_FOR.as_nanos() as u64),
        );
        let mut last = None;
        // Newest first: once a segment has given a record and began
        // before the remember window, the older ones hold neither the
        // last number nor a record still remembered, and are not read
        // (a long run's restart must not reread all of it while the line
        // waits).
        for segment in report::segments(path).iter().rev() {
            let mut began = u64::MAX;
            report::each_terminal_in(segment, |t, logged_ns| {
                last = last.max(Some(t.seq));
                began = began.min(logged_ns);
                if logged_ns >= recent_from {
                    terminal_ids.insert(t.outcome.id(), now);
                }
            });
            if last.is_some() && began < recent_from {
                break;
            }
        }
        last
    } else {
        keep_earlier_run(path)?;
        None
    };
    let write_failed = Cell::new(false);
    let mut file_path = fresh_path(path);
    let (mut writer, mut channels) = open_file(&file_path, &write_failed)?;
    // The file being written names every error (a rotation moves it on).
    let name = std::cell::RefCell::new(file_path.display().to_string());
    let mc = |error| mcap_error(&name.borrow(), &write_failed, error);
    let mut opened = Instant::now();
    apply_retention(path, &file_path, options.retention);
    let folder = files::recording_folder(path).to_owned();
    let low_on_space = || -> Option<RecordError> {
        let free = files::free_bytes(&folder)?;
        (free < options.min_free_bytes).then(|| RecordError::LowOnSpace {
            folder: folder.display().to_string(),
            free_mib: free >> 20,
            min_mib: options.min_free_bytes >> 20,
        })
    };
    if let Some(e) = low_on_space() {
        writer.close(&file_path)?;
        return Err(e);
    }

    // One raw subscriber per topic, each pumped at once into one channel:
    // a writer that falls behind queues in this process's memory rather
    // than filling the bus's queues, where it would hold up (and after
    // the stall limit fail) the stages' publishing. Up to
    // `MAX_QUEUED_BYTES`: past that a message is shed and counted.
    let (tx, rx) = mpsc::channel::<(usize, u64, Vec<u8>)>();
    let quit = Arc::new(AtomicBool::new(false));
    let queued = Arc::new(AtomicU64::new(0));
    let shed = Arc::new(AtomicU64::new(0));
    let not_ours = Arc::new(AtomicU64::new(0));
    let mut helpers = graspline_pipeline::Helpers::new(Arc::clone(&quit));
    for (i, &(suffix, kind)) in topics::ALL.iter().enumerate() {
        let mut sub = bus.raw_subscriber(&format!("{}/{suffix}", bus.config().root))?;
        let (tx, quit) = (tx.clone(), Arc::clone(&quit));
        let (queued, shed, not_ours) = (
            Arc::clone(&queued),
            Arc::clone(&shed),
            Arc::clone(&not_ours),
        );
        let members = suffix == topics::MEMBERS.suffix();
        let pump = std::thread::spawn(move || -> Result<(), BusError> {
            while !quit.load(Ordering::Relaxed) {
                let deadline = Some(Instant::now() + Duration::from_millis(50));
                let Some(bytes) = sub.recv_with(deadline, <[u8]>::to_vec)? else {
                    continue;
                };
                // Its own heartbeat is not the run's: neither written nor
                // heard (heard, it would hold every stop for the grace
                // period after it).
                if members && is_own_beat(&bytes, member) {
                    continue;
                }
                // Not this topic's kind (junk, another program's): not
                // worth a place in the queue, only a count.
                if graspline_proto::codec::peek_kind(&bytes).ok() != Some(kind) {
                    not_ours.fetch_add(1, Ordering::Relaxed);
                    continue;
                }
                let len = bytes.len() as u64;
                if queued.fetch_add(len, Ordering::Relaxed) + len > MAX_QUEUED_BYTES {
                    queued.fetch_sub(len, Ordering::Relaxed);
                    let n = shed.fetch_add(1, Ordering::Relaxed) + 1;
                    if n.is_power_of_two() {
                        tracing::error!(
                            shed = n,
                            "the writer is {} MiB behind: a message of {suffix} shed \
                             (said again at twice as many)",
                            MAX_QUEUED_BYTES >> 20
                        );
                    }
                    continue;
                }
                if tx.send((i, now_ns(), bytes)).is_err() {
                    break;
                }
            }
            Ok(())
        });
        helpers.add("subscriber", pump);
    }
    drop(tx);
    // Subscribed to every topic: from now on nothing published is missed,
    // and a source awaiting the recorder may start (`LedgerConfig::
    // await_recorder`).
    // Set once it stops for want of room: it then beats as draining, so
    // that the source admits nothing new at once, rather than when the
    // beats stop (objects sent meanwhile would go unrecorded).
    let draining = Arc::new(AtomicBool::new(false));
    {
        let beats = bus.publisher(topics::MEMBERS)?;
        let (quit, draining) = (Arc::clone(&quit), Arc::clone(&draining));
        let beat = std::thread::spawn(move || -> Result<(), BusError> {
            while !quit.load(Ordering::Relaxed) {
                beats.publish(&MemberBeat {
                    stage: Stage::Recorder,
                    member,
                    implementation: "mcap".into(),
                    state: if draining.load(Ordering::Relaxed) {
                        MemberState::Draining
                    } else {
                        MemberState::Serving
                    },
                    pid: std::process::id(),
                    // It decides no candidates.
                    processed: 0,
                    rejected: 0,
                })?;
                std::thread::sleep(BEAT_EVERY);
            }
            Ok(())
        });
        helpers.add("heartbeat", beat);
    }
    // Kept for the whole recording: an iceoryx2 sample whose publisher is
    // gone before the subscriber reads it is lost.
    let _ask = if resume {
        // Subscribed first, then asked: nothing falls between the two.
        let ask = bus.publisher(topics::RESEND)?;
        match ask.wait_for_subscriber(Duration::from_secs(5)) {
            Ok(()) => ask.publish(&graspline_proto::ResendTerminals { after_seq })?,
            Err(e) => tracing::warn!("no source to resend the gap: {e}"),
        }
        Some(ask)
    } else {
        None
    };

    let mut report = RecordReport::default();
    let mut pending = Pending::default();
    let mut sequence = 0u32;
    let mut last_flush = Instant::now();
    let mut last_ledger: Option<Instant> = None;
    // When the stop was seen, on the clock the pumps stamp messages with.
    let mut stopped_at_ns: Option<u64> = None;
    let mut last_heard_ns = 0;
    let mut failed = None;
    let mut failed_space = None;
    loop {
        if let Err(e) = helpers.check() {
            failed = Some(e);
            break;
        }
        // A recorder whose supervisor was killed outlasts the source: the
        // orphaned source still records what was in flight (its ledger
        // beats meanwhile), which would otherwise go unrecorded.
        let source_heard = last_ledger.is_some_and(|t| t.elapsed() < SOURCE_SILENT);
        if stopped_at_ns.is_none() && stop.is_set() && !(stop.orphaned() && source_heard) {
            tracing::info!(
                messages = report.messages,
                "stop asked: taking what is still queued"
            );
            stopped_at_ns = Some(now_ns());
        }
        // Peers on other hosts may go on beating for ever: what is heard
        // a grace period after the stop is not this run's. What was heard
        // before it is written however long the queue takes to drain.
        // (Here, not after the message: skipped ones `continue`.)
        if stopped_at_ns.is_some_and(|t| last_heard_ns > t + STOP_GRACE.as_nanos() as u64) {
            break;
        }
        if last_flush.elapsed() >= FLUSH_EVERY {
            writer.flush().map_err(mc)?;
            writer
                .sync_to_disk()
                .map_err(|e| mc(mcap::McapError::Io(e)))?;
            last_flush = Instant::now();
            terminal_ids.forget_old(last_flush);
            let aged = pending.forget_old(last_flush);
            if aged > 0 {
                report.aged_out += aged;
                tracing::warn!(
                    aged,
                    "candidates of objects unfinished after {} s left out of the annotations",
                    REMEMBER_FOR.as_secs()
                );
            }
            // Stopped while the room kept free still holds what is queued
            // and the file's summary: nothing heard is lost, where a write
            // failed part-way would lose the chunk in hand.
            if stopped_at_ns.is_none()
                && let Some(e) = low_on_space()
            {
                tracing::error!("{e}");
                draining.store(true, Ordering::Relaxed);
                failed_space = Some(e);
                stopped_at_ns = Some(now_ns());
            }
            // A long run in bounded segments: a restart rereads the
            // newest only (the last three minutes' and one before them).
            if stopped_at_ns.is_none()
                && options
                    .rotate_every
                    .is_some_and(|every| opened.elapsed() >= every)
            {
                writer.close(&file_path)?;
                file_path = fresh_path(path);
                (writer, channels) = open_file(&file_path, &write_failed)?;
                *name.borrow_mut() = file_path.display().to_string();
                opened = Instant::now();
                apply_retention(path, &file_path, options.retention);
                tracing::info!("recording on into {}", file_path.display());
            }
        }
        let wait = if stopped_at_ns.is_some() {
            Duration::from_millis(200)
        } else {
            Duration::from_millis(50)
        };
        match rx.recv_timeout(wait) {
            Ok((i, t, bytes)) => {
                queued.fetch_sub(bytes.len() as u64, Ordering::Relaxed);
                last_heard_ns = t;
                let (suffix, kind) = topics::ALL[i];
                if suffix == topics::LEDGER.suffix() {
                    last_ledger = Some(Instant::now());
                }
                let Ok(value) = message_json(kind, &bytes) else {
                    report.undecodable += 1;
                    continue;
                };
                // The candidate of a terminal record: its outcome's one
                // variant (`Accepted` or `Dropped`) names it.
                if suffix == topics::TERMINAL.suffix()
                    && let Some(id) = value["outcome"]
                        .as_object()
                        .and_then(|o| o.values().next())
                        .and_then(json::candidate_id)
                    && !terminal_ids.insert(id, Instant::now())
                {
                    continue;
                }
                let mut write = |channel: u16, data: &[u8]| {
                    sequence = sequence.wrapping_add(1);
                    writer.write_to_known_channel(
                        &mcap::records::MessageHeader {
                            channel_id: channel,
                            sequence,
                            log_time: t,
                            publish_time: t,
                        },
                        data,
                    )
                };
                let data = serde_json::to_vec(&value).expect("JSON values serialise");
                write(channels.ids[suffix], &data).map_err(mc)?;
                report.messages += 1;
                // The Foxglove views.
                if suffix == topics::OBJECTS.suffix() || suffix == topics::REQUESTS.suffix() {
                    if let Ok(o) = graspline_proto::codec::decode::<ObjectImage>(&bytes) {
                        let image = json::raw_image(&o, t);
                        write(channels.image, &serde_json::to_vec(&image).expect("JSON"))
                            .map_err(mc)?;
                    }
                } else if suffix == topics::LOWERING_IN.suffix() {
                    if let Some(id) = json::candidate_id(&value) {
                        let p = &value["point_px"];
                        let point = [
                            p[0].as_f64().unwrap_or(0.0) as f32,
                            p[1].as_f64().unwrap_or(0.0) as f32,
                        ];
                        pending.point(id, point, Instant::now());
                    }
                } else if suffix == topics::TERMINAL.suffix() {
                    if let Ok(term) =
                        graspline_proto::codec::decode::<graspline_proto::Terminal>(&bytes)
                    {
                        let stage = match &term.outcome {
                            Outcome::Accepted(_) => None,
                            Outcome::Dropped(d) => Some(d.stage),
                        };
                        pending.outcomes.insert(term.outcome.id(), stage);
                    }
                } else if suffix == topics::OBJECTS_DONE.suffix()
                    && let Ok(done) =
                        graspline_proto::codec::decode::<graspline_proto::ObjectDone>(&bytes)
                {
                    let ann = json::annotations(
                        done.object_id,
                        &mut pending.points,
                        &mut pending.outcomes,
                        t,
                    );
                    write(
                        channels.annotations,
                        &serde_json::to_vec(&ann).expect("JSON"),
                    )
                    .map_err(mc)?;
                }
            }
            Err(mpsc::RecvTimeoutError::Timeout) => {
                // Stopping: once the queues have been quiet for a while,
                // everything published before the stop is in.
                if stopped_at_ns.is_some() {
                    break;
                }
            }
            Err(mpsc::RecvTimeoutError::Disconnected) => {
                failed = helpers.check().err();
                break;
            }
        }
    }
    // The file is finished before the pumps are waited for: nothing they
    // hear now is written, and a pump slow to wake must not hold back the
    // summary (a recorder killed before `finish` leaves a file without one).
    tracing::info!(
        messages = report.messages,
        after_stop_ms = stopped_at_ns.map(|t| now_ns().saturating_sub(t) / 1_000_000),
        "finishing the file"
    );
    writer.close(&file_path)?;
    report.shed = shed.load(Ordering::Relaxed);
    report.undecodable += not_ours.load(Ordering::Relaxed);
    tracing::info!(shed = report.shed, "file finished");
    if let Some(e) = failed_space {
        return Err(e);
    }
    if let Some(e) = failed {
        return Err(e.into());
    }
    if let Err(e) = helpers.join() {
        // The recording is whole; only a source awaiting it would notice.
        tracing::warn!("after the recording: {e}");
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unfinished_objects_candidates_are_forgotten_after_the_remembering_time() {
        let t0 = Instant::now();
        let id = |object, index| CandidateId {
            object: graspline_proto::ObjectId(object),
            index,
        };
        let mut pending = Pending::default();
        pending.point(id(1, 0), [1.0, 2.0], t0);
        pending.point(id(1, 1), [3.0, 4.0], t0);
        pending.outcomes.insert(id(1, 0), None);
        pending.point(id(2, 0), [5.0, 6.0], t0 + Duration::from_secs(60));
        assert_eq!(pending.forget_old(t0 + REMEMBER_FOR), 0);
        assert_eq!(
            pending.forget_old(t0 + REMEMBER_FOR + Duration::from_secs(1)),
            2
        );
        assert_eq!(pending.points.len(), 1);
        assert!(pending.outcomes.is_empty());
        // An object annotated meanwhile (its points taken) counts nothing.
        pending.points.clear();
        assert_eq!(pending.forget_old(t0 + 2 * REMEMBER_FOR), 0);
        assert!(pending.order.is_empty());
    }

    /// A disk that fills after `room` bytes.
    struct SmallDisk {
        file: std::io::Cursor<Vec<u8>>,
        room: usize,
    }

    impl Write for SmallDisk {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            if self.file.get_ref().len() + buf.len() > self.room {
                return Err(std::io::Error::from(std::io::ErrorKind::StorageFull));
            }
            self.file.write(buf)
        }

        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    impl Seek for SmallDisk {
        fn seek(&mut self, to: std::io::SeekFrom) -> std::io::Result<u64> {
            self.file.seek(to)
        }
    }

    /// Writes messages until the disk is full; gives the writer (none
    /// when the disk cannot hold the file's start).
    fn fill(room: usize) -> Option<mcap::Writer<SmallDisk>> {
        let disk = SmallDisk {
            file: Default::default(),
            room,
        };
        let mut writer = mcap::WriteOptions::new()
            .compression(None)
            .chunk_size(Some(200))
            .create(disk)
            .ok()?;
        let Ok(channel) = writer.add_channel(0, "/t", "json", &Default::default()) else {
            return Some(writer);
        };
        for sequence in 0.. {
            let header = mcap::records::MessageHeader {
                channel_id: channel,
                sequence,
                log_time: 0,
                publish_time: 0,
            };
            if writer.write_to_known_channel(&header, &[7; 50]).is_err() {
                break;
            }
        }
        Some(writer)
    }

    #[test]
    fn a_recording_whose_disk_filled_is_dropped_without_a_panic() {
        let quiet = std::panic::take_hook();
        std::panic::set_hook(Box::new(|_| {}));
        let dropped = |guarded: bool| {
            (0..1500)
                .filter_map(fill)
                .map(|writer| {
                    let failed = Cell::new(true);
                    std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                        if guarded {
                            drop(McapFile {
                                writer: Some(writer),
                                write_failed: &failed,
                                file: None,
                            })
                        } else {
                            drop(writer)
                        }
                    }))
                    .is_err()
                })
                .filter(|&panicked| panicked)
                .count()
        };
        let (bare, guarded) = (dropped(false), dropped(true));
        std::panic::set_hook(quiet);
        // What the guard is for: where the disk fills as a chunk starts,
        // mcap's own drop panics.
        assert!(bare > 0, "mcap's drop no longer panics: the guard may go");
        assert_eq!(guarded, 0);
    }
}
