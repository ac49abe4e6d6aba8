//! Topic names: one constant per stream, under a configurable root so that
//! deployments and tests on one host never hear each other.

use std::fmt;
use std::marker::PhantomData;

use crate::codec::Message;
use crate::control::{
    ControlReply, ControlRequest, LedgerStatus, MemberBeat, ObjectDone, ResendTerminals, Terminal,
};
use crate::messages::{AcceptedGrasp, Candidate, DropEvent, ObjectImage};

/// The root prefix of every topic (`graspline` by default): slash-separated
/// segments of `[a-z0-9_-]`, valid as a zenoh key expression, an iceoryx2
/// service name and a file-name prefix.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct Root(String);

/// Why a root prefix was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "topic root {root:?} is invalid: {why} (use 1-64 characters of a-z, 0-9, '_', '-', segments split by '/')"
)]
pub struct RootError {
    root: String,
    why: &'static str,
}

impl Root {
    /// Longest root accepted; iceoryx2 service names are bounded.
    pub const MAX_LEN: usize = 64;

    /// Validates a root prefix.
    pub fn new(root: &str) -> Result<Self, RootError> {
        let err = |why| RootError {
            root: root.to_owned(),
            why,
        };
        if root.is_empty() || root.len() > Self::MAX_LEN {
            return Err(err("wrong length"));
        }
        for segment in root.split('/') {
            if segment.is_empty() {
                return Err(err("empty segment"));
            }
            if !segment
                .bytes()
                .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'_' || b == b'-')
            {
                return Err(err("character outside a-z 0-9 _ -"));
            }
        }
        Ok(Self(root.to_owned()))
    }

    /// The prefix as written.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl Default for Root {
    fn default() -> Self {
        Self("graspline".to_owned())
    }
}

impl fmt::Display for Root {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// A typed stream: its name below the root and the message type it carries.
pub struct Topic<M> {
    suffix: &'static str,
    _message: PhantomData<fn() -> M>,
}

impl<M> Clone for Topic<M> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<M> Copy for Topic<M> {}

impl<M> fmt::Debug for Topic<M> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Topic({})", self.suffix)
    }
}

impl<M: Message> Topic<M> {
    /// A topic `suffix` below the root; suffixes follow the [`Root`] rules.
    pub const fn new(suffix: &'static str) -> Self {
        Self {
            suffix,
            _message: PhantomData,
        }
    }

    /// The name below the root.
    pub fn suffix(&self) -> &'static str {
        self.suffix
    }

    /// The full name under `root`, e.g. `graspline/lowering/in`.
    pub fn name(&self, root: &Root) -> String {
        format!("{}/{}", root.0, self.suffix)
    }
}

/// Every stream of the pipeline.
pub mod topics {
    use super::*;

    /// Object images from the source.
    pub const OBJECTS: Topic<ObjectImage> = Topic::new("objects");
    /// Candidates entering Lowering (with their patch).
    pub const LOWERING_IN: Topic<Candidate> = Topic::new("lowering/in");
    /// Candidates that passed Lowering, entering Closing (pose and image set).
    pub const CLOSING_IN: Topic<Candidate> = Topic::new("closing/in");
    /// Candidates that passed Closing, entering Lifting (image after closing).
    pub const LIFTING_IN: Topic<Candidate> = Topic::new("lifting/in");
    /// Terminal: accepted grasps.
    pub const ACCEPTED: Topic<AcceptedGrasp> = Topic::new("accepted");
    /// Terminal: drop-outs with their reasons, from every stage.
    pub const DROPPED: Topic<DropEvent> = Topic::new("dropped");

    /// The one deduplicated terminal record per candidate (the source).
    pub const TERMINAL: Topic<Terminal> = Topic::new("terminal");
    /// Objects whose every candidate is terminal (the source).
    pub const OBJECTS_DONE: Topic<ObjectDone> = Topic::new("objects/done");
    /// Object images sent by clients (`graspline plan`) for the source to
    /// put through the pipeline; answered on `terminal` and `objects/done`.
    pub const REQUESTS: Topic<ObjectImage> = Topic::new("requests");
    /// Stage instances' heartbeats.
    pub const MEMBERS: Topic<MemberBeat> = Topic::new("control/members");
    /// The source's ledger.
    pub const LEDGER: Topic<LedgerStatus> = Topic::new("control/ledger");
    /// Requests to the supervisor (`graspline swap`).
    pub const CONTROL: Topic<ControlRequest> = Topic::new("control/requests");
    /// The supervisor's answers.
    pub const CONTROL_REPLIES: Topic<ControlReply> = Topic::new("control/replies");

    /// A restarted recorder asks the source to resend terminal records.
    pub const RESEND: Topic<ResendTerminals> = Topic::new("control/resend");

    /// Every topic suffix with the message kind it carries, for recorders
    /// and docs.
    pub const ALL: [(&str, crate::MessageKind); 14] = [
        (OBJECTS.suffix, crate::MessageKind::ObjectImage),
        (LOWERING_IN.suffix, crate::MessageKind::Candidate),
        (CLOSING_IN.suffix, crate::MessageKind::Candidate),
        (LIFTING_IN.suffix, crate::MessageKind::Candidate),
        (ACCEPTED.suffix, crate::MessageKind::AcceptedGrasp),
        (DROPPED.suffix, crate::MessageKind::DropEvent),
        (TERMINAL.suffix, crate::MessageKind::Terminal),
        (OBJECTS_DONE.suffix, crate::MessageKind::ObjectDone),
        (REQUESTS.suffix, crate::MessageKind::ObjectImage),
        (MEMBERS.suffix, crate::MessageKind::MemberBeat),
        (LEDGER.suffix, crate::MessageKind::LedgerStatus),
        (CONTROL.suffix, crate::MessageKind::ControlRequest),
        (CONTROL_REPLIES.suffix, crate::MessageKind::ControlReply),
        (RESEND.suffix, crate::MessageKind::ResendTerminals),
    ];
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roots_follow_key_expression_rules() {
        assert!(Root::new("graspline").is_ok());
        assert!(Root::new("plant-3/cell_2").is_ok());
        for bad in [
            "",
            "a//b",
            "Caps",
            "star*",
            "dollar$",
            "/lead",
            &"x".repeat(65),
        ] {
            assert!(Root::new(bad).is_err(), "{bad:?} accepted");
        }
    }

    #[test]
    fn topic_names_sit_under_the_root() {
        let root = Root::new("test-1").unwrap();
        assert_eq!(topics::LOWERING_IN.name(&root), "test-1/lowering/in");
        assert_eq!(topics::DROPPED.name(&Root::default()), "graspline/dropped");
    }
}
