use std::fmt;

use serde::{Deserialize, Serialize};

/// One object image entering the pipeline; unique per source run.
#[derive(
    Serialize,
    Deserialize,
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Hash,
    PartialOrd,
    Ord,
    schemars::JsonSchema,
)]
pub struct ObjectId(pub u64);

/// One candidate grasp point of one object. A replayed candidate keeps its
/// id, which is what lets terminal events be deduplicated.
#[derive(
    Serialize,
    Deserialize,
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Hash,
    PartialOrd,
    Ord,
    schemars::JsonSchema,
)]
pub struct CandidateId {
    /// The object the candidate lies on.
    pub object: ObjectId,
    /// Index of the candidate among the object's candidates (0-based).
    pub index: u16,
}

impl fmt::Display for ObjectId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "object {}", self.0)
    }
}

impl fmt::Display for CandidateId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "candidate {}/{}", self.object.0, self.index)
    }
}
