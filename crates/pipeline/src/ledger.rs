//! The source's ledger: which candidates are in flight, where each is and
//! which member holds it; which to send again; the one terminal record of
//! each. Pure logic over messages and instants, so every rule is tested
//! in-process without a bus or a clock.
//!
//! The rules (ARCHITECTURE.md, "Candidate accounting"):
//! - a candidate is addressed to one serving member of every stage when
//!   sent (the least loaded; ties to the lowest member id);
//! - its position is followed on the stage topics; it is sent again from
//!   the start, to live members, when the member holding it is no longer
//!   heard from or it has made no progress for `replay_after`;
//! - the first terminal event of a candidate becomes its [`Terminal`]
//!   record; later ones (a replay racing a slow original) are counted as
//!   duplicates and go no further.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::time::{Duration, Instant};

use crate::journal::{Entry, InFlight, Snapshot};
use crate::recent::RecentIds;
use graspline_proto::{
    Candidate, CandidateId, LedgerStatus, MemberBeat, MemberLoad, MemberState, ObjectDone,
    ObjectId, ObjectImage, Outcome, ReasonCount, Route, Stage, Terminal,
};

/// Limits and timeouts of the ledger.
#[derive(Debug, Clone, PartialEq)]
pub struct LedgerConfig {
    /// Most candidates in flight before the source holds back new objects
    /// (default 240: eight objects of 30).
    pub window: usize,
    /// A member not heard from for this long is gone (default 1 s; it
    /// beats every 100 ms). Only speed depends on it: a member wrongly
    /// declared gone costs a replay, and dedup absorbs the duplicate.
    pub member_timeout: Duration,
    /// A candidate that made no progress for this long, held by a member
    /// that decided nothing for as long (alive but stuck), is sent again
    /// (default 10 s).
    pub replay_after: Duration,
    /// Send nothing while no recorder beats (default false): a run that
    /// records must not send objects before the recorder subscribed, or
    /// their pictures and sendings reach nobody (the bus keeps no
    /// history; only the terminal records can be resent).
    pub await_recorder: bool,
    /// How long a recorded candidate is remembered, to count a late
    /// second terminal event as a duplicate (default
    /// [`crate::recent::REMEMBER_FOR`]); one later is ignored as unknown,
    /// the same outcome.
    pub remember_for: Duration,
}

impl Default for LedgerConfig {
    fn default() -> Self {
        Self {
            window: 240,
            member_timeout: Duration::from_secs(1),
            replay_after: Duration::from_secs(10),
            await_recorder: false,
            remember_for: crate::recent::REMEMBER_FOR,
        }
    }
}

/// The stages a candidate visits, in order.
pub const STAGES: [Stage; 3] = [Stage::Lowering, Stage::Closing, Stage::Lifting];

#[derive(Debug)]
struct Member {
    state: MemberState,
    implementation: String,
    last_heard: Instant,
    processed: u64,
    /// When its decided count last grew (a busy member is not stalled,
    /// however long its queue).
    last_progress: Instant,
    /// The process answering to this member id.
    pid: u32,
    /// When that process took the id over from another one: a supervisor
    /// restarted on its host numbers its members from 1 again, and the
    /// new process never received what was handed to the old one.
    replaced_at: Option<Instant>,
    /// The process it replaced.
    previous_pid: Option<u32>,
    /// Two live processes were heard under the id (said once).
    shared: bool,
}

#[derive(Debug)]
struct Track {
    /// As first sent (patch, no pose): what a replay sends again.
    original: Candidate,
    stage: Stage,
    route: Route,
    first_sent: Instant,
    progressed: Instant,
    attempts: u8,
    /// Taken over from a killed source's journal: where it is and whether
    /// its terminal event was already heard are unknown, so it is sent
    /// again if nothing is heard of it for `replay_after`.
    restored: bool,
}

#[derive(Debug)]
struct ObjectTrack {
    image: ObjectImage,
    candidates: u16,
    remaining: u16,
    accepted: u16,
    started: Instant,
}

/// What the source must publish: the object (for the simulator twins)
/// and its candidates, addressed.
#[derive(Debug, Clone, PartialEq)]
pub struct Send {
    /// The object the candidates lie on.
    pub object: ObjectImage,
    /// The candidates, routed.
    pub candidates: Vec<Candidate>,
}

/// What a terminal event led to.
#[derive(Debug, Clone, PartialEq)]
pub enum Heard {
    /// The first terminal event of a candidate in flight: its record, and
    /// the object's summary when it was its last candidate.
    Recorded(Terminal, Option<ObjectDone>),
    /// A second terminal event of a candidate already recorded.
    Duplicate,
    /// A candidate this ledger never sent (another run's, a restarted
    /// source's predecessor's).
    Unknown,
}

/// The ledger.
#[derive(Debug)]
pub struct Ledger {
    config: LedgerConfig,
    members: BTreeMap<(Stage, u32), Member>,
    tracks: HashMap<CandidateId, Track>,
    objects: HashMap<ObjectId, ObjectTrack>,
    recorded: RecentIds,
    next_seq: u64,
    objects_admitted: u64,
    objects_done: u64,
    accepted: u64,
    dropped: BTreeMap<(Stage, graspline_proto::ReasonCode), u64>,
    replays: u64,
    duplicates: u64,
    /// Beats of new members refused, the ledger full.
    members_refused: u64,
}

impl Ledger {
    /// An empty ledger.
    pub fn new(config: LedgerConfig) -> Self {
        Self {
            recorded: RecentIds::new(config.remember_for),
            config,
            members: BTreeMap::new(),
            tracks: HashMap::new(),
            objects: HashMap::new(),
            next_seq: 0,
            objects_admitted: 0,
            objects_done: 0,
            accepted: 0,
            dropped: BTreeMap::new(),
            replays: 0,
            duplicates: 0,
            members_refused: 0,
        }
    }

