use parry2d::query;
use parry2d::shape::{Cuboid, SharedShape};
use parry2d::transformation::convex_polygons_intersection_points;

use crate::math::{Isometry, Point, Real, Vector, unit};

/// The parallel-jaw gripper's tips (design defaults: two 1 x 2 cm tips,
/// opening 0-8 cm).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GripperGeometry {
    /// Tip extent along the closing axis, m (default 0.01).
    pub tip_depth_m: Real,
    /// Tip extent across the closing axis, m (default 0.02).
    pub tip_width_m: Real,
    /// Largest opening width b, m (default 0.08).
    pub b_max_m: Real,
}

impl Default for GripperGeometry {
    fn default() -> Self {
        Self {
            tip_depth_m: 0.01,
            tip_width_m: 0.02,
            b_max_m: 0.08,
        }
    }
}

/// Where the gripper stands: its centre, closing-axis angle and opening
/// width (the gap between the inner tip faces).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GripperPose2 {
    /// Gripper centre (p + t * u(theta)), m.
    pub centre: Point,
    /// Closing-axis angle, rad.
    pub theta_rad: Real,
    /// Opening width b, m.
    pub b_m: Real,
}

impl GripperPose2 {
    /// The frame whose x axis is the closing axis, origin at the centre.
    pub fn frame(&self) -> Isometry {
        Isometry::new(self.centre.coords, self.theta_rad)
    }
}

impl GripperGeometry {
    /// Half extents of one tip as a parry cuboid.
    pub fn tip_cuboid(&self) -> Cuboid {
        Cuboid::new(Vector::new(self.tip_depth_m / 2.0, self.tip_width_m / 2.0))
    }

    /// World poses of the two tips' centres (negative side first).
    pub fn tip_poses(&self, pose: &GripperPose2) -> [Isometry; 2] {
        let offset = pose.b_m / 2.0 + self.tip_depth_m / 2.0;
        let u = unit(pose.theta_rad);
        [-1.0, 1.0].map(|s| Isometry::new(pose.centre.coords + u * (s * offset), pose.theta_rad))
    }

    /// Corners of both tips in world coordinates, counter-clockwise each.
    pub fn tip_corners(&self, pose: &GripperPose2) -> [[Point; 4]; 2] {
        let (hx, hy) = (self.tip_depth_m / 2.0, self.tip_width_m / 2.0);
        let local = [
            Point::new(-hx, -hy),
            Point::new(hx, -hy),
            Point::new(hx, hy),
            Point::new(-hx, hy),
        ];
        self.tip_poses(pose).map(|iso| local.map(|p| iso * p))
    }

    /// Area (m^2) where the open tips at `pose` overlap the part given as
    /// its convex pieces (see [`Polygon::convex_pieces`]); 0 means the
    /// gripper can be lowered there. Exact: parry's intersection tests and
    /// convex clipping, no rasterisation.
    pub fn overlap_tips_polygon(
        &self,
        pieces: &[(Isometry, SharedShape)],
        pose: &GripperPose2,
    ) -> Real {
        let tip = self.tip_cuboid();
        let corners = self.tip_corners(pose);
        let mut area = 0.0;
        for (tip_iso, tip_corners) in self.tip_poses(pose).iter().zip(corners.iter()) {
            for (piece_iso, piece) in pieces {
                if !query::intersection_test(tip_iso, &tip, piece_iso, piece.as_ref())
                    .unwrap_or(true)
                {
                    continue;
                }
                let piece_points = convex_outline(piece_iso, piece);
                let mut clipped = Vec::new();
                convex_polygons_intersection_points(tip_corners, &piece_points, &mut clipped);
                area += polygon_area(&clipped);
            }
        }
        area
    }
}

fn convex_outline(iso: &Isometry, shape: &SharedShape) -> Vec<Point> {
    if let Some(t) = shape.as_triangle() {
        return vec![iso * t.a, iso * t.b, iso * t.c];
    }
    if let Some(c) = shape.as_convex_polygon() {
        return c.points().iter().map(|p| iso * p).collect();
    }
    // Pieces come from `Polygon::convex_pieces`: triangles and convex
    // polygons only.
    unreachable!("unexpected piece shape {:?}", shape.shape_type())
}

fn polygon_area(points: &[Point]) -> Real {
    let n = points.len();
    if n < 3 {
        return 0.0;
    }
    let twice: Real = (0..n)
        .map(|i| {
            let (a, b) = (points[i], points[(i + 1) % n]);
            a.x * b.y - a.y * b.x
        })
        .sum();
    twice.abs() / 2.0
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Polygon, ShapeLimits};

    fn rect(w: Real, h: Real) -> Polygon {
        let pts = vec![
            Point::new(-w / 2.0, -h / 2.0),
            Point::new(w / 2.0, -h / 2.0),
            Point::new(w / 2.0, h / 2.0),
            Point::new(-w / 2.0, h / 2.0),
        ];
        Polygon::new(pts, &ShapeLimits::default()).unwrap()
    }

    #[test]
    fn open_tips_around_a_narrow_part_do_not_overlap_it() {
        let g = GripperGeometry::default();
        let part = rect(0.03, 0.06).convex_pieces();
        let pose = GripperPose2 {
            centre: Point::origin(),
            theta_rad: 0.0,
            b_m: 0.05,
        };
        assert_eq!(g.overlap_tips_polygon(&part, &pose), 0.0);
    }

    #[test]
    fn tips_closer_than_the_part_overlap_by_the_exact_area() {
        let g = GripperGeometry::default();
        let part = rect(0.03, 0.06).convex_pieces();
        // b = 2 cm: each tip reaches 5 mm into the part over its 2 cm width.
        let pose = GripperPose2 {
            centre: Point::origin(),
            theta_rad: 0.0,
            b_m: 0.02,
        };
        let area = g.overlap_tips_polygon(&part, &pose);
        assert!((area - 2.0 * 0.005 * 0.02).abs() < 1e-8, "{area}");
    }
}
