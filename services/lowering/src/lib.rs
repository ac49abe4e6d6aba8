//! Step 1 of the model, Lowering: can the open gripper reach the table
//! around a candidate without touching the object? (gripper-image extreme
//! learning machine + bi-objective search, and its exact geometric twin).
//!
//! - [`candidates`]: up to 30 points per object and their 51 x 51 patches;
//! - [`elm`]: the gripper-image ELM ((b, theta) to the tip image), trained
//!   by `graspline train lowering`;
//! - [`clearance`]: the distance the tips keep from the part on a mask;
//! - [`bits`]: its tips on a lattice, bit-packed, for fast collision counts;
//! - [`search`]: the bi-objective search (NSGA-II and our NSGA-III survival
//!   on moors, [`gde3`] our own) and the paper's decision rule;
//! - [`exact`]: the exact twin (continuous in t) and the grid-search truth;
//! - [`noise`]: the paper's patch morphing; [`eval`]: Tables 1 and 2;
//! - [`stage`]: one candidate in, a pass (pose + gripper image) or a drop
//!   with its reason and evidence out.
#![warn(missing_docs)]

pub mod bits;
pub mod candidates;
pub mod clearance;
pub mod elm;
pub mod eval;
pub mod exact;
pub mod gde3;
pub mod noise;
pub mod nsga3;
pub mod search;
pub mod stage;
pub mod tip_image;

use graspline_proto::{Candidate, Topic, topics};

/// Candidates this stage consumes.
pub const INPUT: Topic<Candidate> = topics::LOWERING_IN;
/// Candidates it passes on, with pose and gripper image filled in.
pub const OUTPUT: Topic<Candidate> = topics::CLOSING_IN;
