//! Plane geometry for graspline, in metres, in the table plane seen from
//! above (x right, y down the ceiling image, angles counter-clockwise in
//! that frame): validated part polygons, the gripper's tip rectangles, and
//! the convex pieces physics and overlap tests work on.
#![warn(missing_docs)]

pub mod math;
mod polygon;
mod tips;

pub use polygon::{Polygon, ShapeError, ShapeLimits};
pub use tips::{GripperGeometry, GripperPose2, TOUCH_M2};