    /// Notes a member's heartbeat. True when the member set or a state
    /// changed (worth publishing the status at once).
    pub fn hear_member(&mut self, beat: &MemberBeat, now: Instant) -> bool {
        let key = (beat.stage, beat.member);
        let old = self.members.get(&key);
        // A plant has a dozen members; beats of more (a peer inventing
        // ids) would grow the ledger and its status past their limits.
        if old.is_none() && self.members.len() >= graspline_proto::limits::MAX_MEMBERS {
            self.members_refused += 1;
            if self.members_refused.is_power_of_two() {
                tracing::warn!(
                    refused = self.members_refused,
                    "a beat of {} member {} refused: {} members are known already, the most \
                     a ledger keeps (said again at twice as many)",
                    beat.stage.as_str(),
                    beat.member,
                    self.members.len()
                );
            }
            return false;
        }
        let changed = old.is_none_or(|m| m.state != beat.state);
        let last_progress = match old {
            Some(m) if m.pid == beat.pid && m.processed == beat.processed => m.last_progress,
            _ => now,
        };
        let (replaced_at, previous_pid, shared) = match old {
            None => (None, None, false),
            Some(m) if m.pid == beat.pid => (m.replaced_at, m.previous_pid, m.shared),
            // The process it replaced beats again: two processes share
            // the id (one host's `up` started twice); no rebirth.
            Some(m) if m.previous_pid == Some(beat.pid) => {
                if !m.shared {
                    tracing::warn!(
                        "two processes ({} and {}) beat as {} member {}: is one host's `graspline up` running twice?",
                        m.pid,
                        beat.pid,
                        beat.stage.as_str(),
                        beat.member
                    );
                }
                (m.replaced_at, Some(m.pid), true)
            }
            Some(m) => (Some(now), Some(m.pid), m.shared),
        };
        self.members.insert(
            key,
            Member {
                state: beat.state,
                implementation: beat.implementation.clone(),
                last_heard: now,
                processed: beat.processed,
                last_progress,
                pid: beat.pid,
                replaced_at,
                previous_pid,
                shared,
            },
        );
        changed
    }

    /// Candidates in flight.
    pub fn in_flight(&self) -> usize {
        self.tracks.len()
    }

    /// Whether an object of `n` candidates may be sent now: a serving
    /// member for every stage (and the recorder, when awaited) and room in
    /// the window (an object larger than the window is sent alone).
    pub fn can_admit(&self, n: usize) -> bool {
        let room = self.tracks.is_empty() || self.tracks.len() + n <= self.config.window;
        room && self.recorded() && STAGES.iter().all(|&s| self.serving(s).next().is_some())
    }

    /// Whether what is sent now is recorded, as far as the ledger was told
    /// to care ([`LedgerConfig::await_recorder`]).
    fn recorded(&self) -> bool {
        !self.config.await_recorder || self.serving(Stage::Recorder).next().is_some()
    }

