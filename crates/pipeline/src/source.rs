//! The source process's loop: objects in (a feed, and clients' requests),
//! candidates out, addressed; the ledger fed from the stage topics; one
//! terminal record per candidate and a summary per object out; replays
//! of lost work.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use graspline_bus::{Bus, BusError};
use graspline_proto::{Candidate, MemberBeat, ObjectImage, Outcome, Stage, topics};

use crate::error::PipelineError;
use crate::journal::{self, Entry, Journal};
use crate::ledger::{Heard, Ledger, LedgerConfig, Send};
use crate::pump::Helpers;
use crate::recent::RecentRecords;
use crate::stop::StopFlag;

/// How long the source keeps its terminal records for a restarted
/// recorder (about 1 KB each; at 300 candidates a second, 36,000 of them). The
/// supervisor restarts a recorder within seconds (its backoff tops at
/// 5 s); one down longer misses what is older.
pub const RESEND_WINDOW: Duration = Duration::from_secs(120);

/// The most clients' requests that wait to be admitted: minutes of the
/// line's work; more are refused and counted.
pub const MAX_REQUESTS_WAITING: usize = 1024;

/// The most often a resend is served: requests in between are answered
/// together, from the earliest number asked for.
pub const RESEND_EVERY: Duration = Duration::from_secs(1);

/// Where the source's own objects come from.
pub trait ObjectFeed {
    /// The next object, or `None` when there are no more (now).
    fn next_object(&mut self) -> Option<ObjectImage>;
    /// How many are still to come (`u64::MAX`: endless).
    fn left(&self) -> u64;

    /// Skips `n` objects (a restarted source's predecessor sent them).
    fn skip(&mut self, n: u64) {
        for _ in 0..n {
            if self.next_object().is_none() {
                break;
            }
        }
    }
}

/// Makes the candidates of an object (point, patch; no route yet).
pub type CandidateMaker<'a> = dyn Fn(&ObjectImage) -> Vec<Candidate> + 'a;

/// Settings of the source loop.
#[derive(Debug, Clone)]
pub struct SourceOptions {
    /// The ledger's limits.
    pub ledger: LedgerConfig,
    /// How often the ledger is published and replays are looked for
    /// (default 100 ms).
    pub tick: Duration,
    /// Exit once the feed is exhausted and nothing is in flight (default
    /// false: keep serving requests until stopped).
    pub exit_when_done: bool,
    /// On a stop request, how long to wait for the work in flight
    /// (default 30 s).
    pub drain_limit: Duration,
    /// The journal to take over at start and append to (none: a killed
    /// source forgets what was in flight).
    pub journal: Option<std::path::PathBuf>,
    /// Rewrite the journal as a [`journal::Snapshot`] once this many bytes
    /// were appended since its last rewrite (default
    /// [`JOURNAL_REWRITE_AFTER`]).
    pub journal_rewrite_after: u64,
}

/// The journal is summed up after this many bytes (about 8,000 objects of
/// 128 x 128 pixels): what a restarted source reads and makes again stays
/// within a few minutes of a busy line's work, and a rewrite (the objects
/// in flight, at most the ledger's window) happens a few times an hour.
pub const JOURNAL_REWRITE_AFTER: u64 = 16 << 20;

impl Default for SourceOptions {
    fn default() -> Self {
        Self {
            ledger: LedgerConfig::default(),
            tick: Duration::from_millis(100),
            exit_when_done: false,
            drain_limit: Duration::from_secs(30),
            journal: None,
            journal_rewrite_after: JOURNAL_REWRITE_AFTER,
        }
    }
}

/// What the source did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SourceReport {
    /// Objects sent.
    pub objects: u64,
    /// Objects finished.
    pub objects_done: u64,
    /// Terminal records published.
    pub terminals: u64,
    /// Candidates sent again.
    pub replays: u64,
    /// Terminal events heard twice.
    pub duplicates: u64,
    /// Messages that did not decode.
    pub rejected: u64,
    /// Resend requests heard (served at most once per [`RESEND_EVERY`]).
    pub resend_requests: u64,
    /// Events shed, the queue from its subscribers full.
    pub shed: u64,
    /// Clients' requests refused, [`MAX_REQUESTS_WAITING`] waiting.
    pub requests_refused: u64,
}

enum Event {
    Member(MemberBeat),
    Request(Box<ObjectImage>),
    Progress(graspline_proto::CandidateId, Stage, u8),
    Terminal(Box<Outcome>),
    Resend(Option<u64>),
}

