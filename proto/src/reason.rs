use std::fmt;

use serde::{Deserialize, Serialize};

use crate::messages::Stage;

/// Why a candidate left the pipeline. A stable code: append variants only
/// (the encoding is positional) and never reuse a retired one. The numbers
/// behind the decision travel beside it as `Evidence`.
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
pub enum ReasonCode {
    /// Lowering: no collision-free pose of the open gripper within b_max
    /// (object too wide or crowded there).
    NoCollisionFreePose,
    /// Closing: the object was pushed out of the gripper; the tips closed
    /// on nothing.
    PushedOut,
    /// Lifting: the object slips out of the tips when lifted (grip too far
    /// from the centre of mass for the friction available).
    SlipsWhileLifting,
    /// Any stage: the candidate message lacked what the stage needs (no
    /// patch, no pose, wrong image size) and was refused, not guessed at.
    InvalidCandidate,
}

impl ReasonCode {
    /// Every code, in wire order.
    pub const ALL: [ReasonCode; 4] = [
        ReasonCode::NoCollisionFreePose,
        ReasonCode::PushedOut,
        ReasonCode::SlipsWhileLifting,
        ReasonCode::InvalidCandidate,
    ];

    /// Snake-case code used in JSON, recordings and reports.
    pub fn as_str(self) -> &'static str {
        match self {
            ReasonCode::NoCollisionFreePose => "no_collision_free_pose",
            ReasonCode::PushedOut => "pushed_out",
            ReasonCode::SlipsWhileLifting => "slips_while_lifting",
            ReasonCode::InvalidCandidate => "invalid_candidate",
        }
    }

    /// The stage whose physics this reason describes; `None` for reasons
    /// any stage may give.
    pub fn stage(self) -> Option<Stage> {
        match self {
            ReasonCode::NoCollisionFreePose => Some(Stage::Lowering),
            ReasonCode::PushedOut => Some(Stage::Closing),
            ReasonCode::SlipsWhileLifting => Some(Stage::Lifting),
            ReasonCode::InvalidCandidate => None,
        }
    }
}

impl fmt::Display for ReasonCode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}
