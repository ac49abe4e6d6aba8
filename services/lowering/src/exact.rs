//! The exact twin of the Lowering Model: the same decision (the smallest
//! opening whose tips touch no object pixel of the patch, over angle and
//! translation) straight from geometry, with no ELM and no evolution.
//!
//! A tip covers a pixel when the pixel's centre lies inside it (as in
//! [`crate::tip_image::render_tips`]). In the gripper frame (x along the
//! closing axis, centre shifted by t) an object pixel at (x, y) with
//! |y| <= width/2 is covered by the right tip for half-openings s in
//! [x - d, x] and by the left one for s in [-x - d, -x]; the answer is the
//! smallest s >= 0 outside all those intervals, exact for every grid angle
//! and shift, in O(object pixels) each.

use graspline_geometry::GripperGeometry;
use graspline_geometry::math::Real;
use graspline_proto::BinaryMask;

/// The angle and translation grid searched.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SearchGrid {
    /// Angle step over [0, pi), rad (default 5 degrees, as the simulator's
    /// ground truth; rounded so that a whole number of steps spans pi).
    pub theta_step_rad: Real,
    /// Translation step over [-t_max, t_max], m (default 2.5 mm).
    pub t_step_m: Real,
    /// Largest |t|, m (default 0.02).
    pub t_max_m: Real,
}

impl Default for SearchGrid {
    fn default() -> Self {
        Self {
            theta_step_rad: 5f32.to_radians(),
            t_step_m: 0.0025,
            t_max_m: 0.02,
        }
    }
}

/// What the search decided for one patch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoweringDecision {
    /// The pose with the smallest collision-free opening: (b, theta, t).
    pub pose: Option<(Real, Real, Real)>,
    /// Fewest object pixels the open tips (b = b_max) cover over the grid:
    /// the evidence when no pose is free.
    pub min_collision_px: u32,
}

/// Pixel centres of the object, metres from the patch centre.
fn object_points(patch: &BinaryMask, m_per_px: Real) -> Vec<(Real, Real)> {
    let (cu, cv) = ((patch.width() / 2) as Real, (patch.height() / 2) as Real);
    (0..patch.height())
        .flat_map(|v| (0..patch.width()).map(move |u| (u, v)))
        .filter(|&(u, v)| patch.get(u, v))
        .map(|(u, v)| ((u as Real - cu) * m_per_px, (v as Real - cv) * m_per_px))
        .collect()
}

/// Smallest half-opening s >= 0 outside the closed intervals
/// [r - d, r] for every reach r in `reaches` (ascending); gives up with
/// some value above `limit` once the answer cannot be at or below it.
fn first_free(reaches: impl Iterator<Item = Real>, d: Real, limit: Real) -> Real {
    let mut s: Real = 0.0;
    for r in reaches {
        if s > limit {
            break;
        }
        if r - d > s {
            // Intervals come by ascending start: none further can hold s.
            break;
        }
        if s <= r {
            // Just past the interval: the first half-opening it leaves free.
            s = r + 1e-6;
        }
    }
    s
}

/// Two ascending sequences merged into one.
fn merge(
    mut a: impl Iterator<Item = Real>,
    mut b: impl Iterator<Item = Real>,
) -> impl Iterator<Item = Real> {
    let (mut x, mut y) = (a.next(), b.next());
    std::iter::from_fn(move || match (x, y) {
        (Some(p), Some(q)) if p <= q => {
            x = a.next();
            Some(p)
        }
        (_, Some(q)) => {
            y = b.next();
            Some(q)
        }
        (Some(p), None) => {
            x = a.next();
            Some(p)
        }
        (None, None) => None,
    })
}

