//! Step 3 of the model, Lifting: does the object stay between the tips
//! when lifted? A CNN classifier on the 2-channel gripper image after
//! closing (sigmoid output: the probability that the part stays).
#![warn(missing_docs)]

pub mod eval;
pub mod net;
pub mod stage;

use graspline_proto::{AcceptedGrasp, Candidate, Topic, topics};

/// Candidates this stage consumes.
pub const INPUT: Topic<Candidate> = topics::LIFTING_IN;
/// Grasps that passed all three steps.
pub const OUTPUT: Topic<AcceptedGrasp> = topics::ACCEPTED;
