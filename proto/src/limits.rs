//! Size limits on what a message carries, so that nothing a peer sends
//! can grow a message built from it past its topic's limit (64 KiB by
//! default). A stage adds its evidence to a candidate's, and the source
//! wraps a stage's drop-out into a terminal record: were either unbounded,
//! a peer could make our own next message too large to send, and the
//! process sending it would end.
//!
//! [`codec::decode`](crate::codec::decode) refuses a message over any of
//! these (a counted reject where it is heard); our own senders clamp what
//! they build ([`Clamp`]) before they publish.

use crate::{
    AcceptedGrasp, Candidate, ControlReply, ControlRequest, DropEvent, Evidence, LedgerStatus,
    MemberBeat, Outcome, Terminal,
};

/// The longest implementation or evidence name, bytes.
pub const MAX_NAME_BYTES: usize = 64;

/// The most evidence entries a candidate, grasp or drop-out carries
/// (ours give at most 38 with all three stages, names of at most 22 B:
/// the demo's recording).
pub const MAX_EVIDENCE: usize = 64;

/// The longest drop-out detail or control reply error, bytes.
pub const MAX_TEXT_BYTES: usize = 2048;

/// The most members a ledger status lists (and a ledger knows).
pub const MAX_MEMBERS: usize = 64;

/// The most (stage, reason) counts a ledger status lists: every pair
/// there is, with room.
pub const MAX_REASON_COUNTS: usize = 64;

/// Why a message is over a limit.
pub(crate) fn over(what: &str, len: usize, max: usize) -> String {
    format!("{what} of {len} is over the limit of {max}")
}

fn check_name(what: &str, name: &str) -> Result<(), String> {
    match name.len() {
        n if n > MAX_NAME_BYTES => Err(over(&format!("{what} length"), n, MAX_NAME_BYTES)),
        _ => Ok(()),
    }
}

fn check_text(what: &str, text: &str) -> Result<(), String> {
    match text.len() {
        n if n > MAX_TEXT_BYTES => Err(over(&format!("{what} length"), n, MAX_TEXT_BYTES)),
        _ => Ok(()),
    }
}

fn check_evidence(evidence: &[Evidence]) -> Result<(), String> {
    if evidence.len() > MAX_EVIDENCE {
        return Err(over("evidence count", evidence.len(), MAX_EVIDENCE));
    }
    evidence
        .iter()
        .try_for_each(|e| check_name("evidence name", &e.name))
}

/// A message's sizes, checked after it decodes.
pub trait Limits {
    /// `Err` naming the first limit it is over.
    fn check_limits(&self) -> Result<(), String> {
        Ok(())
    }
}

impl Limits for Candidate {
    fn check_limits(&self) -> Result<(), String> {
        check_evidence(&self.evidence)
    }
}

impl Limits for AcceptedGrasp {
    fn check_limits(&self) -> Result<(), String> {
        check_evidence(&self.evidence)
    }
}

impl Limits for DropEvent {
    fn check_limits(&self) -> Result<(), String> {
        check_text("detail", &self.detail)?;
        check_evidence(&self.evidence)
    }
}

impl Limits for MemberBeat {
    fn check_limits(&self) -> Result<(), String> {
        check_name("implementation", &self.implementation)
    }
}

impl Limits for LedgerStatus {
    fn check_limits(&self) -> Result<(), String> {
        if self.members.len() > MAX_MEMBERS {
            return Err(over("member count", self.members.len(), MAX_MEMBERS));
        }
        if self.dropped.len() > MAX_REASON_COUNTS {
            return Err(over("reason count", self.dropped.len(), MAX_REASON_COUNTS));
        }
        self.members
            .iter()
            .try_for_each(|m| check_name("implementation", &m.implementation))
    }
}

impl Limits for Terminal {
    fn check_limits(&self) -> Result<(), String> {
        match &self.outcome {
            Outcome::Accepted(a) => a.check_limits(),
            Outcome::Dropped(d) => d.check_limits(),
        }
    }
}

impl Limits for ControlRequest {
    fn check_limits(&self) -> Result<(), String> {
        match self {
            ControlRequest::Swap { implementation, .. } => {
                check_name("implementation", implementation)
            }
            ControlRequest::Scale { .. } => Ok(()),
        }
    }
}

