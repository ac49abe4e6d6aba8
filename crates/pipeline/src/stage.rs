//! The loop every stage process runs: take the candidates addressed to
//! this member from the stage's topic, decide them in batches, publish
//! each verdict (the pass downstream, a drop-out as a reason event, an
//! accepted grasp), beat every 100 ms, and on a stop request drain: take
//! nothing new, finish what the source says is still addressed here,
//! then exit.

use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use graspline_bus::{Bus, BusError, Publisher};
use graspline_proto::limits::Clamp;
use graspline_proto::{
    AcceptedGrasp, Candidate, DropEvent, LedgerStatus, MemberBeat, MemberState, ObjectId,
    ObjectImage, ReasonCode, Stage, Verdict, topics,
};

use crate::error::PipelineError;
use crate::pump::Helpers;
use crate::stop::StopFlag;

/// What a stage decides with. Implementations are deterministic per
/// candidate (a replay gets the same answer) and keep no per-candidate
/// state.
pub trait Decider {
    /// Decides a batch (the candidates of one object that arrived
    /// together, at most [`StageOptions::max_batch`]); one verdict per
    /// candidate, in order.
    fn decide(&mut self, batch: &[Candidate]) -> Vec<Verdict>;

    /// Whether the decider needs the object images (the simulator twins
    /// do: they simulate the part, not the candidate's pixels).
    fn wants_objects(&self) -> bool {
        false
    }

    /// An object image from the source (only if `wants_objects`).
    fn object(&mut self, _object: ObjectImage) {}

    /// Whether the object a candidate lies on is known (always, unless
    /// `wants_objects`).
    fn knows(&self, _object: ObjectId) -> bool {
        true
    }
}

/// Who this instance is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MemberSpec {
    /// The stage.
    pub stage: Stage,
    /// Member id, unique in the run.
    pub member: u32,
    /// Implementation name, reported in heartbeats.
    pub implementation: String,
}

/// Timing of the loop.
#[derive(Debug, Clone)]
pub struct StageOptions {
    /// Heartbeat period (default 100 ms).
    pub beat: Duration,
    /// Most candidates decided together (default 64; whole objects are
    /// never split).
    pub max_batch: usize,
    /// Candidates decided and published together (default 8): small
    /// enough that the next stage starts early, large enough to batch the
    /// networks.
    pub chunk: usize,
    /// How long the first candidates of an object wait for the rest of
    /// its group (default 50 ms; they normally arrive within a
    /// millisecond, so only a group broken up by replays waits).
    pub group_wait: Duration,
    /// How long a candidate waits for its object image (twins only;
    /// default 5 s). Past it the candidate is left to the source's replay,
    /// which sends the object again.
    pub object_wait: Duration,
    /// A draining member with no ledger to tell it its work is done exits
    /// after this long without hearing one (default 2 s).
    pub orphan_after: Duration,
    /// A draining member exits after this long whatever the ledger says
    /// (default 60 s); what it held is replayed.
    pub drain_limit: Duration,
    /// A draining member that holds nothing, and that the ledger last
    /// listed with nothing in flight, exits once the ledger has been
    /// silent this long (default 500 ms; it speaks every 100 ms): the
    /// source finished and left, as at a clean shutdown, where waiting
    /// `orphan_after` would only hold up the exit (2 of `graspline
    /// plan`'s 5.5 s).
    pub idle_orphan_after: Duration,
}

impl Default for StageOptions {
    fn default() -> Self {
        Self {
            beat: Duration::from_millis(100),
            max_batch: 64,
            chunk: 8,
            group_wait: Duration::from_millis(50),
            object_wait: Duration::from_secs(5),
            orphan_after: Duration::from_secs(2),
            drain_limit: Duration::from_secs(60),
            idle_orphan_after: Duration::from_millis(500),
        }
    }
}

