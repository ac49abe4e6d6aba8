//! `graspline report`: what a recording says. Counts by stage and reason
//! from the terminal records, latency per stage from the times each
//! candidate was heard on each stage's topic, the overlays of its
//! objects, and each drop-out with its evidence (filtered by
//! [`DropFilter`]).

use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::Path;

use graspline_proto::{
    CandidateId, DropEvent, ObjectId, ObjectImage, Outcome, ReasonCode, Stage, Terminal, topics,
};
use serde::Serialize;

use crate::messages::Messages;
use crate::overlay::{Mark, draw};

/// Why a recording could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// The file could not be read.
    #[error("{path}: {error}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        error: std::io::Error,
    },
    /// Not an MCAP file, or broken before its first message.
    #[error("{path}: not a readable MCAP recording: {error}")]
    Mcap {
        /// The file.
        path: String,
        /// Why.
        error: mcap::McapError,
    },
}

/// Median and 99th percentile, ms.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct Latency {
    /// Samples.
    pub n: usize,
    /// Median, ms.
    pub p50_ms: f64,
    /// 99th percentile, ms.
    pub p99_ms: f64,
}

impl Latency {
    fn of(mut ms: Vec<f64>) -> Option<Self> {
        if ms.is_empty() {
            return None;
        }
        ms.sort_by(f64::total_cmp);
        let at = |p: f64| ms[((ms.len() - 1) as f64 * p).round() as usize];
        Some(Self {
            n: ms.len(),
            p50_ms: at(0.5),
            p99_ms: at(0.99),
        })
    }
}

/// Drop-outs of one stage for one reason.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct DropCount {
    /// The stage.
    pub stage: &'static str,
    /// The reason code.
    pub reason: &'static str,
    /// How many.
    pub count: u64,
}

/// What a recording says.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Report {
    /// The file asked for.
    pub file: String,
    /// Every file read (a restarted recorder's segments follow the first).
    pub files: Vec<String>,
    /// Whether it ended cleanly (a killed recorder leaves no summary).
    pub complete: bool,
    /// Files that are damaged, not merely cut short (a record longer than
    /// any the recorder writes, a chunk failing its CRC), each with what
    /// is wrong: read up to the damage, the rest of the file skipped.
    pub damaged: Vec<String>,
    /// When its first and last messages were logged, ns since the Unix
    /// epoch (none in a recording without messages).
    pub logged_ns: Option<(u64, u64)>,
    /// Messages per channel.
    pub channels: BTreeMap<String, u64>,
    /// Distinct objects seen.
    pub objects: usize,
    /// Objects finished (`objects/done`).
    pub objects_done: usize,
    /// Distinct candidates sent to Lowering, as recorded.
    pub candidates: usize,
    /// Candidates the source made, by its objects' done records. The
    /// recorder keeps every terminal record (a gap is resent), but misses
    /// the other messages sent while it was down: where this is more than
    /// `candidates`, the difference was sent unrecorded.
    pub candidates_made: usize,
    /// Terminal records.
    pub terminal: usize,
    /// Distinct candidates among the terminal records.
    pub terminal_unique: usize,
    /// Candidates sent with no terminal record.
    pub missing: usize,
    /// Accepted grasps.
    pub accepted: u64,
    /// Drop-outs by stage and reason.
    pub dropped: Vec<DropCount>,
    /// Candidates sent more than once.
    pub replayed: u64,
    /// Stage terminal events beyond the first per candidate (absorbed).
    pub duplicate_stage_events: u64,
    /// Per stage: from entering the stage's topic to leaving it.
    pub latency: BTreeMap<&'static str, Latency>,
    /// From the first sending to the terminal record.
    pub end_to_end: Option<Latency>,
    /// Messages on the pipeline's channels that could not be read (not
    /// JSON, or an object or terminal record of another shape: a
    /// recording of another version): left out of everything above.
    pub unreadable: u64,
}