/// Runs the source until the feed is done (with `exit_when_done`) or
/// `stop` is set and the work in flight has ended.
pub fn run_source(
    bus: &Bus,
    feed: &mut dyn ObjectFeed,
    make: &CandidateMaker<'_>,
    stop: &StopFlag,
    options: &SourceOptions,
) -> Result<SourceReport, PipelineError> {
    // The journal first: one that cannot be used fails before the bus
    // is touched.
    let mut ledger = Ledger::new(options.ledger.clone());
    // This source's records of the last minutes, for a restarted recorder
    // to fill its gap from.
    let mut history = RecentRecords::new(RESEND_WINDOW);
    // Objects admitted from the feed, for a successor to skip.
    let mut from_feed_admitted = 0;
    let mut journal = match &options.journal {
        Some(path) => {
            let entries = journal::read(path)?;
            let mut journal = Journal::open(path)?;
            if !entries.is_empty() {
                let records = entries.len();
                from_feed_admitted = ledger.restore(entries, make, Instant::now());
                feed.skip(from_feed_admitted);
                tracing::warn!(
                    in_flight = ledger.in_flight(),
                    from_feed = from_feed_admitted,
                    records,
                    "took over the journal of a previous source"
                );
                // Summed up at once, so that a source restarted again and
                // again does not read the same records each time.
                let snapshot = Entry::Snapshot(Box::new(ledger.snapshot(from_feed_admitted)));
                journal.rewrite(&snapshot)?;
            }
            Some(journal)
        }
        None => None,
    };
    let objects = bus.publisher(topics::OBJECTS)?;
    let lowering = bus.publisher(topics::LOWERING_IN)?;
    let terminals = bus.publisher(topics::TERMINAL)?;
    let done_objects = bus.publisher(topics::OBJECTS_DONE)?;
    let ledger_pub = bus.publisher(topics::LEDGER)?;
    let (tx, rx) = crate::pump::queue();
    let rejected = Arc::new(AtomicU64::new(0));
    // Each pump is held as it starts: an early return stops those begun.
    let mut helpers = Helpers::new(Arc::default());
    helpers.pump(
        bus.subscriber(topics::MEMBERS)?,
        &tx,
        |b| Some(Event::Member(b)),
        &rejected,
    );
    helpers.pump(
        bus.subscriber(topics::REQUESTS)?,
        &tx,
        |o| Some(Event::Request(Box::new(o))),
        &rejected,
    );
    helpers.pump(
        bus.subscriber(topics::CLOSING_IN)?,
        &tx,
        |c: Candidate| Some(Event::Progress(c.id, Stage::Closing, c.attempt)),
        &rejected,
    );
    helpers.pump(
        bus.subscriber(topics::LIFTING_IN)?,
        &tx,
        |c: Candidate| Some(Event::Progress(c.id, Stage::Lifting, c.attempt)),
        &rejected,
    );
    helpers.pump(
        bus.subscriber(topics::ACCEPTED)?,
        &tx,
        |a| Some(Event::Terminal(Box::new(Outcome::Accepted(a)))),
        &rejected,
    );
    helpers.pump(
        bus.subscriber(topics::DROPPED)?,
        &tx,
        |d| Some(Event::Terminal(Box::new(Outcome::Dropped(d)))),
        &rejected,
    );
    helpers.pump(
        bus.subscriber(topics::RESEND)?,
        &tx,
        |r: graspline_proto::ResendTerminals| Some(Event::Resend(r.after_seq)),
        &rejected,
    );
    drop(tx);

    // Entries not journaled since the last that was (said once, not per
    // entry: a full disk would otherwise fill the log with the same line).
    let mut unjournaled = 0u64;
    let mut note = |entry: Entry, ledger: &Ledger, from_feed: u64| {
        let Some(j) = &mut journal else { return };
        let snapshot = || Entry::Snapshot(Box::new(ledger.snapshot(from_feed)));
        let written = if unjournaled > 0 {
            // A failed append may have left part of a record, which would
            // end the journal for its reader there: start it afresh from
            // the ledger, which holds this entry already.
            j.rewrite(&snapshot())
        } else {
            j.append(&entry).and_then(|()| {
                if j.appended() < options.journal_rewrite_after {
                    return Ok(());
                }
                j.rewrite(&snapshot())
            })
        };
        match written {
            // Accounting goes on in memory; only a restart would miss it.
            Err(e) if unjournaled == 0 => {
                unjournaled = 1;
                tracing::error!(
                    "{e}; going on without it (a source restarted now would not know this run's work)"
                );
            }
            Err(_) => unjournaled += 1,
            Ok(()) if unjournaled > 0 => {
                tracing::warn!(
                    unjournaled,
                    "the journal is written again (summed up afresh)"
                );
                unjournaled = 0;
            }
            Ok(()) => {}
        }
    };
    let mut report = SourceReport::default();
    let mut requests: std::collections::VecDeque<ObjectImage> = Default::default();
    // The next object and its candidates, made but not yet admitted.
    let mut pending: Option<(ObjectImage, Vec<Candidate>, bool)> = None;
    let mut next_tick = Instant::now();
    let mut stopping: Option<Instant> = None;
    // A resend asked for and not yet served, and when the last was.
    let mut resend_wanted: Option<Option<u64>> = None;
    let mut last_resend: Option<Instant> = None;
    let send = |s: &Send| -> Result<(), BusError> {
        objects.publish(&s.object)?;
        for c in &s.candidates {
            lowering.publish(c)?;
        }
        Ok(())
    };
    let result: Result<(), PipelineError> = 'run: loop {
        if let Err(e) = helpers.check() {
            break Err(e);
        }
        let now = Instant::now();
        if stopping.is_none() && stop.is_set() {
            stopping = Some(now);
        }
        if stopping.is_none() {
            // Requests first: a person is waiting on them.
            loop {
                if pending.is_none() {
                    pending = match requests.pop_front() {
                        Some(o) => Some((o, false)),
                        None => feed.next_object().map(|o| (o, true)),
                    }
                    .map(|(o, from_feed)| {
                        let cs = make(&o);
                        (o, cs, from_feed)
                    });
                }
                let Some((_, cs, _)) = &pending else { break };
                if !ledger.can_admit(cs.len()) {
                    break;
                }
                let (o, cs, from_feed) = pending.take().expect("checked above");
                let Some((s, done)) = ledger.admit(o, cs, now) else {
                    break;
                };
                from_feed_admitted += u64::from(from_feed);
                note(
                    Entry::Admitted {
                        object: s.object.clone(),
                        route: s.candidates.first().map(|c| c.route).unwrap_or_default(),
                        from_feed,
                    },
                    &ledger,
                    from_feed_admitted,
                );
                report.objects += 1;
                if let Err(e) = send(&s) {
                    break 'run Err(e.into());
                }
                if let Some(d) = done {
                    report.objects_done += 1;
                    if let Err(e) = done_objects.publish(&d) {
                        tracing::warn!("objects/done: {e}");
                    }
                }
            }
        }
        if now >= next_tick {
            for s in ledger.tick(now) {
                report.replays += s.candidates.len() as u64;
                tracing::info!(
                    object = s.object.object_id.0,
                    n = s.candidates.len(),
                    "replaying"
                );
                if let Err(e) = send(&s) {
                    tracing::warn!("replay: {e}");
                }
            }
            let left = feed
                .left()
                .saturating_add(requests.len() as u64 + pending.is_some() as u64);
            if let Err(e) = ledger_pub.publish(&ledger.status(left)) {
                break Err(e.into());
            }
            next_tick = now + options.tick;
            // A stopping source admits nothing more: only what is in flight
            // can still finish (an object made but never admitted is made
            // again by the source that takes the journal over).
            let drained = ledger.in_flight() == 0;
            let idle = drained && pending.is_none() && requests.is_empty();
            if (stopping.is_some() && drained)
                || (idle && options.exit_when_done && feed.left() == 0)
            {
                break Ok(());
            }
            if stopping.is_some_and(|t| now.duration_since(t) > options.drain_limit) {
                tracing::warn!(
                    in_flight = ledger.in_flight(),
                    "stopping with work in flight"
                );
                break Ok(());
            }
        }
        // A recorder asks once as it starts; a peer asking in a loop
        // would have every record of minutes republished each time.
        if let Some(after) = resend_wanted
            && last_resend.is_none_or(|t: Instant| t.elapsed() >= RESEND_EVERY)
        {
            resend_wanted = None;
            last_resend = Some(Instant::now());
            {
                let (records, lost) = history.after(after);
                if lost {
                    tracing::warn!(
                        ?after,
                        "a restarted recorder asks for records older than the {} s kept: \
                         those are not in its recording",
                        RESEND_WINDOW.as_secs()
                    );
                }
                let mut n = 0;
                for (t, done) in records {
                    if let Err(e) = terminals.publish(t) {
                        break 'run Err(e.into());
                    }
                    // The object's end too: a recording that missed it
                    // would show the object unfinished.
                    if let Some(d) = done
                        && let Err(e) = done_objects.publish(d)
                    {
                        break 'run Err(e.into());
                    }
                    n += 1;
                }
                tracing::info!(n, "resent terminal records");
            }
        }
        let event = match rx.recv_timeout(next_tick.saturating_duration_since(Instant::now())) {
            Ok(e) => e,
            Err(mpsc::RecvTimeoutError::Timeout) => continue,
            Err(mpsc::RecvTimeoutError::Disconnected) => break helpers.check(),
        };
        let now = Instant::now();
        match event {
            Event::Member(b) => {
                if ledger.hear_member(&b, now) {
                    next_tick = now;
                }
            }
            Event::Request(o) if requests.len() >= MAX_REQUESTS_WAITING => {
                // A client that sends faster than the line decides would
                // grow this queue without end; its request goes
                // unanswered, and it times out with a clear error.
                report.requests_refused += 1;
                if report.requests_refused.is_power_of_two() {
                    tracing::warn!(
                        object = o.object_id.0,
                        refused = report.requests_refused,
                        "{MAX_REQUESTS_WAITING} requests wait already: one refused \
                         (said again at twice as many)"
                    );
                }
            }
            Event::Request(o) => requests.push_back(*o),
            Event::Progress(id, stage, attempt) => ledger.progress(id, stage, attempt, now),
            Event::Terminal(outcome) => match ledger.terminal(*outcome, now) {
                Heard::Recorded(t, done) => {
                    report.terminals += 1;
                    // Published before it is journaled: a source killed in
                    // between replays the candidate rather than leave a
                    // journaled record nobody received.
                    if let Err(e) = terminals.publish(&t) {
                        break Err(e.into());
                    }
                    history.push(t.clone(), done.clone(), now);
                    note(
                        Entry::Recorded {
                            id: t.outcome.id(),
                            dropped: match &t.outcome {
                                Outcome::Accepted(_) => None,
                                Outcome::Dropped(d) => Some((d.stage, d.reason)),
                            },
                        },
                        &ledger,
                        from_feed_admitted,
                    );
                    if let Some(d) = done {
                        report.objects_done += 1;
                        if let Err(e) = done_objects.publish(&d) {
                            break Err(e.into());
                        }
                    }
                }
                Heard::Duplicate => report.duplicates += 1,
                Heard::Unknown => {}
            },
            Event::Resend(after) => {
                report.resend_requests += 1;
                // Asked again before the last was served: one answer
                // from the earliest number asked for (`None`: all).
                resend_wanted = Some(match resend_wanted {
                    Some(earlier) => earlier.min(after),
                    None => after,
                });
            }
        }
    };
    report.shed = helpers.shed();
    let joined = helpers.join();
    report.rejected = rejected.load(Ordering::Relaxed);
    result.and(joined).map(|()| report)
}