/// What a stage did, returned when it exits.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StageReport {
    /// Candidates decided.
    pub processed: u64,
    /// Verdicts that were drops of malformed candidates, plus messages
    /// that did not decode.
    pub rejected: u64,
    /// Candidates abandoned waiting for their object (replayed later).
    pub abandoned: u64,
    /// Events shed, the queue from its subscribers full (a shed
    /// candidate is replayed).
    pub shed: u64,
}

enum Event {
    Candidate(Box<Candidate>),
    Object(Box<ObjectImage>),
    Ledger(LedgerStatus),
}

/// What the heartbeat thread reports.
#[derive(Default)]
struct Shared {
    draining: AtomicBool,
    processed: AtomicU64,
    rejected: AtomicU64,
}

/// Candidates of one object arriving for one batch.
struct Group {
    since: Instant,
    expected: u16,
    candidates: Vec<Candidate>,
}

impl Group {
    fn complete(&self) -> bool {
        self.candidates.len() >= usize::from(self.expected)
    }
}

fn add_to_group(groups: &mut HashMap<ObjectId, Group>, c: Candidate) {
    let g = groups.entry(c.id.object).or_insert_with(|| Group {
        since: Instant::now(),
        expected: c.group.max(1),
        candidates: Vec::new(),
    });
    g.expected = g.expected.max(c.group);
    g.candidates.push(c);
}

fn decide_and_publish(
    decider: &mut dyn Decider,
    chunk: &[Candidate],
    outputs: &Outputs,
    stage: Stage,
    report: &mut StageReport,
) -> Result<(), BusError> {
    let t0 = Instant::now();
    let mut verdicts = decider.decide(chunk);
    tracing::debug!(
        stage = stage.as_str(),
        n = chunk.len(),
        ms = t0.elapsed().as_secs_f64() * 1e3,
        "decided"
    );
    report.processed += chunk.len() as u64;
    // The passes of an object in this chunk go on as one group.
    let mut passes: HashMap<ObjectId, u16> = HashMap::new();
    for v in &verdicts {
        if let Verdict::Pass(c) = v {
            *passes.entry(c.id.object).or_insert(0) += 1;
        }
    }
    for v in &mut verdicts {
        if let Verdict::Pass(c) = v {
            c.group = passes[&c.id.object];
        }
    }
    for (c, mut verdict) in chunk.iter().zip(verdicts) {
        // A drop-out carries every stage's numbers so far (the pose
        // Lowering found, ...), not only the dropping stage's.
        if let Verdict::Drop(d) = &mut verdict
            && !c.evidence.is_empty()
            && d.evidence.first() != c.evidence.first()
        {
            let own = std::mem::take(&mut d.evidence);
            d.evidence = c.evidence.iter().cloned().chain(own).collect();
        }
        report.rejected += outputs.publish(stage, verdict)? as u64;
    }
    Ok(())
}

/// The topic a stage reads.
pub fn input_topic(stage: Stage) -> Option<graspline_proto::Topic<Candidate>> {
    match stage {
        Stage::Source | Stage::Recorder => None,
        Stage::Lowering => Some(topics::LOWERING_IN),
        Stage::Closing => Some(topics::CLOSING_IN),
        Stage::Lifting => Some(topics::LIFTING_IN),
    }
}

fn output_topic(stage: Stage) -> Option<graspline_proto::Topic<Candidate>> {
    match stage {
        Stage::Lowering => Some(topics::CLOSING_IN),
        Stage::Closing => Some(topics::LIFTING_IN),
        Stage::Source | Stage::Lifting | Stage::Recorder => None,
    }
}

struct Outputs {
    next: Option<Publisher<Candidate>>,
    // Only the last stage accepts (publishers per topic are bounded).
    accepted: Option<Publisher<AcceptedGrasp>>,
    dropped: Publisher<DropEvent>,
}