    fn serving(&self, stage: Stage) -> impl Iterator<Item = u32> + '_ {
        self.members
            .iter()
            .filter(move |((s, _), m)| *s == stage && m.state == MemberState::Serving)
            .map(|((_, id), _)| *id)
    }

    fn loads(&self) -> HashMap<(Stage, u32), u32> {
        let mut loads = HashMap::new();
        for t in self.tracks.values() {
            // A candidate will still visit every stage from its current
            // one on; it loads each member it is addressed to until then.
            for &s in STAGES.iter().filter(|&&s| s >= t.stage) {
                if let Some(m) = t.route.member(s) {
                    *loads.entry((s, m)).or_insert(0) += 1;
                }
            }
        }
        loads
    }

    fn pick(&self, stage: Stage, loads: &mut HashMap<(Stage, u32), u32>) -> Option<u32> {
        let best = self
            .serving(stage)
            .min_by_key(|&m| (loads.get(&(stage, m)).copied().unwrap_or(0), m))?;
        *loads.entry((stage, best)).or_insert(0) += 1;
        Some(best)
    }

    fn route(&self, loads: &mut HashMap<(Stage, u32), u32>) -> Option<Route> {
        Some(Route {
            lowering: self.pick(Stage::Lowering, loads)?,
            closing: self.pick(Stage::Closing, loads)?,
            lifting: self.pick(Stage::Lifting, loads)?,
        })
    }

    /// Takes an object and its candidates into the ledger and addresses
    /// them. `None` (and nothing taken) without a serving member for
    /// every stage, or without the recorder it awaits. An object without
    /// candidates is done at once: the returned summary says so.
    pub fn admit(
        &mut self,
        object: ObjectImage,
        candidates: Vec<Candidate>,
        now: Instant,
    ) -> Option<(Send, Option<ObjectDone>)> {
        // One route per object: its candidates travel and are decided
        // together (a batch per stage); objects spread over the members.
        if !self.recorded() {
            return None;
        }
        let mut loads = self.loads();
        let route = self.route(&mut loads)?;
        let group = candidates.len() as u16;
        let mut routed = Vec::with_capacity(candidates.len());
        for mut c in candidates {
            c.route = route;
            c.attempt = 0;
            c.group = group;
            routed.push(c);
        }
        self.objects_admitted += 1;
        let n = routed.len() as u16;
        if n == 0 {
            self.objects_done += 1;
            let done = ObjectDone {
                object_id: object.object_id,
                candidates: 0,
                accepted: 0,
                latency_us: 0,
            };
            return Some((
                Send {
                    object,
                    candidates: routed,
                },
                Some(done),
            ));
        }
        for c in &routed {
            self.tracks.insert(
                c.id,
                Track {
                    original: c.clone(),
                    stage: Stage::Lowering,
                    route: c.route,
                    first_sent: now,
                    progressed: now,
                    attempts: 1,
                    restored: false,
                },
            );
        }
        self.objects.insert(
            object.object_id,
            ObjectTrack {
                image: object.clone(),
                candidates: n,
                remaining: n,
                accepted: 0,
                started: now,
            },
        );
        Some((
            Send {
                object,
                candidates: routed,
            },
            None,
        ))
    }

    /// Takes over a killed source's journal: the recorded candidates (for
    /// dedup and counts) and the admitted objects, whose candidates (made
    /// again by `make`, deterministic) without a record are in flight
    /// along their old route. A [`Snapshot`] first stands for everything
    /// before it. Returns how many objects came from the feed.
    pub fn restore(
        &mut self,
        entries: Vec<Entry>,
        make: &dyn Fn(&ObjectImage) -> Vec<Candidate>,
        now: Instant,
    ) -> u64 {
        // Each object with its candidates still unrecorded as the journal
        // knew them when it was admitted or last summed up (`None`: all),
        // and its accepted ones then.
        let mut admitted: Vec<(ObjectImage, Route, Option<HashSet<u16>>, u16)> = Vec::new();
        let mut from_feed = 0;
        let mut accepted_ids = HashSet::new();
        for e in entries {
            match e {
                Entry::Snapshot(s) => {
                    self.next_seq = s.next_seq;
                    self.objects_admitted = s.objects_admitted;
                    self.objects_done = s.objects_done;
                    self.accepted = s.accepted;
                    self.dropped = s.dropped.iter().map(|&(st, r, n)| ((st, r), n)).collect();
                    from_feed = s.from_feed;
                    for f in s.in_flight {
                        let pending = f.pending.into_iter().collect();
                        admitted.push((f.object, f.route, Some(pending), f.accepted));
                    }
                }
                Entry::Admitted {
                    object,
                    route,
                    from_feed: f,
                } => {
                    from_feed += u64::from(f);
                    self.objects_admitted += 1;
                    admitted.push((object, route, None, 0));
                }
                Entry::Recorded { id, dropped } => {
                    if self.recorded.insert(id, now) {
                        self.next_seq += 1;
                        match dropped {
                            None => {
                                self.accepted += 1;
                                accepted_ids.insert(id);
                            }
                            Some(k) => *self.dropped.entry(k).or_insert(0) += 1,
                        }
                    }
                }
            }
        }
        // The killed source publishes a record before journaling it, so it
        // may have published one under the next number: skipping that
        // number keeps every number a run's records carry unique.
        self.next_seq += 1;
        for (object, route, unrecorded, accepted_before) in admitted {
            let all = make(&object);
            let n = all.len() as u16;
            let mut accepted = accepted_before;
            let mut pending = Vec::new();
            for c in all {
                let open = unrecorded.as_ref().is_none_or(|u| u.contains(&c.id.index));
                if !open {
                    // Recorded before the snapshot: a late event of it is
                    // a duplicate.
                    self.recorded.insert(c.id, now);
                } else if accepted_ids.contains(&c.id) {
                    accepted += 1;
                } else if !self.recorded.contains(&c.id) {
                    pending.push(c);
                }
            }
            if pending.is_empty() {
                self.objects_done += 1;
                continue;
            }
            let group = pending.len() as u16;
            for mut c in pending {
                c.route = route;
                c.group = group;
                self.tracks.insert(
                    c.id,
                    Track {
                        original: c,
                        stage: Stage::Lowering,
                        route,
                        first_sent: now,
                        progressed: now,
                        attempts: 1,
                        restored: true,
                    },
                );
            }
            self.objects.insert(
                object.object_id,
                ObjectTrack {
                    image: object,
                    candidates: n,
                    remaining: group,
                    accepted,
                    started: now,
                },
            );
        }
        from_feed
    }

    /// The ledger as a rewritten journal holds it ([`Snapshot`]);
    /// `from_feed`: how many of the objects admitted came from the
    /// source's feed (the source counts them, the ledger does not).
    pub fn snapshot(&self, from_feed: u64) -> Snapshot {
        let mut pending: HashMap<ObjectId, (Vec<u16>, Route)> = HashMap::new();
        for (id, t) in &self.tracks {
            pending
                .entry(id.object)
                .or_insert_with(|| (Vec::new(), t.route))
                .0
                .push(id.index);
        }
        let mut in_flight: Vec<InFlight> = self
            .objects
            .iter()
            .map(|(id, o)| {
                let (mut indices, route) = pending.remove(id).unwrap_or_default();
                indices.sort_unstable();
                InFlight {
                    object: o.image.clone(),
                    route,
                    pending: indices,
                    accepted: o.accepted,
                }
            })
            .collect();
        in_flight.sort_by_key(|f| f.object.object_id);
        Snapshot {
            next_seq: self.next_seq,
            objects_admitted: self.objects_admitted,
            from_feed,
            objects_done: self.objects_done,
            accepted: self.accepted,
            dropped: self
                .dropped
                .iter()
                .map(|(&(st, r), &n)| (st, r, n))
                .collect(),
            in_flight,
        }
    }

    /// A candidate was seen entering `stage` (on its input topic).
    pub fn progress(&mut self, id: CandidateId, stage: Stage, attempt: u8, now: Instant) {
        if let Some(t) = self.tracks.get_mut(&id) {
            // An older attempt still travelling must not move the newer one.
            if attempt + 1 == t.attempts && stage > t.stage {
                t.stage = stage;
                t.progressed = now;
            }
        }
    }

    /// A terminal event from a stage.
    pub fn terminal(&mut self, outcome: Outcome, now: Instant) -> Heard {
        let id = outcome.id();
        let Some(track) = self.tracks.remove(&id) else {
            return if self.recorded.contains(&id) {
                self.duplicates += 1;
                Heard::Duplicate
            } else {
                Heard::Unknown
            };
        };
        self.recorded.insert(id, now);
        let record = Terminal {
            seq: self.next_seq,
            attempts: track.attempts,
            latency_us: now.duration_since(track.first_sent).as_micros() as u64,
            outcome,
        };
        self.next_seq += 1;
        match &record.outcome {
            Outcome::Accepted(_) => self.accepted += 1,
            Outcome::Dropped(d) => *self.dropped.entry((d.stage, d.reason)).or_insert(0) += 1,
        }
        let mut done = None;
        if let Some(o) = self.objects.get_mut(&id.object) {
            o.remaining -= 1;
            o.accepted += matches!(record.outcome, Outcome::Accepted(_)) as u16;
            if o.remaining == 0 {
                done = Some(ObjectDone {
                    object_id: id.object,
                    candidates: o.candidates,
                    accepted: o.accepted,
                    latency_us: now.duration_since(o.started).as_micros() as u64,
                });
                self.objects.remove(&id.object);
                self.objects_done += 1;
            }
        }
        Heard::Recorded(record, done)
    }

    /// Forgets members not heard from, and returns what must be sent
    /// again: candidates held by a gone member or stalled, readdressed to
    /// live members and starting over at Lowering. Candidates that cannot
    /// be readdressed yet (no serving member of some stage) wait.
    pub fn tick(&mut self, now: Instant) -> Vec<Send> {
        let timeout = self.config.member_timeout;
        self.members
            .retain(|_, m| now.duration_since(m.last_heard) <= timeout);
        self.recorded.forget_old(now);
        let stuck: Vec<CandidateId> = self
            .tracks
            .iter()
            .filter(|(_, t)| {
                let holder = t
                    .route
                    .member(t.stage)
                    .and_then(|m| self.members.get(&(t.stage, m)));
                let quiet = now.duration_since(t.progressed) > self.config.replay_after;
                let stalled = |m: &Member| {
                    quiet && now.duration_since(m.last_progress) > self.config.replay_after
                };
                // The id's process came after the candidate reached it.
                let reborn = |m: &Member| m.replaced_at.is_some_and(|r| r > t.progressed);
                holder.is_none_or(|m| stalled(m) || reborn(m)) || (t.restored && quiet)
            })
            .map(|(id, _)| *id)
            .collect();
        let mut loads = self.loads();
        let mut by_object: BTreeMap<ObjectId, Vec<Candidate>> = BTreeMap::new();
        let mut routes: HashMap<ObjectId, Route> = HashMap::new();
        let mut stuck = stuck;
        stuck.sort();
        for id in stuck {
            let route = match routes.get(&id.object) {
                Some(&r) => r,
                None => {
                    let Some(r) = self.route(&mut loads) else {
                        break;
                    };
                    routes.insert(id.object, r);
                    r
                }
            };
            let t = self.tracks.get_mut(&id).expect("listed above");
            t.route = route;
            t.stage = Stage::Lowering;
            t.progressed = now;
            t.restored = false;
            let mut c = t.original.clone();
            c.route = route;
            c.attempt = t.attempts;
            t.attempts = t.attempts.saturating_add(1);
            self.replays += 1;
            by_object.entry(id.object).or_default().push(c);
        }
        by_object
            .into_iter()
            .filter_map(|(object, mut candidates)| {
                candidates.sort_by_key(|c| c.id);
                let group = candidates.len() as u16;
                candidates.iter_mut().for_each(|c| c.group = group);
                let image = self.objects.get(&object)?.image.clone();
                Some(Send {
                    object: image,
                    candidates,
                })
            })
            .collect()
    }

    /// The ledger as published.
    pub fn status(&self, objects_left: u64) -> LedgerStatus {
        let mut in_flight: HashMap<(Stage, u32), u32> = HashMap::new();
        for t in self.tracks.values() {
            if let Some(m) = t.route.member(t.stage) {
                *in_flight.entry((t.stage, m)).or_insert(0) += 1;
            }
        }
        LedgerStatus {
            pid: std::process::id(),
            objects_admitted: self.objects_admitted,
            objects_done: self.objects_done,
            objects_left,
            candidates_in_flight: self.tracks.len() as u32,
            accepted: self.accepted,
            dropped: self
                .dropped
                .iter()
                .map(|(&(stage, reason), &count)| ReasonCount {
                    stage,
                    reason,
                    count,
                })
                .collect(),
            replays: self.replays,
            duplicates: self.duplicates,
            members: self
                .members
                .iter()
                .map(|(&(stage, member), m)| MemberLoad {
                    stage,
                    member,
                    state: m.state,
                    implementation: m.implementation.clone(),
                    in_flight: in_flight.get(&(stage, member)).copied().unwrap_or(0),
                })
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use graspline_proto::{AcceptedGrasp, DropEvent, GripperPose, ReasonCode, fixtures};

    use super::*;

    fn beat(stage: Stage, member: u32, state: MemberState) -> MemberBeat {
        MemberBeat {
            stage,
            member,
            implementation: "test".into(),
            state,
            pid: 1,
            processed: 0,
            rejected: 0,
        }
    }

    #[test]
    fn beats_of_more_members_than_a_ledger_keeps_are_refused_and_its_status_still_sends() {
        let t0 = Instant::now();
        let mut ledger = Ledger::new(LedgerConfig::default());
        let most = graspline_proto::limits::MAX_MEMBERS as u32;
        for m in 0..most + 10 {
            ledger.hear_member(&beat(Stage::Closing, m, MemberState::Serving), t0);
        }
        // A known member is still heard, a new one is not.
        assert!(ledger.hear_member(&beat(Stage::Closing, 3, MemberState::Draining), t0));
        assert!(!ledger.hear_member(&beat(Stage::Lowering, 900, MemberState::Serving), t0));
        assert_eq!(ledger.members_refused, 11);
        let status = ledger.status(0);
        assert_eq!(status.members.len(), most as usize);
        let bytes = graspline_proto::codec::encode(&status);
        assert!(graspline_proto::codec::decode::<LedgerStatus>(&bytes).is_ok());
    }

    fn all_serving(ledger: &mut Ledger, lowering: &[u32], now: Instant) {
        for &m in lowering {
            ledger.hear_member(&beat(Stage::Lowering, m, MemberState::Serving), now);
        }
        ledger.hear_member(&beat(Stage::Closing, 10, MemberState::Serving), now);
        ledger.hear_member(&beat(Stage::Lifting, 20, MemberState::Serving), now);
    }

    fn object(id: u64, n: u16) -> (ObjectImage, Vec<Candidate>) {
        let mut image = fixtures::object_image(id);
        image.object_id = ObjectId(id);
        let candidates = (0..n)
            .map(|i| {
                let mut c = fixtures::candidate_with_patch(id, i);
                c.of = n;
                c
            })
            .collect();
        (image, candidates)
    }

    fn dropped(c: &Candidate) -> Outcome {
        Outcome::Dropped(DropEvent {
            id: c.id,
            of: c.of,
            stage: Stage::Lowering,
            reason: ReasonCode::NoCollisionFreePose,
            detail: String::new(),
            evidence: Vec::new(),
        })
    }

    fn accepted(c: &Candidate) -> Outcome {
        Outcome::Accepted(AcceptedGrasp {
            id: c.id,
            of: c.of,
            grasp_px: [0.0; 2],
            grasp_m: [0.0; 2],
            pose: GripperPose {
                b_m: 0.02,
                theta_rad: 0.0,
                t_m: 0.0,
            },
            evidence: Vec::new(),
        })
    }

    #[test]
    fn nothing_is_sent_until_every_stage_has_a_serving_member() {
        let now = Instant::now();
        let mut ledger = Ledger::new(LedgerConfig::default());
        let (o, cs) = object(1, 3);
        assert!(!ledger.can_admit(3));
        assert!(ledger.admit(o.clone(), cs.clone(), now).is_none());
        ledger.hear_member(&beat(Stage::Lowering, 1, MemberState::Serving), now);
        assert!(!ledger.can_admit(3));
        all_serving(&mut ledger, &[1], now);
        assert!(ledger.can_admit(3));
        assert!(ledger.admit(o, cs, now).is_some());
        assert_eq!(ledger.in_flight(), 3);
    }

    #[test]
    fn a_recorded_run_sends_nothing_until_the_recorder_beats() {
        let now = Instant::now();
        let mut ledger = Ledger::new(LedgerConfig {
            await_recorder: true,
            ..LedgerConfig::default()
        });
        all_serving(&mut ledger, &[1], now);
        assert!(
            !ledger.can_admit(3),
            "every stage serves, the recorder is not there"
        );
        let (o, cs) = object(1, 3);
        assert!(ledger.admit(o.clone(), cs.clone(), now).is_none());
        ledger.hear_member(&beat(Stage::Recorder, 9, MemberState::Serving), now);
        assert!(ledger.can_admit(3));
        // A recorder that falls silent holds back new objects again; the
        // recorder is never addressed work.
        let later = now + Duration::from_secs(5);
        all_serving(&mut ledger, &[1], later);
        ledger.tick(later);
        assert!(!ledger.can_admit(3));
        ledger.hear_member(&beat(Stage::Recorder, 9, MemberState::Serving), later);
        let (send, _) = ledger.admit(o, cs, later).unwrap();
        assert!(
            send.candidates
                .iter()
                .all(|c| c.route.member(Stage::Recorder).is_none())
        );
    }

    #[test]
    fn two_members_share_the_load_by_object_and_an_object_goes_to_one() {
        let now = Instant::now();
        let mut ledger = Ledger::new(LedgerConfig::default());
        all_serving(&mut ledger, &[1, 2], now);
        let mut to = Vec::new();
        for id in 1..=4 {
            let (o, cs) = object(id, 30);
            let (send, _) = ledger.admit(o, cs, now).unwrap();
            let first = send.candidates[0].route;
            assert!(
                send.candidates
                    .iter()
                    .all(|c| c.route == first && c.group == 30)
            );
            to.push(first.lowering);
        }
        assert_eq!(to, [1, 2, 1, 2]);
    }

    #[test]
    fn the_first_terminal_event_is_recorded_once_and_the_object_completes() {
        let now = Instant::now();
        let mut ledger = Ledger::new(LedgerConfig::default());
        all_serving(&mut ledger, &[1], now);
        let (o, cs) = object(7, 2);
        ledger.admit(o, cs.clone(), now).unwrap();
        let later = now + Duration::from_millis(5);
        let Heard::Recorded(first, None) = ledger.terminal(dropped(&cs[0]), later) else {
            panic!("not recorded");
        };
        assert_eq!((first.seq, first.attempts, first.latency_us), (0, 1, 5000));
        assert_eq!(ledger.terminal(dropped(&cs[0]), later), Heard::Duplicate);
        let Heard::Recorded(second, Some(done)) = ledger.terminal(accepted(&cs[1]), later) else {
            panic!("object not done");
        };
        assert_eq!(second.seq, 1);
        assert_eq!((done.candidates, done.accepted), (2, 1));
        let other = fixtures::candidate_with_patch(99, 0);
        assert_eq!(ledger.terminal(dropped(&other), later), Heard::Unknown);
        let status = ledger.status(0);
        assert_eq!(
            (status.objects_done, status.accepted, status.duplicates),
            (1, 1, 1)
        );
        assert_eq!(status.candidates_in_flight, 0);
    }

    #[test]
    fn a_recorded_candidate_is_remembered_for_its_time_then_a_late_event_is_unknown() {
        let t0 = Instant::now();
        let mut ledger = Ledger::new(LedgerConfig {
            member_timeout: Duration::from_secs(100),
            remember_for: Duration::from_secs(60),
            ..LedgerConfig::default()
        });
        all_serving(&mut ledger, &[1], t0);
        let (o, cs) = object(7, 1);
        ledger.admit(o, cs.clone(), t0).unwrap();
        assert!(matches!(
            ledger.terminal(dropped(&cs[0]), t0),
            Heard::Recorded(_, Some(_))
        ));
        let t59 = t0 + Duration::from_secs(59);
        assert!(ledger.tick(t59).is_empty());
        assert_eq!(ledger.terminal(dropped(&cs[0]), t59), Heard::Duplicate);
        // Past its time it is forgotten (a plant's ledger does not grow
        // with every candidate it ever recorded): ignored all the same.
        let t61 = t0 + Duration::from_secs(61);
        assert!(ledger.tick(t61).is_empty());
        assert_eq!(ledger.terminal(dropped(&cs[0]), t61), Heard::Unknown);
        assert_eq!(ledger.status(0).duplicates, 1);
    }

    #[test]
    fn work_of_a_member_that_falls_silent_is_sent_again_to_a_live_one() {
        let t0 = Instant::now();
        let mut ledger = Ledger::new(LedgerConfig::default());
        all_serving(&mut ledger, &[1, 2], t0);
        let (o, cs) = object(3, 4);
        let (send, _) = ledger.admit(o, cs, t0).unwrap();
        let (o, cs) = object(4, 3);
        let (other, _) = ledger.admit(o, cs, t0).unwrap();
        assert_eq!(
            (
                send.candidates[0].route.lowering,
                other.candidates[0].route.lowering
            ),
            (1, 2)
        );
        // Member 1 dies; the others keep beating.
        let t1 = t0 + Duration::from_millis(1500);
        ledger.hear_member(&beat(Stage::Lowering, 2, MemberState::Serving), t1);
        ledger.hear_member(&beat(Stage::Closing, 10, MemberState::Serving), t1);
        ledger.hear_member(&beat(Stage::Lifting, 20, MemberState::Serving), t1);
        let replays = ledger.tick(t1);
        assert_eq!(replays.len(), 1);
        let again = &replays[0].candidates;
        let lost: Vec<_> = send
            .candidates
            .iter()
            .filter(|c| c.route.lowering == 1)
            .map(|c| c.id)
            .collect();
        assert_eq!(again.iter().map(|c| c.id).collect::<Vec<_>>(), lost);
        assert!(
            again
                .iter()
                .all(|c| c.route.lowering == 2 && c.attempt == 1 && c.group == 4)
        );
        // The member-2 object was not touched.
        assert_eq!(ledger.status(0).replays, 4);
        // A late answer of the dead member's first attempt still counts
        // once; the replay's answer is then a duplicate.
        let c = &again[0];
        assert!(matches!(
            ledger.terminal(dropped(c), t1),
            Heard::Recorded(..)
        ));
        assert_eq!(ledger.terminal(dropped(c), t1), Heard::Duplicate);
    }

    #[test]
    fn a_candidate_that_moved_on_is_not_replayed_for_its_old_stage_member() {
        let t0 = Instant::now();
        let mut ledger = Ledger::new(LedgerConfig::default());
        all_serving(&mut ledger, &[1], t0);
        let (o, cs) = object(4, 1);
        ledger.admit(o, cs.clone(), t0).unwrap();
        ledger.progress(cs[0].id, Stage::Closing, 0, t0);
        let t1 = t0 + Duration::from_millis(1500);
        // Lowering member 1 is gone, Closing's member is alive.
        ledger.hear_member(&beat(Stage::Lowering, 2, MemberState::Serving), t1);
        ledger.hear_member(&beat(Stage::Closing, 10, MemberState::Serving), t1);
        ledger.hear_member(&beat(Stage::Lifting, 20, MemberState::Serving), t1);
        assert!(ledger.tick(t1).is_empty());
        let status = ledger.status(0);
        let closing = status
            .members
            .iter()
            .find(|m| m.stage == Stage::Closing)
            .unwrap();
        assert_eq!(closing.in_flight, 1);
    }

    #[test]
    fn work_of_a_member_whose_id_a_new_process_took_is_sent_again() {
        let t0 = Instant::now();
        let mut ledger = Ledger::new(LedgerConfig::default());
        all_serving(&mut ledger, &[1], t0);
        let (o, cs) = object(7, 2);
        ledger.admit(o, cs.clone(), t0).unwrap();
        let t1 = t0 + Duration::from_millis(100);
        ledger.progress(cs[0].id, Stage::Closing, 0, t1);
        // Its host's supervisor restarted at once: a new process beats as
        // Closing member 10, busy with new work, well within the timeout.
        let t2 = t1 + Duration::from_millis(300);
        let mut reborn = beat(Stage::Closing, 10, MemberState::Serving);
        reborn.pid = 2;
        ledger.hear_member(&reborn, t2);
        reborn.processed = 5;
        ledger.hear_member(&reborn, t2 + Duration::from_millis(100));
        ledger.hear_member(&beat(Stage::Lowering, 1, MemberState::Serving), t2);
        ledger.hear_member(&beat(Stage::Lifting, 20, MemberState::Serving), t2);
        let replays = ledger.tick(t2 + Duration::from_millis(200));
        let again: Vec<_> = replays
            .iter()
            .flat_map(|s| s.candidates.iter().map(|c| c.id))
            .collect();
        // The one at Closing; the other is still at Lowering, whose
        // member is the same process.
        assert_eq!(again, vec![cs[0].id]);
        // Work handed to the new process stays with it.
        let t3 = t2 + Duration::from_millis(300);
        ledger.progress(cs[1].id, Stage::Closing, 0, t3);
        assert!(ledger.tick(t3).is_empty());
        // Two live processes under one id (a host's `up` started twice)
        // beat in turn: that is no rebirth, and nothing is sent again.
        for (i, pid) in [1, 2, 1, 2].into_iter().enumerate() {
            let at = t3 + Duration::from_millis(50 * (i as u64 + 1));
            let mut b = beat(Stage::Closing, 10, MemberState::Serving);
            b.pid = pid;
            ledger.hear_member(&b, at);
            assert!(ledger.tick(at).is_empty(), "beat {i}");
        }
    }

    #[test]
    fn a_draining_member_gets_no_new_work_but_keeps_what_it_has() {
        let t0 = Instant::now();
        let mut ledger = Ledger::new(LedgerConfig::default());
        all_serving(&mut ledger, &[1], t0);
        let (o, cs) = object(5, 2);
        ledger.admit(o, cs, t0).unwrap();
        ledger.hear_member(&beat(Stage::Lowering, 1, MemberState::Draining), t0);
        assert!(!ledger.can_admit(1));
        ledger.hear_member(&beat(Stage::Lowering, 2, MemberState::Serving), t0);
        let (o, cs) = object(6, 2);
        let (send, _) = ledger.admit(o, cs, t0).unwrap();
        assert!(send.candidates.iter().all(|c| c.route.lowering == 2));
        assert!(ledger.tick(t0).is_empty());
        let status = ledger.status(0);
        let old = status.members.iter().find(|m| m.member == 1).unwrap();
        assert_eq!((old.state, old.in_flight), (MemberState::Draining, 2));
    }

    #[test]
    fn a_stalled_candidate_is_replayed_after_the_timeout() {
        let t0 = Instant::now();
        let config = LedgerConfig {
            member_timeout: Duration::from_secs(100),
            ..LedgerConfig::default()
        };
        let mut ledger = Ledger::new(config);
        all_serving(&mut ledger, &[1], t0);
        let (o, cs) = object(8, 1);
        ledger.admit(o, cs, t0).unwrap();
        assert!(ledger.tick(t0 + Duration::from_secs(9)).is_empty());
        // A member that keeps deciding (others' work) is busy, not stuck.
        let mut busy = beat(Stage::Lowering, 1, MemberState::Serving);
        busy.processed = 5;
        ledger.hear_member(&busy, t0 + Duration::from_secs(8));
        assert!(ledger.tick(t0 + Duration::from_secs(11)).is_empty());
        assert_eq!(ledger.tick(t0 + Duration::from_secs(19)).len(), 1);
    }

    #[test]
    fn a_restarted_source_takes_over_its_journal_and_dedups_across_the_restart() {
        let t0 = Instant::now();
        let mut first = Ledger::new(LedgerConfig::default());
        all_serving(&mut first, &[1], t0);
        let make = |o: &ObjectImage| object(o.object_id.0, 3).1;
        let mut journal = Vec::new();
        for id in [1, 2] {
            let (o, cs) = object(id, 3);
            let (send, _) = first.admit(o.clone(), cs, t0).unwrap();
            journal.push(Entry::Admitted {
                object: o,
                route: send.candidates[0].route,
                from_feed: true,
            });
        }
        // Object 1 finished, object 2 half; then the source is killed.
        let done: Vec<Candidate> = object(1, 3)
            .1
            .into_iter()
            .chain(object(2, 3).1.into_iter().take(1))
            .collect();
        for c in &done {
            assert!(matches!(
                first.terminal(dropped(c), t0),
                Heard::Recorded(..)
            ));
            journal.push(Entry::Recorded {
                id: c.id,
                dropped: Some((Stage::Lowering, ReasonCode::NoCollisionFreePose)),
            });
        }
        let mut second = Ledger::new(LedgerConfig::default());
        all_serving(&mut second, &[1], t0);
        assert_eq!(second.restore(journal, &make, t0), 2);
        let s = second.status(0);
        assert_eq!(
            (s.objects_admitted, s.objects_done, s.candidates_in_flight),
            (2, 1, 2)
        );
        // The live stages' answers complete object 2, once each.
        let rest = object(2, 3).1;
        assert_eq!(second.terminal(dropped(&rest[0]), t0), Heard::Duplicate);
        let Heard::Recorded(t, None) = second.terminal(dropped(&rest[1]), t0) else {
            panic!()
        };
        // Four journaled, one number skipped (the predecessor may have
        // published it unjournaled).
        assert_eq!(t.seq, 5, "sequence numbers go on, unique");
        // One never answered (its event fell in the gap): sent again.
        let t5 = t0 + Duration::from_secs(5);
        all_serving(&mut second, &[1], t5);
        assert!(second.tick(t5).is_empty());
        let t11 = t0 + Duration::from_secs(11);
        all_serving(&mut second, &[1], t11);
        let again = second.tick(t11);
        assert_eq!(again.len(), 1);
        assert_eq!(again[0].candidates[0].id, rest[2].id);
    }

    #[test]
    fn a_journal_summed_up_mid_run_restores_the_same_ledger_as_the_whole_journal() {
        let t0 = Instant::now();
        let make = |o: &ObjectImage| object(o.object_id.0, 4).1;
        let mut first = Ledger::new(LedgerConfig::default());
        all_serving(&mut first, &[1, 2], t0);
        let mut whole = Vec::new();
        let admit = |ledger: &mut Ledger, id: u64, journal: &mut Vec<Entry>| {
            let (o, cs) = object(id, 4);
            let (send, _) = ledger.admit(o.clone(), cs, t0).unwrap();
            journal.push(Entry::Admitted {
                object: o,
                route: send.candidates[0].route,
                from_feed: id != 2,
            });
        };
        let record = |ledger: &mut Ledger, id: u64, index: usize, journal: &mut Vec<Entry>| {
            let c = &object(id, 4).1[index];
            let outcome = if index.is_multiple_of(2) {
                accepted(c)
            } else {
                dropped(c)
            };
            let Heard::Recorded(t, _) = ledger.terminal(outcome, t0) else {
                panic!("{id}/{index} recorded once")
            };
            journal.push(Entry::Recorded {
                id: t.outcome.id(),
                dropped: match &t.outcome {
                    Outcome::Accepted(_) => None,
                    Outcome::Dropped(d) => Some((d.stage, d.reason)),
                },
            });
        };
        // Objects 1 and 2 done, 3 half, 4 untouched: then summed up.
        for id in 1..=4 {
            admit(&mut first, id, &mut whole);
        }
        for (id, index) in [
            (1, 0),
            (1, 1),
            (1, 2),
            (1, 3),
            (2, 0),
            (2, 1),
            (2, 2),
            (2, 3),
        ] {
            record(&mut first, id, index, &mut whole);
        }
        record(&mut first, 3, 0, &mut whole);
        record(&mut first, 3, 1, &mut whole);
        let snapshot = first.snapshot(3);
        assert_eq!(snapshot.in_flight.len(), 2, "objects 3 and 4");
        assert_eq!(snapshot.in_flight[0].pending, vec![2, 3]);
        // What follows: 3 finishes in part, 4 in part, 5 comes.
        let mut tail = vec![Entry::Snapshot(Box::new(snapshot))];
        let mut more = Vec::new();
        record(&mut first, 3, 2, &mut more);
        record(&mut first, 4, 1, &mut more);
        admit(&mut first, 5, &mut more);
        whole.extend(more.iter().cloned());
        tail.extend(more);

        let restored = |journal: Vec<Entry>| {
            let mut l = Ledger::new(LedgerConfig::default());
            all_serving(&mut l, &[1, 2], t0);
            let from_feed = l.restore(journal, &make, t0);
            (l, from_feed)
        };
        let (mut a, feed_a) = restored(whole);
        let (mut b, feed_b) = restored(tail);
        assert_eq!((feed_a, feed_b), (4, 4), "objects 1, 3, 4, 5 from the feed");
        let (sa, sb) = (a.status(0), b.status(0));
        assert_eq!(
            (
                sa.objects_admitted,
                sa.objects_done,
                sa.candidates_in_flight
            ),
            (5, 2, 8)
        );
        assert_eq!(sa.accepted, sb.accepted);
        assert_eq!(sa.dropped, sb.dropped);
        assert_eq!(
            (
                sb.objects_admitted,
                sb.objects_done,
                sb.candidates_in_flight
            ),
            (5, 2, 8)
        );
        let in_flight = |l: &Ledger| {
            let mut ids: Vec<CandidateId> = l.tracks.keys().copied().collect();
            ids.sort();
            ids
        };
        assert_eq!(in_flight(&a), in_flight(&b));
        // Both go on alike: one already recorded is a duplicate, the rest
        // are recorded under the same numbers and finish their objects.
        let c = &object(3, 4).1;
        assert_eq!(a.terminal(accepted(&c[0]), t0), Heard::Duplicate);
        assert_eq!(b.terminal(accepted(&c[0]), t0), Heard::Duplicate);
        let (Heard::Recorded(ta, da), Heard::Recorded(tb, db)) = (
            a.terminal(dropped(&c[3]), t0),
            b.terminal(dropped(&c[3]), t0),
        ) else {
            panic!("3/3 recorded by both")
        };
        assert_eq!(ta.seq, tb.seq);
        assert_eq!(ta.seq, 13, "12 recorded, one number skipped");
        let (da, db) = (da.unwrap(), db.unwrap());
        assert_eq!((da.candidates, da.accepted), (4, 2));
        assert_eq!((db.candidates, db.accepted), (da.candidates, da.accepted));
    }

    #[test]
    fn the_window_holds_back_objects_and_an_empty_object_is_done_at_once() {
        let t0 = Instant::now();
        let config = LedgerConfig {
            window: 40,
            ..LedgerConfig::default()
        };
        let mut ledger = Ledger::new(config);
        all_serving(&mut ledger, &[1], t0);
        let (o, cs) = object(1, 30);
        ledger.admit(o, cs, t0).unwrap();
        assert!(!ledger.can_admit(30));
        assert!(ledger.can_admit(10));
        let (o, _) = object(2, 0);
        let (_, done) = ledger.admit(o, Vec::new(), t0).unwrap();
        assert_eq!(done.unwrap().candidates, 0);
    }
}
