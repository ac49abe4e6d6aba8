use parry2d::shape::{Cuboid, SharedShape};

use crate::math::{Isometry, Point, Real, Vector, bounds, unit};

/// Overlap areas up to this count as touching, not as a collision, m^2
/// (0.001 mm^2: a 2 cm tip face 0.05 um into the part). An opening found
/// exactly and then moved by a clearance in f32 leaves ~1e-10 m^2.
pub const TOUCH_M2: Real = 1e-9;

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

/// The wire's tips (which ride with every part) as the geometry's.
impl From<graspline_proto::TipGeometry> for GripperGeometry {
    fn from(t: graspline_proto::TipGeometry) -> Self {
        Self {
            tip_depth_m: t.tip_depth_m,
            tip_width_m: t.tip_width_m,
            b_max_m: t.b_max_m,
        }
    }
}

/// The geometry as the wire carries it.
impl From<GripperGeometry> for graspline_proto::TipGeometry {
    fn from(g: GripperGeometry) -> Self {
        Self {
            tip_depth_m: g.tip_depth_m,
            tip_width_m: g.tip_width_m,
            b_max_m: g.b_max_m,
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
        // Clipping every piece is exact and cheap (four half-planes); parry's
        // GJK intersection test as a pre-filter missed penetrations of a few
        // tens of micrometres, so only a bounding-box test is used.
        let mut area = 0.0;
        for tip_corners in self.tip_corners(pose).iter() {
            let (tlo, thi) = bounds(tip_corners);
            for (piece_iso, piece) in pieces {
                let piece_points = convex_outline(piece_iso, piece);
                let (plo, phi) = bounds(&piece_points);
                if plo.x > thi.x || plo.y > thi.y || phi.x < tlo.x || phi.y < tlo.y {
                    continue;
                }
                area += polygon_area(&clip_convex(&piece_points, tip_corners));
            }
        }
        area
    }
}

impl GripperGeometry {
    /// The farthest inner-face distance from the centre of a square window
    /// (half side `half_m`, axis-aligned) at which a tip pointing along
    /// `theta` lies wholly inside it (negative: nowhere). A search that
    /// sees only a patch of the part cannot clear a tip beyond the patch.
    pub fn reach_in_window(&self, theta: Real, half_m: Real) -> Real {
        let (c, s) = (theta.cos().abs(), theta.sin().abs());
        let hw = self.tip_width_m / 2.0;
        // The outer corners (r + d) u +- hw n, in each image axis.
        let axis = |along: Real, across: Real| {
            if along < 1e-6 {
                Real::INFINITY
            } else {
                (half_m - hw * across) / along
            }
        };
        axis(c, s).min(axis(s, c)) - self.tip_depth_m
    }
}

impl GripperGeometry {
    /// The guard of these tips at `clearance_m`: each tip grown by the
    /// clearance on every side (deeper by 2C along the closing axis, wider
    /// by 2C across it), with b_max less 2C so that the real tips still
    /// open no wider than b_max. A guard at opening b - 2C stands where
    /// the real tips at b stand, so anything outside both guards is at
    /// least C from both tips in every direction (C across a face, C * 2^0.5
    /// at a corner: a square corner keeps more than a round one would,
    /// never less). Every clearance test is the zero-clearance test of the
    /// guard ([`Self::guard_pose`]).
    pub fn guarded(&self, clearance_m: Real) -> Self {
        let c = clearance_m.max(0.0);
        Self {
            tip_depth_m: self.tip_depth_m + 2.0 * c,
            tip_width_m: self.tip_width_m + 2.0 * c,
            b_max_m: self.b_max_m - 2.0 * c,
        }
    }

    /// The pose of the [`Self::guarded`] tips that stand where these tips
    /// at `pose` stand.
    pub fn guard_pose(pose: &GripperPose2, clearance_m: Real) -> GripperPose2 {
        GripperPose2 {
            b_m: pose.b_m - 2.0 * clearance_m.max(0.0),
            ..*pose
        }
    }