impl Outputs {
    fn publish(&self, stage: Stage, mut verdict: Verdict) -> Result<bool, BusError> {
        // A peer's candidate may come with evidence near the limit; ours
        // added to it must not make a message too large to send.
        match &mut verdict {
            Verdict::Pass(c) => c.clamp(),
            Verdict::Accept(a) => a.clamp(),
            Verdict::Drop(d) => d.clamp(),
        }
        match verdict {
            Verdict::Pass(c) => match &self.next {
                Some(p) => p.publish(&c)?,
                None => {
                    // The last stage passing a candidate on is a bug of
                    // its decider; the candidate still ends, loudly.
                    self.dropped.publish(&DropEvent::invalid(
                        &c,
                        stage,
                        format!("the {} stage passed it on to nothing", stage.as_str()),
                    ))?;
                    return Ok(true);
                }
            },
            Verdict::Accept(a) => match &self.accepted {
                Some(p) => p.publish(&a)?,
                None => {
                    self.dropped.publish(&DropEvent {
                        id: a.id,
                        of: a.of,
                        stage,
                        reason: ReasonCode::InvalidCandidate,
                        detail: format!(
                            "{}: the {} stage accepted it before the last step",
                            a.id,
                            stage.as_str()
                        ),
                        evidence: a.evidence,
                    })?;
                    return Ok(true);
                }
            },
            Verdict::Drop(d) => {
                let invalid = d.reason == ReasonCode::InvalidCandidate;
                self.dropped.publish(&d)?;
                return Ok(invalid);
            }
        }
        Ok(false)
    }
}