/// The exact-twin decision for a patch whose centre pixel is the
/// candidate.
pub fn decide(
    patch: &BinaryMask,
    m_per_px: Real,
    geometry: &GripperGeometry,
    grid: &SearchGrid,
) -> LoweringDecision {
    let points = object_points(patch, m_per_px);
    let (d, hw) = (geometry.tip_depth_m, geometry.tip_width_m / 2.0);
    let s_max = geometry.b_max_m / 2.0;
    let steps = (grid.t_max_m / grid.t_step_m).round() as i32;
    let mut best: Option<(Real, Real, Real)> = None;
    let mut min_collision = u32::MAX;
    let angles = (std::f32::consts::PI / grid.theta_step_rad)
        .round()
        .max(1.0) as usize;
    let mut xs: Vec<Real> = Vec::with_capacity(points.len());
    for i in 0..angles {
        let theta = i as Real * grid.theta_step_rad;
        let (c, s) = (theta.cos(), theta.sin());
        // Object pixels in the strip the tips sweep, by position along the
        // closing axis. Sorted once per angle: every shift t then gives the
        // pixels' reaches |x - t| in order by merging the two sides.
        xs.clear();
        xs.extend(
            points
                .iter()
                .filter(|&&(x, y)| (-s * x + c * y).abs() <= hw)
                .map(|&(x, y)| c * x + s * y),
        );
        xs.sort_by(Real::total_cmp);
        for k in -steps..=steps {
            let t = k as Real * grid.t_step_m;
            let split = xs.partition_point(|&x| x < t);
            let right = xs[split..].iter().map(|&x| x - t);
            let left = xs[..split].iter().rev().map(|&x| t - x);
            let covered_at_max = merge(right.clone(), left.clone())
                .filter(|r| (s_max..=s_max + d).contains(r))
                .count() as u32;
            min_collision = min_collision.min(covered_at_max);
            // Poses that cannot beat the best so far stop early.
            let limit = best.map_or(s_max, |(b, _, _)| b / 2.0);
            let half = first_free(merge(right, left), d, limit);
            if half <= s_max && best.is_none_or(|(b, _, _)| 2.0 * half < b) {
                best = Some((2.0 * half, theta, t));
            }
        }
    }
    LoweringDecision {
        pose: best,
        min_collision_px: if best.is_some() { 0 } else { min_collision },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tip_image::{PatchSpec, render_tips};

    fn rect_patch(w_px: u32, h_px: u32) -> BinaryMask {
        BinaryMask::from_fn(51, 51, |u, v| {
            u.abs_diff(25) * 2 < w_px && v.abs_diff(25) * 2 < h_px
        })
        .unwrap()
    }

    /// Brute force: the first b on a 0.1 mm scan whose rendered tips at the
    /// grid pose cover no object pixel.
    fn scan(patch: &BinaryMask, theta: Real, t: Real) -> Option<Real> {
        let geometry = GripperGeometry::default();
        let spec = PatchSpec::default();
        (0..=800).map(|i| i as Real * 0.0001).find(|&b| {
            // Shift the patch by -t along theta instead of the tips by t.
            let tips = render_tips(&geometry, &spec, b, theta);
            (0..51u32 * 51).all(|i| {
                let (u, v) = (i % 51, i / 51);
                let (x, y) = (
                    (u as Real - 25.0) * 0.002 + t * theta.cos(),
                    (v as Real - 25.0) * 0.002 + t * theta.sin(),
                );
                let (pu, pv) = (
                    (x / 0.002 + 25.0).round() as i64,
                    (y / 0.002 + 25.0).round() as i64,
                );
                !tips[i as usize] || pu < 0 || pv < 0 || !patch.get(pu as u32, pv as u32)
            })
        })
    }

    #[test]
    fn a_15_px_wide_part_needs_an_opening_just_over_its_width() {
        // 15 px = 3 cm across x, 31 px tall: at theta = 0 the outermost
        // pixel centres sit at +-14 mm, so b just over 2.8 cm clears them.
        let d = decide(
            &rect_patch(15, 31),
            0.002,
            &GripperGeometry::default(),
            &SearchGrid::default(),
        );
        let (b, theta, _) = d.pose.unwrap();
        assert!((0.028..0.0285).contains(&b), "{b}");
        assert!(theta.abs() < 1e-6, "{theta}");
    }

    #[test]
    fn a_part_filling_the_patch_has_no_free_pose_and_says_how_much_it_collides() {
        let d = decide(
            &rect_patch(51, 51),
            0.002,
            &GripperGeometry::default(),
            &SearchGrid::default(),
        );
        assert_eq!(d.pose, None);
        assert!(d.min_collision_px > 0);
    }

    #[test]
    fn the_exact_opening_agrees_with_a_scan_of_rendered_tips() {
        // An L-shaped patch, theta = 0 and a 4 mm shift (whole pixels, so
        // the brute force can shift the patch exactly).
        let l = BinaryMask::from_fn(51, 51, |u, v| {
            (10..40).contains(&u) && (20..30).contains(&v)
                || (10..20).contains(&u) && (20..45).contains(&v)
        })
        .unwrap();
        let grid = SearchGrid {
            theta_step_rad: 10.0,
            t_step_m: 0.004,
            t_max_m: 0.004,
        };
        let exact = decide(&l, 0.002, &GripperGeometry::default(), &grid)
            .pose
            .unwrap();
        let brute = [-0.004, 0.0, 0.004].map(|t| (scan(&l, 0.0, t), t));
        let (b, t) = brute
            .iter()
            .filter_map(|&(b, t)| b.map(|b| (b, t)))
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .unwrap();
        assert!(
            (exact.0 - b).abs() <= 1.1e-4,
            "exact {exact:?} vs scan b {b} at t {t}"
        );
    }
}