#[derive(Default)]
struct Seen {
    at: HashMap<(CandidateId, &'static str), u64>,
}

impl Seen {
    fn first(&mut self, id: CandidateId, topic: &'static str, t: u64) {
        self.at.entry((id, topic)).or_insert(t);
    }
    fn get(&self, id: CandidateId, topic: &'static str) -> Option<u64> {
        self.at.get(&(id, topic)).copied()
    }
}

/// Everything needed to draw a recording's objects and list its
/// decisions.
pub struct Recorded {
    /// The report.
    pub report: Report,
    /// Object images by id.
    pub objects: BTreeMap<ObjectId, ObjectImage>,
    /// Marks per object.
    pub marks: BTreeMap<ObjectId, Vec<Mark>>,
    /// Every terminal record in the order recorded, with the time the
    /// recorder logged it (ns since the Unix epoch).
    pub terminals: Vec<(u64, Terminal)>,
}

/// Which drop-outs to list: every field given must match.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DropFilter {
    /// The stage that dropped it.
    pub stage: Option<Stage>,
    /// Its reason code.
    pub reason: Option<ReasonCode>,
    /// Its object.
    pub object: Option<ObjectId>,
    /// Logged at or after (ns since the Unix epoch).
    pub since_ns: Option<u64>,
    /// Logged before (ns since the Unix epoch).
    pub until_ns: Option<u64>,
}

impl DropFilter {
    /// Whether a drop-out logged at `t_ns` is one asked for.
    pub fn matches(&self, t_ns: u64, d: &DropEvent) -> bool {
        self.stage.is_none_or(|s| s == d.stage)
            && self.reason.is_none_or(|r| r == d.reason)
            && self.object.is_none_or(|o| o == d.id.object)
            && self.since_ns.is_none_or(|t| t_ns >= t)
            && self.until_ns.is_none_or(|t| t_ns < t)
    }
}

impl Recorded {
    /// The drop-outs `filter` asks for, in the order recorded, with their
    /// log times.
    pub fn drops<'a>(
        &'a self,
        filter: &'a DropFilter,
    ) -> impl Iterator<Item = (u64, &'a DropEvent)> + 'a {
        self.terminals
            .iter()
            .filter_map(|(t, term)| match &term.outcome {
                Outcome::Dropped(d) if filter.matches(*t, d) => Some((*t, d)),
                _ => None,
            })
    }
}

fn id_of(v: &serde_json::Value) -> Option<CandidateId> {
    crate::json::candidate_id(v)
}

pub use crate::files::segments;

/// When a recording's first and last messages were logged (ns since the
/// epoch), from its files' summaries alone: a few KiB read at each file's
/// end, however long the run. `None` where a file has no summary (its
/// recorder was killed, or is still writing): only reading it says.
pub fn logged_span(path: &Path) -> Option<(u64, u64)> {
    use mcap::sans_io::summary_reader::{SummaryReadEvent, SummaryReader, SummaryReaderOptions};
    use std::io::{Read, Seek};
    let mut span: Option<(u64, u64)> = None;
    for file in segments(path) {
        let mut f = std::fs::File::open(&file).ok()?;
        // Bounded by the file: a record that claims more (a crafted or
        // damaged length) would have its claim allocated and zeroed.
        let len = f.metadata().ok()?.len();
        let mut reader = SummaryReader::new_with_options(
            SummaryReaderOptions::default()
                .with_file_size(len)
                .with_record_length_limit(crate::messages::MAX_RECORD_BYTES),
        );
        while let Some(event) = reader.next_event() {
            match event.ok()? {
                SummaryReadEvent::ReadRequest(need) => {
                    // As in `Messages`: never more than the file holds.
                    let at = f.stream_position().ok()?;
                    if need as u64 > len.saturating_sub(at) {
                        return None;
                    }
                    let n = f.read(reader.insert(need)).ok()?;
                    reader.notify_read(n);
                }
                SummaryReadEvent::SeekRequest(to) => reader.notify_seeked(f.seek(to).ok()?),
            }
        }
        let stats = reader.finish()?.stats?;
        if stats.message_count == 0 {
            continue;
        }
        let (a, b) = (stats.message_start_time, stats.message_end_time);
        span = Some(span.map_or((a, b), |(x, y)| (x.min(a), y.max(b))));
    }
    span
}

