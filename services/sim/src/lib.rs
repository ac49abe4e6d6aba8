//! The simulator: the source of every label and the ground-truth twin of
//! every learned stage. Planar physics of one grasp (exact lowering
//! overlap, rapier closing with area-integrated table friction, a
//! soft-finger lifting test) on procedural or loaded parts.
#![warn(missing_docs)]

pub mod calibrate;
pub mod closing;
pub mod dataset;
pub mod grasp;
pub mod lifting;
pub mod load;
pub mod lowering;
pub mod objects;
pub mod shapes;
pub mod stage;

pub use grasp::{Grasp, GraspReport, GripperSpec, Outcome, SimConfig, simulate};
pub use objects::{Families, Family, Part};
pub use stage::{GroundTruth, PlacedPart, Verdict};