/// Runs the stage until `stop` is set and its work is drained.
pub fn run_stage(
    bus: &Bus,
    spec: &MemberSpec,
    decider: &mut dyn Decider,
    stop: &StopFlag,
    options: &StageOptions,
) -> Result<StageReport, PipelineError> {
    let input = input_topic(spec.stage).ok_or(PipelineError::NotAStage(spec.stage))?;
    let outputs = Outputs {
        next: output_topic(spec.stage)
            .map(|t| bus.publisher(t))
            .transpose()?,
        accepted: (spec.stage == Stage::Lifting)
            .then(|| bus.publisher(topics::ACCEPTED))
            .transpose()?,
        dropped: bus.publisher(topics::DROPPED)?,
    };
    let beats = bus.publisher(topics::MEMBERS)?;
    let (tx, rx) = crate::pump::queue();
    let quit = Arc::new(AtomicBool::new(false));
    let undecodable = Arc::new(AtomicU64::new(0));
    let member = spec.member;
    let stage = spec.stage;
    // Subscribe to everything before the first beat: the source sends
    // nothing to a member it has not heard from, so nothing is missed.
    let mut helpers = Helpers::new(Arc::clone(&quit));
    helpers.pump(
        bus.subscriber(input)?,
        &tx,
        move |c: Candidate| {
            (c.route.member(stage) == Some(member)).then(|| Event::Candidate(Box::new(c)))
        },
        &undecodable,
    );
    helpers.pump(
        bus.subscriber(topics::LEDGER)?,
        &tx,
        |s| Some(Event::Ledger(s)),
        &undecodable,
    );
    if decider.wants_objects() {
        helpers.pump(
            bus.subscriber(topics::OBJECTS)?,
            &tx,
            |o| Some(Event::Object(Box::new(o))),
            &undecodable,
        );
    }
    drop(tx);
    // Beats come from their own thread: a long batch must not make a
    // live member look dead (that would cost a needless replay).
    let shared = Arc::new(Shared::default());
    helpers.add("heartbeat", {
        let (shared, quit) = (Arc::clone(&shared), Arc::clone(&quit));
        let undecodable = Arc::clone(&undecodable);
        let (implementation, period) = (spec.implementation.clone(), options.beat);
        std::thread::spawn(move || -> Result<(), BusError> {
            let mut sent_draining = false;
            let mut next = Instant::now();
            while !quit.load(Ordering::Relaxed) {
                let draining = shared.draining.load(Ordering::Relaxed);
                if Instant::now() >= next || draining != sent_draining {
                    beats.publish(&MemberBeat {
                        stage,
                        member,
                        implementation: implementation.clone(),
                        state: if draining {
                            MemberState::Draining
                        } else {
                            MemberState::Serving
                        },
                        pid: std::process::id(),
                        processed: shared.processed.load(Ordering::Relaxed),
                        rejected: shared.rejected.load(Ordering::Relaxed)
                            + undecodable.load(Ordering::Relaxed),
                    })?;
                    sent_draining = draining;
                    next = Instant::now() + period;
                }
                std::thread::sleep(Duration::from_millis(5));
            }
            Ok(())
        })
    });

    let mut report = StageReport::default();
    let mut state = MemberState::Serving;
    let mut drain_started: Option<Instant> = None;
    let mut last_ledger: Option<Instant> = None;
    // Whether the last ledger status heard had nothing in flight here.
    let mut ledger_holds_none = true;
    let mut waiting: HashMap<ObjectId, Vec<(Instant, Candidate)>> = HashMap::new();
    let mut groups: HashMap<ObjectId, Group> = HashMap::new();
    // Housekeeping (drain deadlines, abandoned waits) runs at least this
    // often, whatever arrives.
    let mut next_check = Instant::now();
    let result = loop {
        let now = Instant::now();
        if state == MemberState::Serving && stop.is_set() {
            state = MemberState::Draining;
            shared.draining.store(true, Ordering::Relaxed);
            drain_started = Some(now);
            tracing::info!(stage = stage.as_str(), member, "draining");
        }
        if let Err(e) = helpers.check() {
            break Err(e);
        }
        if now >= next_check {
            next_check = now + options.beat;
        }
        if let Some(started) = drain_started {
            // The ledger silent for `after` since the drain began.
            let silent = |after: Duration| {
                last_ledger.is_none_or(|t| now.duration_since(t.max(started)) > after)
                    && now.duration_since(started) > after
            };
            let idle = ledger_holds_none && waiting.is_empty() && groups.is_empty();
            if silent(options.orphan_after)
                || (idle && silent(options.idle_orphan_after))
                || now.duration_since(started) > options.drain_limit
            {
                break Ok(());
            }
        }
        // Candidates whose object never came are left to the replay.
        waiting.retain(|_, list| {
            let before = list.len();
            list.retain(|(since, _)| now.duration_since(*since) < options.object_wait);
            report.abandoned += (before - list.len()) as u64;
            !list.is_empty()
        });

        let wake = groups
            .values()
            .map(|g| g.since + options.group_wait)
            .fold(next_check, Instant::min);
        let mut drained = false;
        let mut handle = |event: Event,
                          groups: &mut HashMap<ObjectId, Group>,
                          decider: &mut dyn Decider,
                          drained: &mut bool| match event {
            Event::Candidate(c) => {
                if decider.knows(c.id.object) {
                    add_to_group(groups, *c);
                } else {
                    waiting
                        .entry(c.id.object)
                        .or_default()
                        .push((Instant::now(), *c));
                }
            }
            Event::Object(o) => {
                let id = o.object_id;
                decider.object(*o);
                for (_, c) in waiting.remove(&id).unwrap_or_default() {
                    add_to_group(groups, c);
                }
            }
            Event::Ledger(status) => {
                last_ledger = Some(Instant::now());
                let mine = status
                    .members
                    .iter()
                    .find(|m| m.stage == stage && m.member == member);
                ledger_holds_none = mine.is_none_or(|m| m.in_flight == 0);
                // Done draining once the ledger has seen this member
                // draining and holds nothing for it any more.
                if state == MemberState::Draining
                    && mine.is_some_and(|m| m.state == MemberState::Draining && m.in_flight == 0)
                {
                    *drained = true;
                }
            }
        };
        match rx.recv_timeout(wake.saturating_duration_since(Instant::now())) {
            Ok(e) => handle(e, &mut groups, decider, &mut drained),
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => break helpers.check(),
        }
        while let Ok(e) = rx.try_recv() {
            handle(e, &mut groups, decider, &mut drained);
        }
        // Whole groups are decided together; a group whose rest never
        // comes (its other candidates were replayed elsewhere) waits
        // `group_wait` at most.
        let now = Instant::now();
        let ready: Vec<ObjectId> = groups
            .iter()
            .filter(|(_, g)| g.complete() || now.duration_since(g.since) >= options.group_wait)
            .map(|(id, _)| *id)
            .collect();
        let mut batch: Vec<Candidate> = Vec::new();
        for id in ready {
            if batch.len() >= options.max_batch {
                break;
            }
            batch.extend(groups.remove(&id).expect("listed above").candidates);
        }
        // Decided a chunk at a time, each chunk's verdicts published at
        // once: the next stage starts on the first chunk while this one
        // decides the second (the stages overlap on the cores).
        let mut failed = None;
        for chunk in batch.chunks(options.chunk.max(1)) {
            let result = decide_and_publish(decider, chunk, &outputs, stage, &mut report);
            shared.processed.store(report.processed, Ordering::Relaxed);
            shared.rejected.store(report.rejected, Ordering::Relaxed);
            if let Err(e) = result {
                failed = Some(e);
                break;
            }
        }
        if let Some(e) = failed {
            break Err(e.into());
        }
        if drained && waiting.is_empty() && groups.is_empty() {
            break Ok(());
        }
    };
    report.shed = helpers.shed();
    let joined = helpers.join();
    report.rejected += undecodable.load(Ordering::Relaxed);
    // A helper's error is the loop's when the loop had none.
    result.and(joined).map(|()| report)
}