/// Calls `each` with every terminal record one file holds and the time
/// it was logged (ns since the epoch), in the file's order (a killed
/// recorder's file reads up to its last whole chunk).
pub fn each_terminal_in(path: &Path, mut each: impl FnMut(&Terminal, u64)) {
    let Ok(messages) = Messages::open(path) else {
        return;
    };
    for m in messages {
        let Ok(m) = m else { break };
        if m.topic.strip_prefix('/') == Some(topics::TERMINAL.suffix())
            && let Ok(v) = serde_json::from_slice::<serde_json::Value>(&m.data)
            && let Ok(t) = serde_json::from_value::<Terminal>(unbase64(v))
        {
            each(&t, m.log_time);
        }
    }
}

/// Reads a recording: `path` and the segments after it, as one.
pub fn read(path: &Path) -> Result<Recorded, ReportError> {
    let name = path.display().to_string();
    let files = segments(path);
    if files.is_empty() {
        return Err(ReportError::Io {
            path: name,
            error: std::io::Error::new(std::io::ErrorKind::NotFound, "no such recording"),
        });
    }
    let mut streams = Vec::new();
    for f in &files {
        let path = f.display().to_string();
        streams.push(Messages::open(f).map_err(|error| match error {
            mcap::McapError::Io(error) => ReportError::Io { path, error },
            error => ReportError::Mcap { path, error },
        })?);
    }
    let last = streams.len() - 1;
    let mut complete = true;
    let mut channels: BTreeMap<String, u64> = BTreeMap::new();
    let mut seen = Seen::default();
    let mut objects = BTreeMap::new();
    let mut done = HashMap::new();
    let mut sent = HashSet::new();
    let mut points: HashMap<CandidateId, [f32; 2]> = HashMap::new();
    let mut terminals: Vec<(u64, Terminal)> = Vec::new();
    let mut stage_events: HashMap<CandidateId, u64> = HashMap::new();
    let mut unreadable = 0;
    let mut logged_ns: Option<(u64, u64)> = None;
    let suffix = |t: &str| -> Option<&'static str> {
        topics::ALL
            .iter()
            .map(|(s, _)| *s)
            .find(|s| t.strip_prefix('/') == Some(*s))
    };
    let mut damaged = Vec::new();
    let mut read_any = false;
    let messages = streams.into_iter().enumerate().flat_map(|(i, stream)| {
        // A killed recorder's file ends at a torn chunk: everything before
        // is good. Only the last file's ending says whether it is complete.
        let mut ended = false;
        stream.map_while(move |m| match m {
            Ok(m) => Some(Ok(m)),
            Err(e) if !ended => {
                ended = true;
                Some(Err((i, e)))
            }
            Err(_) => None,
        })
    });
    for message in messages {
        let message = match message {
            Ok(m) => m,
            Err((i, mcap::McapError::UnexpectedEof)) => {
                complete &= i != last;
                continue;
            }
            Err((i, error)) => {
                complete &= i != last;
                damaged.push((files[i].display().to_string(), error));
                continue;
            }
        };
        read_any = true;
        let t = message.log_time;
        logged_ns = Some(logged_ns.map_or((t, t), |(a, b)| (a.min(t), b.max(t))));
        let topic = &*message.topic;
        match channels.get_mut(topic) {
            Some(n) => *n += 1,
            None => {
                channels.insert(topic.to_owned(), 1);
            }
        }
        let Some(s) = suffix(topic) else { continue };
        let Ok(v) = serde_json::from_slice::<serde_json::Value>(&message.data) else {
            unreadable += 1;
            continue;
        };
        match s {
            _ if s == topics::OBJECTS.suffix() || s == topics::REQUESTS.suffix() => {
                match object_from_json(&v) {
                    Some(o) => {
                        objects.entry(o.object_id).or_insert(o);
                    }
                    None => unreadable += 1,
                }
            }
            _ if s == topics::LOWERING_IN.suffix()
                || s == topics::CLOSING_IN.suffix()
                || s == topics::LIFTING_IN.suffix() =>
            {
                if let Some(id) = id_of(&v) {
                    seen.first(id, s, t);
                    if s == topics::LOWERING_IN.suffix() {
                        sent.insert(id);
                        let p = &v["point_px"];
                        points.insert(
                            id,
                            [
                                p[0].as_f64().unwrap_or(0.0) as f32,
                                p[1].as_f64().unwrap_or(0.0) as f32,
                            ],
                        );
                    }
                }
            }
            _ if s == topics::ACCEPTED.suffix() || s == topics::DROPPED.suffix() => {
                if let Some(id) = id_of(&v) {
                    seen.first(id, "decided", t);
                    *stage_events.entry(id).or_insert(0) += 1;
                }
            }
            _ if s == topics::TERMINAL.suffix() => {
                match serde_json::from_value::<Terminal>(unbase64(v)) {
                    Ok(term) => terminals.push((t, term)),
                    Err(_) => unreadable += 1,
                }
            }
            _ if s == topics::OBJECTS_DONE.suffix() => {
                if let Some(o) = v["object_id"].as_u64() {
                    let made = v["candidates"].as_u64().unwrap_or(0) as usize;
                    done.insert(ObjectId(o), made);
                }
            }
            _ => {}
        }
    }
    let mut unique = HashSet::new();
    let mut accepted = 0;
    let mut dropped: BTreeMap<(Stage, &'static str), u64> = BTreeMap::new();
    let mut replayed = 0;
    let mut e2e = Vec::new();
    let mut marks: BTreeMap<ObjectId, Vec<Mark>> = BTreeMap::new();
    let mut stage_ms: BTreeMap<&'static str, Vec<f64>> = BTreeMap::new();
    for (_, term) in &terminals {
        let id = term.outcome.id();
        unique.insert(id);
        replayed += (term.attempts > 1) as u64;
        e2e.push(term.latency_us as f64 / 1e3);
        let mark = Mark::new(points.get(&id).copied().unwrap_or([0.0; 2]), &term.outcome);
        marks.entry(id.object).or_default().push(mark);
        match &term.outcome {
            Outcome::Accepted(_) => accepted += 1,
            Outcome::Dropped(d) => *dropped.entry((d.stage, d.reason.as_str())).or_insert(0) += 1,
        }
        // Per stage: entering its topic to entering the next (or to the
        // decision, for the stage that ended it). Replayed candidates are
        // left out: their first sighting belongs to the lost attempt.
        if term.attempts > 1 {
            continue;
        }
        let order = [
            ("lowering", topics::LOWERING_IN.suffix()),
            ("closing", topics::CLOSING_IN.suffix()),
            ("lifting", topics::LIFTING_IN.suffix()),
        ];
        for (i, (stage, topic)) in order.iter().enumerate() {
            let Some(t0) = seen.get(id, topic) else { break };
            let t1 = order
                .get(i + 1)
                .and_then(|(_, next)| seen.get(id, next))
                .or_else(|| seen.get(id, "decided"));
            if let Some(t1) = t1.filter(|&t1| t1 >= t0) {
                stage_ms
                    .entry(stage)
                    .or_default()
                    .push((t1 - t0) as f64 / 1e6);
            }
        }
    }
    // Damage before any message anywhere: nothing of it is a recording.
    if !read_any && !damaged.is_empty() {
        let (path, error) = damaged.swap_remove(0);
        return Err(ReportError::Mcap { path, error });
    }
    for (path, error) in &damaged {
        tracing::warn!("{path}: damaged ({error}); the rest of it is skipped");
    }
    let duplicate_stage_events = stage_events.values().map(|&n| n.saturating_sub(1)).sum();
    let report = Report {
        file: name,
        files: files.iter().map(|f| f.display().to_string()).collect(),
        complete,
        damaged: damaged
            .iter()
            .map(|(path, error)| format!("{path}: {error}"))
            .collect(),
        logged_ns,
        channels,
        objects: objects.len(),
        objects_done: done.len(),
        candidates: sent.len(),
        candidates_made: done.values().sum(),
        terminal: terminals.len(),
        terminal_unique: unique.len(),
        missing: sent.difference(&unique).count(),
        accepted,
        dropped: dropped
            .into_iter()
            .map(|((stage, reason), count)| DropCount {
                stage: stage.as_str(),
                reason,
                count,
            })
            .collect(),
        replayed,
        duplicate_stage_events,
        latency: stage_ms
            .into_iter()
            .filter_map(|(s, v)| Some((s, Latency::of(v)?)))
            .collect(),
        end_to_end: Latency::of(e2e),
        unreadable,
    };
    Ok(Recorded {
        report,
        objects,
        marks,
        terminals,
    })
}