impl Limits for ControlReply {
    fn check_limits(&self) -> Result<(), String> {
        self.request.check_limits()?;
        self.error
            .as_deref()
            .map_or(Ok(()), |e| check_text("error", e))
    }
}

impl Limits for crate::ObjectImage {}
impl Limits for crate::ObjectDone {}
impl Limits for crate::ResendTerminals {}

/// `text` cut to at most `max` bytes at a character boundary, an
/// ellipsis marking the cut.
pub fn clamp_text(text: &mut String, max: usize) {
    if text.len() <= max {
        return;
    }
    const MARK: &str = "...";
    let mut end = max.saturating_sub(MARK.len());
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    text.truncate(end);
    text.push_str(MARK);
}

fn clamp_evidence(evidence: &mut Vec<Evidence>) {
    // The earliest stage's first: a drop-out's own numbers come last,
    // and are the ones its reason rests on; keep those.
    if evidence.len() > MAX_EVIDENCE {
        evidence.drain(..evidence.len() - MAX_EVIDENCE);
    }
    for e in evidence {
        clamp_text(&mut e.name, MAX_NAME_BYTES);
    }
}

/// What our own senders do before they publish: cut what a message built
/// from a peer's may carry to the limits, so that it always sends.
pub trait Clamp {
    /// Cuts it to the limits.
    fn clamp(&mut self);
}

impl Clamp for Candidate {
    fn clamp(&mut self) {
        clamp_evidence(&mut self.evidence);
    }
}

impl Clamp for AcceptedGrasp {
    fn clamp(&mut self) {
        clamp_evidence(&mut self.evidence);
    }
}

impl Clamp for DropEvent {
    fn clamp(&mut self) {
        clamp_text(&mut self.detail, MAX_TEXT_BYTES);
        clamp_evidence(&mut self.evidence);
    }
}

impl Clamp for ControlReply {
    fn clamp(&mut self) {
        if let Some(e) = &mut self.error {
            clamp_text(e, MAX_TEXT_BYTES);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Stage, codec, fixtures};

    #[test]
    fn text_is_cut_at_a_character_boundary_with_a_mark() {
        let mut s = "ab€€€".to_string();
        clamp_text(&mut s, 7);
        assert_eq!(s, "ab...");
        let mut short = "fine".to_string();
        clamp_text(&mut short, 7);
        assert_eq!(short, "fine");
    }

    #[test]
    fn a_drop_out_past_the_limits_is_refused_and_once_clamped_decodes() {
        let mut d = fixtures::drop_event(1, 2);
        d.detail = "x".repeat(MAX_TEXT_BYTES + 1);
        d.evidence = (0..MAX_EVIDENCE + 5)
            .map(|i| Evidence {
                stage: Stage::Closing,
                name: format!("{i}{}", "n".repeat(MAX_NAME_BYTES)),
                value: i as f32,
            })
            .collect();
        let err = codec::decode::<DropEvent>(&codec::encode(&d)).unwrap_err();
        assert!(
            err.to_string()
                .contains("detail length of 2049 is over the limit of 2048"),
            "{err}"
        );
        d.clamp();
        let back = codec::decode::<DropEvent>(&codec::encode(&d)).unwrap();
        assert_eq!(back.evidence.len(), MAX_EVIDENCE);
        // The last (the dropping stage's own) are the ones kept.
        assert!(
            back.evidence
                .last()
                .unwrap()
                .name
                .starts_with(&format!("{}", MAX_EVIDENCE + 4))
        );
        assert!(back.detail.len() <= MAX_TEXT_BYTES);
    }

    #[test]
    fn a_heartbeat_with_a_long_implementation_name_is_refused() {
        let beat = MemberBeat {
            stage: Stage::Lifting,
            member: 1,
            implementation: "i".repeat(MAX_NAME_BYTES + 1),
            state: crate::MemberState::Serving,
            pid: 1,
            processed: 0,
            rejected: 0,
        };
        let err = codec::decode::<MemberBeat>(&codec::encode(&beat)).unwrap_err();
        assert!(
            err.to_string().contains("implementation length of 65"),
            "{err}"
        );
    }
}