#[cfg(test)]
mod tests {
    use graspline_bus::BusConfig;

    use super::*;

    struct PassAll;

    impl Decider for PassAll {
        fn decide(&mut self, batch: &[Candidate]) -> Vec<Verdict> {
            batch
                .iter()
                .map(|c| Verdict::Pass(Box::new(c.clone())))
                .collect()
        }
    }

    /// A member told to stop with nothing held and no ledger to hear
    /// (the source finished and left): it exits after
    /// `idle_orphan_after`, not the hour `orphan_after` is set to here.
    #[test]
    fn a_member_holding_nothing_exits_soon_after_the_ledger_falls_silent() {
        let root = format!("t{}-idle-drain", std::process::id());
        let config = BusConfig {
            root: graspline_proto::Root::new(&root).unwrap(),
            ..BusConfig::default()
        };
        let (done_tx, done_rx) = mpsc::channel();
        let stop = StopFlag::new();
        stop.stop();
        let thread_config = config.clone();
        let member = std::thread::spawn(move || {
            let bus = Bus::open(&thread_config, "closing-1").unwrap();
            let spec = MemberSpec {
                stage: Stage::Closing,
                member: 1,
                implementation: "pass-all".into(),
            };
            let options = StageOptions {
                orphan_after: Duration::from_secs(3600),
                drain_limit: Duration::from_secs(3600),
                idle_orphan_after: Duration::from_millis(100),
                ..StageOptions::default()
            };
            let report = run_stage(&bus, &spec, &mut PassAll, &stop, &options);
            done_tx.send(report.map_err(|e| e.to_string())).unwrap();
        });
        // Generous: the rule under test takes a tenth of a second; without
        // it the member would wait an hour.
        let report = done_rx.recv_timeout(Duration::from_secs(120));
        assert!(
            matches!(report, Ok(Ok(StageReport { processed: 0, .. }))),
            "{report:?}"
        );
        member.join().unwrap();
        Bus::remove_root_leftovers(&config);
    }
}
