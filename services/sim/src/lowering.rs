//! Step 1, exactly: do the open tips overlap the part?

use graspline_geometry::math::Real;
use serde::Serialize;

use crate::grasp::{Grasp, GripperSpec};
use crate::objects::Part;

/// What lowering found.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LoweringResult {
    /// Whether the open tips touch the part.
    pub collides: bool,
    /// Area of the overlap, m^2 (0 when free).
    pub overlap_m2: Real,
}

/// Exact overlap of the two tip rectangles at opening b with the part.
pub fn lower(part: &Part, grasp: &Grasp, gripper: &GripperSpec) -> LoweringResult {
    let pieces = part.polygon.convex_pieces();
    let overlap_m2 = gripper
        .geometry
        .overlap_tips_polygon(&pieces, &grasp.pose());
    LoweringResult {
        collides: overlap_m2 > 0.0,
        overlap_m2,
    }
}