/// Undoes the recorder's base64 of image bytes, so the JSON reads back
/// into the wire types.
fn unbase64(mut v: serde_json::Value) -> serde_json::Value {
    use base64::Engine;
    fn walk(v: &mut serde_json::Value) {
        match v {
            serde_json::Value::Object(map) => {
                if map.contains_key("width") && map.contains_key("height") {
                    for field in ["bits", "data"] {
                        if let Some(serde_json::Value::String(s)) = map.get(field)
                            && let Ok(bytes) = base64::engine::general_purpose::STANDARD.decode(s)
                        {
                            map.insert(field.into(), bytes.into());
                        }
                    }
                }
                map.values_mut().for_each(walk);
            }
            serde_json::Value::Array(items) => items.iter_mut().for_each(walk),
            _ => {}
        }
    }
    walk(&mut v);
    v
}

fn object_from_json(v: &serde_json::Value) -> Option<ObjectImage> {
    // The mask's own size checks apply on the way in (serde try_from).
    serde_json::from_value(unbase64(v.clone())).ok()
}

/// Writes one overlay PNG per recorded object into `dir`; returns how
/// many.
pub fn write_overlays(recorded: &Recorded, dir: &Path, limit: usize) -> std::io::Result<usize> {
    std::fs::create_dir_all(dir)?;
    let mut n = 0;
    for (id, marks) in recorded.marks.iter().take(limit) {
        let Some(o) = recorded.objects.get(id) else {
            continue;
        };
        // The tips of the gripper the object was planned for (a recording
        // from before they rode with it reads as the design gripper's).
        let tip = (o.tips.tip_depth_m, o.tips.tip_width_m);
        let img = draw(&o.mask, o.m_per_px, marks, tip);
        img.save_with_format(
            dir.join(format!("object-{}.png", id.0)),
            image::ImageFormat::Png,
        )
        .map_err(std::io::Error::other)?;
        n += 1;
    }
    Ok(n)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn drop_of(object: u64, stage: Stage, reason: ReasonCode) -> DropEvent {
        DropEvent {
            id: CandidateId {
                object: ObjectId(object),
                index: 0,
            },
            of: 1,
            stage,
            reason,
            detail: String::new(),
            evidence: Vec::new(),
        }
    }

    #[test]
    fn a_recordings_unreadable_messages_are_counted_and_older_objects_read() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("run.mcap");
        let mut writer = mcap::WriteOptions::new()
            .create(std::io::BufWriter::new(
                std::fs::File::create(&path).unwrap(),
            ))
            .unwrap();
        let objects = writer
            .add_channel(0, "/objects", "json", &Default::default())
            .unwrap();
        let object = |id: u64| ObjectImage {
            object_id: ObjectId(id),
            m_per_px: 0.002,
            mask: graspline_proto::BinaryMask::from_packed(8, 1, vec![0b0011_1100]).unwrap(),
            physics: graspline_proto::PhysicalParams::preset(graspline_proto::Material::Steel),
            clearance_m: graspline_proto::DEFAULT_CLEARANCE_M,
            tips: Default::default(),
        };
        // An object recorded before physics carried the grip force, one
        // of some other shape, and bytes that are not JSON.
        let mut older = crate::json::message_json(
            graspline_proto::MessageKind::ObjectImage,
            &graspline_proto::codec::encode(&object(1)),
        )
        .unwrap();
        older["physics"]
            .as_object_mut()
            .unwrap()
            .remove("grip_force_n");
        let bodies = [
            serde_json::to_vec(&older).unwrap(),
            br#"{"object_id": "seven"}"#.to_vec(),
            b"\xff not json".to_vec(),
        ];
        for (i, data) in bodies.iter().enumerate() {
            let header = mcap::records::MessageHeader {
                channel_id: objects,
                sequence: i as u32,
                log_time: i as u64,
                publish_time: i as u64,
            };
            writer.write_to_known_channel(&header, data).unwrap();
        }
        writer.finish().unwrap();
        drop(writer);

        let recorded = read(&path).unwrap();
        assert_eq!(recorded.report.objects, 1);
        assert_eq!(recorded.objects[&ObjectId(1)], object(1));
        assert_eq!(recorded.report.unreadable, 2);
        assert!(recorded.report.damaged.is_empty());

        // A second segment whose first record claims a terabyte: named
        // as damaged and skipped, and the first segment still read.
        let mut crafted = mcap::MAGIC.to_vec();
        crafted.push(mcap::records::op::MESSAGE);
        crafted.extend((1u64 << 40).to_le_bytes());
        crafted.extend([0u8; 32]);
        let second = dir.path().join("run-1.mcap");
        std::fs::write(&second, &crafted).unwrap();
        let recorded = read(&path).unwrap();
        assert_eq!(recorded.report.objects, 1);
        assert_eq!(recorded.report.damaged.len(), 1, "{:?}", recorded.report);
        assert!(recorded.report.damaged[0].contains("run-1.mcap"));
        assert!(!recorded.report.complete);
        // Alone, it is no recording at all, and the error names it.
        let Err(err) = read(&second) else {
            panic!("a damaged file alone read as a recording")
        };
        let err = err.to_string();
        assert!(err.contains("run-1.mcap"), "{err}");
    }

    #[test]
    fn a_drop_filter_matches_only_what_every_given_field_allows() {
        let d = drop_of(7, Stage::Closing, ReasonCode::PushedOut);
        assert!(DropFilter::default().matches(5, &d));
        let by = |f: DropFilter| f.matches(5, &d);
        assert!(by(DropFilter {
            stage: Some(Stage::Closing),
            reason: Some(ReasonCode::PushedOut),
            object: Some(ObjectId(7)),
            since_ns: Some(5),
            until_ns: Some(6),
        }));
        assert!(!by(DropFilter {
            stage: Some(Stage::Lifting),
            ..DropFilter::default()
        }));
        assert!(!by(DropFilter {
            reason: Some(ReasonCode::SlipsWhileLifting),
            ..DropFilter::default()
        }));
        assert!(!by(DropFilter {
            object: Some(ObjectId(8)),
            ..DropFilter::default()
        }));
        // Since is inclusive, until is not.
        assert!(!by(DropFilter {
            since_ns: Some(6),
            ..DropFilter::default()
        }));
        assert!(!by(DropFilter {
            until_ns: Some(5),
            ..DropFilter::default()
        }));
    }
}
