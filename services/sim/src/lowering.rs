//! Step 1, exactly: do the open tips overlap the part?

use graspline_geometry::TOUCH_M2;
use graspline_geometry::math::Real;
use serde::Serialize;

use crate::grasp::{Grasp, GripperSpec};
use crate::objects::Part;

/// What lowering found.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LoweringResult {
    /// Whether the open tips come closer to the part than the gripper's
    /// clearance.
    pub collides: bool,
    /// Area where the tips grown by the clearance overlap the part, m^2
    /// (0 when free).
    pub overlap_m2: Real,
    /// Distance the tips keep from the part, m (0 when they touch it).
    pub clearance_kept_m: Real,
}

/// Exact overlap of the two tip rectangles at opening b, grown by the
/// gripper's clearance on every side, with the part.
pub fn lower(part: &Part, grasp: &Grasp, gripper: &GripperSpec) -> LoweringResult {
    let pieces = part.polygon.convex_pieces();
    let geometry = &gripper.geometry;
    let overlap_m2 = geometry.overlap_with_clearance(&pieces, &grasp.pose(), gripper.clearance_m);
    LoweringResult {
        collides: overlap_m2 > TOUCH_M2,
        overlap_m2,
        clearance_kept_m: geometry.clearance_kept(&pieces, &grasp.pose()),
    }
}
