//! What a long-running process remembers of the candidates it has seen:
//! enough to tell a late duplicate from a new candidate, for as long as a
//! duplicate can still come, and no longer. A plant running for days
//! would otherwise keep every candidate it ever saw (hundreds a second).

use std::collections::{HashSet, VecDeque};
use std::time::{Duration, Instant};

use graspline_proto::{CandidateId, ObjectDone, Terminal};

/// How long candidates and records are remembered by default: far past
/// any replay (10 s after a stall) or restart (seconds), and the
/// source's resend window (2 min), so forgetting loses nothing a process
/// still meets, while memory stays bounded by the rate (at 300
/// candidates a second, 54,000 ids). It was 10 min: `bench soak` then
/// showed the source and recorder growing until minute 10.
pub const REMEMBER_FOR: Duration = Duration::from_secs(180);

/// Candidate ids, each forgotten [`REMEMBER_FOR`] (or the given time)
/// after it was first seen.
#[derive(Debug)]
pub struct RecentIds {
    ids: HashSet<CandidateId>,
    order: VecDeque<(Instant, CandidateId)>,
    keep: Duration,
}

impl RecentIds {
    /// Remembers each id for `keep`.
    pub fn new(keep: Duration) -> Self {
        Self {
            ids: HashSet::new(),
            order: VecDeque::new(),
            keep,
        }
    }

    /// Notes `id`, seen at `now`; false when it is already remembered.
    pub fn insert(&mut self, id: CandidateId, now: Instant) -> bool {
        let new = self.ids.insert(id);
        if new {
            self.order.push_back((now, id));
        }
        new
    }

    /// Whether `id` is remembered.
    pub fn contains(&self, id: &CandidateId) -> bool {
        self.ids.contains(id)
    }

    /// Forgets what was first seen more than the keeping time before
    /// `now`.
    pub fn forget_old(&mut self, now: Instant) {
        while let Some(&(seen, id)) = self.order.front() {
            if now.saturating_duration_since(seen) <= self.keep {
                break;
            }
            self.order.pop_front();
            self.ids.remove(&id);
        }
    }

    /// Ids remembered.
    pub fn len(&self) -> usize {
        self.ids.len()
    }

    /// Whether none is.
    pub fn is_empty(&self) -> bool {
        self.ids.is_empty()
    }
}

/// The source's terminal records, in order, each with the object's done
/// record where it was the object's last, kept for a restarted recorder
/// to fill its gap from ([`Self::after`]) for as long as a recorder can
/// be down and come back (`keep`), and no longer: about 1 KB each.
#[derive(Debug)]
pub struct RecentRecords {
    records: VecDeque<(Instant, Terminal, Option<ObjectDone>)>,
    keep: Duration,
    /// The highest number forgotten.
    forgotten: Option<u64>,
}

impl RecentRecords {
    /// Keeps each record for `keep`.
    pub fn new(keep: Duration) -> Self {
        Self {
            records: VecDeque::new(),
            keep,
            forgotten: None,
        }
    }

    /// Keeps `record` (and the done record it completed), published at
    /// `now`, and forgets the ones older than the keeping time.
    pub fn push(&mut self, record: Terminal, done: Option<ObjectDone>, now: Instant) {
        while self
            .records
            .front()
            .is_some_and(|(t, ..)| now.saturating_duration_since(*t) > self.keep)
        {
            let (_, gone, _) = self.records.pop_front().expect("a front");
            self.forgotten = self.forgotten.max(Some(gone.seq));
        }
        self.records.push_back((now, record, done));
    }

    /// The records after number `after` (all, for `None`), and whether
    /// some after it are already forgotten (the gap is older than the
    /// keeping time).
    pub fn after(
        &self,
        after: Option<u64>,
    ) -> (impl Iterator<Item = (&Terminal, Option<&ObjectDone>)>, bool) {
        let from = self
            .records
            .partition_point(|(_, t, _)| after.is_some_and(|a| t.seq <= a));
        let lost = self.forgotten.is_some_and(|f| after.is_none_or(|a| f > a));
        (
            self.records.range(from..).map(|(_, t, d)| (t, d.as_ref())),
            lost,
        )
    }

    /// Records kept.
    pub fn len(&self) -> usize {
        self.records.len()
    }

    /// Whether none is.
    pub fn is_empty(&self) -> bool {
        self.records.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use graspline_proto::{ObjectId, Outcome, fixtures};

    fn id(index: u16) -> CandidateId {
        CandidateId {
            object: ObjectId(1),
            index,
        }
    }

    #[test]
    fn an_id_is_remembered_for_its_keeping_time_and_then_forgotten() {
        let t0 = Instant::now();
        let mut ids = RecentIds::new(Duration::from_secs(10));
        assert!(ids.insert(id(0), t0));
        assert!(!ids.insert(id(0), t0 + Duration::from_secs(5)));
        assert!(ids.insert(id(1), t0 + Duration::from_secs(8)));
        ids.forget_old(t0 + Duration::from_secs(10));
        assert!(ids.contains(&id(0)) && ids.contains(&id(1)));
        // Kept from when it was first seen, not last.
        ids.forget_old(t0 + Duration::from_secs(11));
        assert!(!ids.contains(&id(0)) && ids.contains(&id(1)));
        ids.forget_old(t0 + Duration::from_secs(19));
        assert!(ids.is_empty());
        assert!(ids.insert(id(0), t0 + Duration::from_secs(20)));
    }

    #[test]
    fn records_after_a_number_come_from_those_kept_and_a_forgotten_gap_is_said() {
        let t0 = Instant::now();
        let record = |seq: u64| Terminal {
            seq,
            outcome: Outcome::Dropped(fixtures::drop_event(1, seq as u16)),
            attempts: 1,
            latency_us: 1,
        };
        let mut kept = RecentRecords::new(Duration::from_secs(60));
        for (k, seq) in [0, 1, 2, 4].into_iter().enumerate() {
            kept.push(record(seq), None, t0 + Duration::from_secs(30 * k as u64));
        }
        // Pushed at 90 s: number 0 (at 0 s) is forgotten.
        assert_eq!(kept.len(), 3);
        let seqs = |after| {
            let (records, lost) = kept.after(after);
            (records.map(|(t, _)| t.seq).collect::<Vec<_>>(), lost)
        };
        assert_eq!(seqs(Some(1)), (vec![2, 4], false));
        assert_eq!(seqs(Some(0)), (vec![1, 2, 4], false));
        assert_eq!(seqs(Some(4)), (vec![], false));
        // A recorder that holds nothing lost the forgotten one; a number
        // skipped (a source that took over a journal) is not lost.
        assert_eq!(seqs(None), (vec![1, 2, 4], true));
        let mut later = RecentRecords::new(Duration::from_secs(60));
        later.push(record(7), None, t0);
        assert!(!later.after(Some(5)).1);
    }
}
