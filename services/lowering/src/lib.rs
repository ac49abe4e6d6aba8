//! Step 1 of the model, Lowering: can the open gripper reach the table
//! around a candidate without touching the object? (gripper-image extreme
//! learning machine + bi-objective search, and its exact geometric twin).
//!
//! Built so far: candidate selection on the ceiling mask, the paper's patch
//! noise, the exact tip image, the gripper-image ELM and the exact twin.
//! The optimisers (NSGA-II/III, GDE3), the evaluation against grid search
//! and the stage process are issue 4's remaining work.
#![warn(missing_docs)]

pub mod candidates;
pub mod elm;
pub mod exact;
pub mod noise;
pub mod tip_image;

use graspline_proto::{Candidate, Topic, topics};

/// Candidates this stage consumes.
pub const INPUT: Topic<Candidate> = topics::LOWERING_IN;
/// Candidates it passes on, with pose and gripper image filled in.
pub const OUTPUT: Topic<Candidate> = topics::CLOSING_IN;