    /// Area (m^2) where the tips at `pose`, grown by `clearance_m` on every
    /// side, overlap the part: 0 means the tips can be lowered there and
    /// keep the clearance.
    pub fn overlap_with_clearance(
        &self,
        pieces: &[(Isometry, SharedShape)],
        pose: &GripperPose2,
        clearance_m: Real,
    ) -> Real {
        self.guarded(clearance_m)
            .overlap_tips_polygon(pieces, &Self::guard_pose(pose, clearance_m))
    }

    /// [`Self::smallest_free_opening_from`] of tips that keep `clearance_m`
    /// from the part: the opening of the real tips (at least 2C, their
    /// guards' inner faces then meeting).
    pub fn smallest_free_opening_with_clearance(
        &self,
        pieces: &[(Isometry, SharedShape)],
        centre: Point,
        theta_rad: Real,
        from_b_m: Real,
        clearance_m: Real,
    ) -> Option<Real> {
        let c = clearance_m.max(0.0);
        self.guarded(c)
            .smallest_free_opening_from(pieces, centre, theta_rad, from_b_m - 2.0 * c)
            .map(|b| b + 2.0 * c)
    }

    /// The distance the tips at `pose` keep from the part, m (0 when they
    /// touch or overlap it): the clearance a pose actually has, the
    /// evidence beside the clearance asked for.
    pub fn clearance_kept(&self, pieces: &[(Isometry, SharedShape)], pose: &GripperPose2) -> Real {
        let tip = self.tip_cuboid();
        let mut least = Real::INFINITY;
        for tip_pose in self.tip_poses(pose) {
            for (piece_pose, piece) in pieces {
                let d = parry2d::query::distance(&tip_pose, &tip, piece_pose, piece.as_ref())
                    .unwrap_or(0.0);
                least = least.min(d);
            }
        }
        least.max(0.0)
    }

    /// The smallest opening b in [0, b_max] at which the open tips around
    /// `centre`, closing along `theta_rad`, clear the part (given as its
    /// convex pieces), or `None` if none does. Exact over continuous b:
    /// each piece is clipped to the strip the tips sweep (|y| <= width/2 in
    /// the gripper frame); the tips clear it unless their x-ranges overlap
    /// a clipped piece's, which forbids an open interval of half-openings.
    /// Touching (zero overlap area) counts as clear, as in
    /// [`GripperGeometry::overlap_tips_polygon`].
    pub fn smallest_free_opening(
        &self,
        pieces: &[(Isometry, SharedShape)],
        centre: Point,
        theta_rad: Real,
    ) -> Option<Real> {
        self.smallest_free_opening_from(pieces, centre, theta_rad, 0.0)
    }