#[cfg(test)]
mod tests {
    use graspline_bus::BusConfig;

    use super::*;

    struct NoObjects;

    impl ObjectFeed for NoObjects {
        fn next_object(&mut self) -> Option<ObjectImage> {
            None
        }

        fn left(&self) -> u64 {
            0
        }
    }

    /// A journal that cannot be opened is named as the journal, with its
    /// path and the OS's reason (it used to read "bus configuration: ...").
    #[test]
    fn an_unusable_journal_is_named_as_the_journal() {
        let root = format!("t{}-journal-dir", std::process::id());
        let config = BusConfig {
            root: graspline_proto::Root::new(&root).unwrap(),
            ..BusConfig::default()
        };
        let dir = std::env::temp_dir().join(format!("graspline-{root}"));
        std::fs::create_dir_all(&dir).unwrap();
        let result = {
            let bus = Bus::open(&config, "source").unwrap();
            let options = SourceOptions {
                journal: Some(dir.clone()),
                exit_when_done: true,
                ..SourceOptions::default()
            };
            run_source(
                &bus,
                &mut NoObjects,
                &|_| Vec::new(),
                &StopFlag::new(),
                &options,
            )
        };
        std::fs::remove_dir_all(&dir).unwrap();
        Bus::remove_root_leftovers(&config);
        // Refused before the bus was touched: nothing left in shared memory.
        assert_eq!(Bus::root_files(&config), Vec::<String>::new());
        let e = result.unwrap_err();
        assert!(matches!(e, PipelineError::Journal(_)), "{e:?}");
        let message = e.to_string();
        assert!(
            message.starts_with(&format!("journal {}: ", dir.display())),
            "{message}"
        );
    }
}
