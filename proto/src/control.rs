//! The pipeline's own bookkeeping on the bus: stage instances announcing
//! themselves, the source's ledger of candidates in flight, the one
//! deduplicated terminal record per candidate, and requests to the
//! supervisor. See ARCHITECTURE.md, "Candidate accounting".

use serde::{Deserialize, Serialize};

use crate::codec::{Message, MessageKind};
use crate::ids::{CandidateId, ObjectId};
use crate::messages::{AcceptedGrasp, DropEvent, Stage};
use crate::reason::ReasonCode;

/// Whether an instance takes new work.
#[derive(Serialize, Deserialize, Debug, Clone, Copy, PartialEq, Eq, Hash, schemars::JsonSchema)]
pub enum MemberState {
    /// Takes new candidates.
    Serving,
    /// Finishes what is addressed to it, takes nothing new, then exits
    /// (asked to stop, or being swapped out).
    Draining,
}

/// A stage instance's heartbeat, every 100 ms: the source addresses work
/// only to members it has heard from, and replays the work of members it
/// stops hearing.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq, schemars::JsonSchema)]
pub struct MemberBeat {
    /// Its stage.
    pub stage: Stage,
    /// Unique per incarnation within a run (a restarted instance gets a
    /// new one, so the source can tell it from the dead one).
    pub member: u32,
    /// Which implementation it runs ("learned", "exact", "sim", ...).
    pub implementation: String,
    /// Serving or draining.
    pub state: MemberState,
    /// Its process id.
    pub pid: u32,
    /// Candidates it has decided so far.
    pub processed: u64,
    /// Candidates it refused as malformed, plus undecodable messages.
    pub rejected: u64,
}

/// How much of the work in flight sits with one member.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq, schemars::JsonSchema)]
pub struct MemberLoad {
    /// Its stage.
    pub stage: Stage,
    /// Its member id.
    pub member: u32,
    /// As last heard.
    pub state: MemberState,
    /// Its implementation.
    pub implementation: String,
    /// Candidates now at its stage and addressed to it.
    pub in_flight: u32,
}

/// Drop-outs of one (stage, reason), for status lines and reports.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq, schemars::JsonSchema)]
pub struct ReasonCount {
    /// Stage that dropped.
    pub stage: Stage,
    /// Why.
    pub reason: ReasonCode,
    /// How many candidates.
    pub count: u64,
}

/// The source's ledger, published every 100 ms and on every change of
/// members: the supervisor's status line, `graspline swap` and draining
/// members read it.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq, schemars::JsonSchema)]
pub struct LedgerStatus {
    /// The source's process id.
    pub pid: u32,
    /// Objects whose candidates have been sent.
    pub objects_admitted: u64,
    /// Objects whose every candidate has a terminal record.
    pub objects_done: u64,
    /// Objects the source still has to send (`u64::MAX`: endless).
    pub objects_left: u64,
    /// Candidates sent and not yet terminal.
    pub candidates_in_flight: u32,
    /// Terminal records: accepted grasps.
    pub accepted: u64,
    /// Terminal records: drop-outs by stage and reason.
    pub dropped: Vec<ReasonCount>,
    /// Candidates sent again (a member died or stalled).
    pub replays: u64,
    /// Terminal events heard again after the first and not recorded twice.
    pub duplicates: u64,
    /// Every member heard from and not yet gone.
    pub members: Vec<MemberLoad>,
}

/// What finally happened to a candidate.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq, schemars::JsonSchema)]
pub enum Outcome {
    /// It passed all three steps.
    Accepted(AcceptedGrasp),
    /// A stage dropped it.
    Dropped(DropEvent),
}

impl Outcome {
    /// The candidate.
    pub fn id(&self) -> CandidateId {
        match self {
            Outcome::Accepted(a) => a.id,
            Outcome::Dropped(d) => d.id,
        }
    }

    /// How many candidates its object has.
    pub fn of(&self) -> u16 {
        match self {
            Outcome::Accepted(a) => a.of,
            Outcome::Dropped(d) => d.of,
        }
    }
}

/// The one terminal record of a candidate, published by the source after
/// deduplication: exactly one per candidate sent, except that a source
/// killed between publishing a record and journaling it has its successor
/// publish that candidate's record again (the recorder writes it once).
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq, schemars::JsonSchema)]
pub struct Terminal {
    /// Increasing in the order the source recorded them, unique within a
    /// run (a source that took over a journal skips one).
    pub seq: u64,
    /// What happened.
    pub outcome: Outcome,
    /// How many times the candidate was sent (1 without replays).
    pub attempts: u8,
    /// Microseconds from the candidate's first sending to this record.
    pub latency_us: u64,
}

/// A request to whoever runs the pipeline (`graspline up`).
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq, schemars::JsonSchema)]
pub enum ControlRequest {
    /// Replace the running instances of `stage` by `implementation`, with
    /// nothing lost: the new ones start, the old ones drain and exit.
    Swap {
        /// The stage.
        stage: Stage,
        /// Its new implementation.
        implementation: String,
        /// The asker's id for this request: it is sent again until answered
        /// (a supervisor on another host may not have linked to the asker
        /// yet), and carried out once.
        id: u64,
    },
    /// Run `instances` instances of `stage`.
    Scale {
        /// The stage.
        stage: Stage,
        /// How many.
        instances: u16,
        /// As [`ControlRequest::Swap`]'s.
        id: u64,
    },
}

impl ControlRequest {
    /// The stage it changes.
    pub fn stage(&self) -> Stage {
        match self {
            ControlRequest::Swap { stage, .. } | ControlRequest::Scale { stage, .. } => *stage,
        }
    }
}

/// The supervisor's answer to a [`ControlRequest`].
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq, schemars::JsonSchema)]
pub struct ControlReply {
    /// The request answered.
    pub request: ControlRequest,
    /// `None` when done; why not otherwise.
    pub error: Option<String>,
}

/// An object the source has finished: every candidate has its record.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq, schemars::JsonSchema)]
pub struct ObjectDone {
    /// The object.
    pub object_id: ObjectId,
    /// Its candidates.
    pub candidates: u16,
    /// How many were accepted.
    pub accepted: u16,
    /// Microseconds from its first candidate's sending to its last record.
    pub latency_us: u64,
}

/// A restarted recorder's request: publish again every terminal record
/// after `after_seq` (all of them when `None`), so the recording has no
/// gap where the recorder was down.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq, schemars::JsonSchema)]
pub struct ResendTerminals {
    /// The last record the recorder already has.
    pub after_seq: Option<u64>,
}

impl Message for ResendTerminals {
    const KIND: MessageKind = MessageKind::ResendTerminals;
}

impl Message for MemberBeat {
    const KIND: MessageKind = MessageKind::MemberBeat;
}
impl Message for LedgerStatus {
    const KIND: MessageKind = MessageKind::LedgerStatus;
}
impl Message for Terminal {
    const KIND: MessageKind = MessageKind::Terminal;
}
impl Message for ControlRequest {
    const KIND: MessageKind = MessageKind::ControlRequest;
}
impl Message for ControlReply {
    const KIND: MessageKind = MessageKind::ControlReply;
}
impl Message for ObjectDone {
    const KIND: MessageKind = MessageKind::ObjectDone;
}