    /// The same, among openings of at least `from_b_m` (a gripper
    /// translated by t must open at least 2 |t| to keep its grasp point
    /// between the tips).
    pub fn smallest_free_opening_from(
        &self,
        pieces: &[(Isometry, SharedShape)],
        centre: Point,
        theta_rad: Real,
        from_b_m: Real,
    ) -> Option<Real> {
        let to_gripper = Isometry::new(centre.coords, theta_rad).inverse();
        let (d, hw) = (self.tip_depth_m, self.tip_width_m / 2.0);
        let strip = [
            Point::new(-1.0, -hw),
            Point::new(1.0, -hw),
            Point::new(1.0, hw),
            Point::new(-1.0, hw),
        ];
        // Forbidden open intervals of s = b / 2.
        let mut forbidden: Vec<(Real, Real)> = Vec::new();
        for (iso, piece) in pieces {
            let outline: Vec<Point> = convex_outline(iso, piece)
                .iter()
                .map(|p| to_gripper * p)
                .collect();
            let clipped = clip_convex(&outline, &strip);
            if polygon_area(&clipped) <= 0.0 {
                continue;
            }
            let (lo, hi) = clipped
                .iter()
                .fold((Real::INFINITY, Real::NEG_INFINITY), |(lo, hi), p| {
                    (lo.min(p.x), hi.max(p.x))
                });
            // Right tip [s, s + d] overlaps (lo, hi) iff s in (lo - d, hi);
            // left tip [-s - d, -s] iff s in (-hi - d, -lo).
            forbidden.push((lo - d, hi));
            forbidden.push((-hi - d, -lo));
        }
        forbidden.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut s: Real = from_b_m.max(0.0) / 2.0;
        for (a, b) in forbidden {
            if a < s && s < b {
                s = b;
            }
        }
        let b = 2.0 * s;
        (b <= self.b_max_m + 1e-7).then_some(b)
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

/// Sutherland-Hodgman: `subject` clipped by the convex, counter-clockwise
/// `clip`. Ours rather than parry's `convex_polygons_intersection_points`,
/// which returned a degenerate two-point result for a tip corner 0.3 mm
/// inside an L bracket (see the scan test below) and so hid a collision.
fn clip_convex(subject: &[Point], clip: &[Point]) -> Vec<Point> {
    let mut out = subject.to_vec();
    for i in 0..clip.len() {
        if out.is_empty() {
            break;
        }
        let (a, b) = (clip[i], clip[(i + 1) % clip.len()]);
        let edge = b - a;
        let side = |p: &Point| edge.x * (p.y - a.y) - edge.y * (p.x - a.x);
        let input = std::mem::take(&mut out);
        for j in 0..input.len() {
            let (p, q) = (input[j], input[(j + 1) % input.len()]);
            let (sp, sq) = (side(&p), side(&q));
            if sp >= 0.0 {
                out.push(p);
            }
            if (sp >= 0.0) != (sq >= 0.0) {
                out.push(p + (q - p) * (sp / (sp - sq)));
            }
        }
    }
    out
}

fn polygon_area(points: &[Point]) -> Real {
    crate::math::signed_area(points).abs()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_tip_reaches_as_far_as_its_outer_corners_stay_in_the_window() {
        let g = GripperGeometry::default();
        // Along an axis: the outer face at the window's edge.
        assert!((g.reach_in_window(0.0, 0.05) - 0.04).abs() < 1e-6);
        assert!((g.reach_in_window(std::f32::consts::FRAC_PI_2, 0.05) - 0.04).abs() < 1e-6);
        // At 45 degrees the far corner touches the edge.
        let r = g.reach_in_window(std::f32::consts::FRAC_PI_4, 0.05);
        let corner = (r + g.tip_depth_m) * std::f32::consts::FRAC_1_SQRT_2
            + g.tip_width_m / 2.0 * std::f32::consts::FRAC_1_SQRT_2;
        assert!((corner - 0.05).abs() < 1e-6, "{corner}");
        assert!(g.reach_in_window(0.3, 0.005) < 0.0);
    }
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
    fn the_smallest_free_opening_is_the_part_width_across_the_axis() {
        let g = GripperGeometry::default();
        let part = rect(0.03, 0.06).convex_pieces();
        let b = g
            .smallest_free_opening(&part, Point::origin(), 0.0)
            .unwrap();
        assert!((b - 0.03).abs() < 1e-6, "{b}");
        // Across the long side the part is 6 cm: still under b_max.
        let b = g
            .smallest_free_opening(&part, Point::origin(), std::f32::consts::FRAC_PI_2)
            .unwrap();
        assert!((b - 0.06).abs() < 1e-6, "{b}");
        // Off-centre by 1 cm along the axis: the far edge sets it.
        let b = g
            .smallest_free_opening(&part, Point::new(0.01, 0.0), 0.0)
            .unwrap();
        assert!((b - 0.05).abs() < 1e-6, "{b}");
        assert_eq!(
            g.smallest_free_opening(&rect(0.09, 0.09).convex_pieces(), Point::origin(), 0.3),
            None
        );
    }

    #[test]
    fn the_smallest_free_opening_agrees_with_a_fine_scan_of_the_overlap() {
        let g = GripperGeometry::default();
        let l = Polygon::new(
            vec![
                Point::new(0.0, 0.0),
                Point::new(0.06, 0.0),
                Point::new(0.06, 0.02),
                Point::new(0.02, 0.02),
                Point::new(0.02, 0.06),
                Point::new(0.0, 0.06),
            ],
            &ShapeLimits::default(),
        )
        .unwrap()
        .convex_pieces();
        for k in 0..40 {
            let theta = k as Real * 0.0785;
            let centre = Point::new(0.01 + 0.0007 * k as Real, 0.012);
            let exact = g.smallest_free_opening(&l, centre, theta);
            let scan = (0..=800).map(|i| i as Real * 0.0001).find(|&b| {
                g.overlap_tips_polygon(
                    &l,
                    &GripperPose2 {
                        centre,
                        theta_rad: theta,
                        b_m: b,
                    },
                ) == 0.0
            });
            match (exact, scan) {
                // f32 loses overlaps of a few micrometres; 50 um is far
                // below a 2 mm pixel.
                (Some(e), Some(s)) => assert!(
                    s >= e - 5e-5 && s - e <= 1.5e-4,
                    "theta {theta}: exact {e}, scan {s}"
                ),
                (None, None) => {}
                other => panic!("theta {theta}: {other:?}"),
            }
        }
    }

    #[test]
    fn clearance_widens_the_opening_by_twice_itself_at_an_edge_across_the_axis() {
        let g = GripperGeometry::default();
        let part = rect(0.03, 0.06).convex_pieces();
        for c in [0.0, 0.001, 0.002, 0.005] {
            let b = g
                .smallest_free_opening_with_clearance(&part, Point::origin(), 0.0, 0.0, c)
                .unwrap();
            assert!((b - (0.03 + 2.0 * c)).abs() < 1e-6, "clearance {c}: b {b}");
            let pose = GripperPose2 {
                centre: Point::origin(),
                theta_rad: 0.0,
                b_m: b,
            };
            let kept = g.clearance_kept(&part, &pose);
            assert!((kept - c).abs() < 1e-5, "clearance {c}: kept {kept}");
            assert!(g.overlap_with_clearance(&part, &pose, c) <= TOUCH_M2);
            // A hair narrower breaks the clearance.
            let tight = GripperPose2 {
                b_m: b - 2e-4,
                ..pose
            };
            if c > 0.0 {
                assert!(g.overlap_with_clearance(&part, &tight, c) > TOUCH_M2);
            }
        }
        // Wider than b_max with the clearance: refused.
        let wide = rect(0.078, 0.09).convex_pieces();
        assert!(
            g.smallest_free_opening(&wide, Point::origin(), 0.0)
                .is_some()
        );
        assert_eq!(
            g.smallest_free_opening_with_clearance(&wide, Point::origin(), 0.0, 0.0, 0.002),
            None
        );
    }

    #[test]
    fn a_tilted_tip_beside_a_part_corner_keeps_the_clearance() {
        // A tip corner passing a part corner sideways: widening b alone
        // would leave it touching; the guard keeps C in every direction.
        let g = GripperGeometry::default();
        let part = rect(0.03, 0.03).convex_pieces();
        let c = 0.002;
        for k in 0..24 {
            let theta = 0.1 + k as Real * 0.06;
            // Centres near a corner, so the tips' sides pass it.
            let centre = Point::new(0.012 - 0.0004 * k as Real, 0.009 + 0.0003 * k as Real);
            let Some(b) = g.smallest_free_opening_with_clearance(&part, centre, theta, 0.0, c)
            else {
                continue;
            };
            let pose = GripperPose2 {
                centre,
                theta_rad: theta,
                b_m: b,
            };
            let kept = g.clearance_kept(&part, &pose);
            assert!(kept >= c - 2e-5, "theta {theta}: kept {kept}");
            // Without the clearance the same search touches the part.
            let b0 = g.smallest_free_opening(&part, centre, theta).unwrap();
            let touching = GripperPose2 { b_m: b0, ..pose };
            assert!(g.clearance_kept(&part, &touching) < 1e-5);
        }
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
