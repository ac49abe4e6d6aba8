//! The exact twin of the Lowering Model: the same decision (the smallest
//! opening whose tips touch no object pixel of the patch, over angle and
//! translation) straight from geometry, with no ELM and no evolution.
//!
//! A tip covers a pixel when the pixel's centre lies inside it (as in
//! [`crate::tip_image::render_tips`]). In the gripper frame (x along the
//! closing axis, centre shifted by t) an object pixel at (x, y) with
//! |y| <= width/2 is covered by the right tip for half-openings s in
//! [x - d, x] and by the left one for s in [-x - d, -x]; the answer is the
//! smallest s >= |t| (the candidate between the tips, as in the search)
//! outside all those intervals, exact for every grid angle and shift, in
//! O(object pixels) each.

use graspline_geometry::GripperGeometry;
use graspline_geometry::math::Real;
use graspline_proto::BinaryMask;

/// The angle and translation grid searched.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SearchGrid {
    /// Angle step over [0, pi), rad (default 1 degree; rounded so that a
    /// whole number of steps spans pi).
    pub theta_step_rad: Real,
    /// Translation step over [-t_max, t_max] of the grid search, m
    /// (default 2.5 mm; the twin's `decide` is continuous in t).
    pub t_step_m: Real,
    /// Largest |t|, m (default 0.02).
    pub t_max_m: Real,
}

impl Default for SearchGrid {
    fn default() -> Self {
        Self {
            theta_step_rad: 1f32.to_radians(),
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

/// Half the side of the square a patch shows, m, from its centre pixel's
/// centre (where the candidate is) to its edge.
pub fn half_window_m(patch: &BinaryMask, m_per_px: Real) -> Real {
    // The centre pixel is (n / 2); its far side is the nearer edge.
    let n = patch.width().min(patch.height());
    ((n - n / 2) as Real - 0.5) * m_per_px
}

/// Smallest half-opening s >= `from` outside the closed intervals
/// [r - d, r] for every reach r in `reaches` (ascending); gives up with
/// some value above `limit` once the answer cannot be at or below it.
fn first_free(reaches: impl Iterator<Item = Real>, d: Real, from: Real, limit: Real) -> Real {
    let mut s: Real = from;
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

/// A bound on every point's position along any axis (|x| + |y| is at
/// least its distance from the centre).
fn extent(points: &[(Real, Real)]) -> Real {
    points
        .iter()
        .fold(0.0, |r, &(x, y)| r.max(x.abs() + y.abs()))
}

/// Clusters of the strip's object pixels along the closing axis: (first,
/// last) position of each maximal run whose neighbours are at most d
/// apart, ascending. Pixels go into bins of d/2 (tracking each bin's least
/// and greatest position), so no sort: two pixels in one bin or in
/// neighbouring bins are within d and always share a run; only across an
/// empty bin can a run end.
/// `extent` bounds every point's position along any axis (see
/// [`extent`]).
fn runs(
    (points, extent): (&[(Real, Real)], Real),
    (c, s): (Real, Real),
    hw: Real,
    d: Real,
    bins: &mut Vec<(Real, Real)>,
    out: &mut Vec<(Real, Real)>,
) {
    let w = d / 2.0;
    // Bins cover every pixel's position along the axis, so that no two
    // runs share a bin.
    let reach = extent + w;
    let n = (2.0 * reach / w).ceil() as usize + 1;
    bins.clear();
    bins.resize(n, (Real::INFINITY, Real::NEG_INFINITY));
    for &(x, y) in points {
        if (-s * x + c * y).abs() <= hw {
            let along = c * x + s * y;
            let k = (((along + reach) / w).max(0.0) as usize).min(n - 1);
            let bin = &mut bins[k];
            bin.0 = bin.0.min(along);
            bin.1 = bin.1.max(along);
        }
    }
    out.clear();
    for &(lo, hi) in bins.iter().filter(|b| b.0 <= b.1) {
        match out.last_mut() {
            // The next pixel's interval [x - d, x] starts within this run's.
            Some(run) if lo - d <= run.1 + 1e-6 => run.1 = run.1.max(hi),
            _ => out.push((lo, hi)),
        }
    }
}

/// Free gaps of u >= 0 outside the closed intervals [lo - d, hi] of
/// `runs` (ascending): (start, end), the start itself free.
fn gaps(runs: impl Iterator<Item = (Real, Real)>, d: Real, out: &mut Vec<(Real, Real)>) {
    out.clear();
    let mut free_from: Real = 0.0;
    for (lo, hi) in runs {
        if hi < free_from {
            continue;
        }
        if lo - d > free_from {
            out.push((free_from, lo - d));
        }
        // Just past this run (pixel centres on a tip's edge count as
        // covered).
        free_from = free_from.max(hi + 1e-6);
    }
    out.push((free_from, Real::INFINITY));
}

/// The smallest u + w with u in a gap of `right`, w in a gap of `left`
/// and |u - w| <= 2 t_max: (u, w).
fn lowest_pair(right: &[(Real, Real)], left: &[(Real, Real)], t2: Real) -> Option<(Real, Real)> {
    let mut best: Option<(Real, Real)> = None;
    for &(a1, a2) in right {
        if best.is_some_and(|(u, w)| a1 >= u + w) {
            break;
        }
        for &(c1, c2) in left {
            if best.is_some_and(|(u, w)| a1 + c1 >= u + w) {
                break;
            }
            let pair = if (a1 - c1).abs() <= t2 {
                Some((a1, c1))
            } else if a1 > c1 {
                // w must come up to within 2 t_max of u.
                (a1 - t2 < c2).then_some((a1, a1 - t2))
            } else {
                (c1 - t2 < a2).then_some((c1 - t2, c1))
            };
            if let Some((u, w)) = pair
                && best.is_none_or(|(bu, bw)| u + w < bu + bw)
            {
                best = Some((u, w));
            }
        }
    }
    best
}

/// The exact twin, the Lowering stage's fast path: at every grid angle
/// the smallest collision-free opening over every b and every t in
/// [-t_max, t_max] (continuous, not a grid) with |t| <= b / 2. In the
/// tips' own coordinates u = s + t (right inner face) and w = s - t (left)
/// each object pixel forbids one interval of u or of w; the answer is the
/// lowest u + w over pairs of free gaps, |u - w| <= 2 t_max.
///
/// The tips keep `clearance_m` from every object pixel centre: the search
/// runs with their guards ([`GripperGeometry::guarded`]: grown by the
/// clearance on every side) and the opening reported is the real tips',
/// 2C wider than the guards'.
pub fn decide(
    patch: &BinaryMask,
    m_per_px: Real,
    geometry: &GripperGeometry,
    grid: &SearchGrid,
    clearance_m: Real,
) -> LoweringDecision {
    let c = clearance_m.max(0.0);
    let mut decision = decide_guarded(patch, m_per_px, &geometry.guarded(c), grid);
    if let Some((b, _, _)) = &mut decision.pose {
        *b += 2.0 * c;
    }
    decision
}

/// [`decide`] at no clearance, on the tips of `geometry` as they are.
fn decide_guarded(
    patch: &BinaryMask,
    m_per_px: Real,
    geometry: &GripperGeometry,
    grid: &SearchGrid,
) -> LoweringDecision {
    let points = object_points(patch, m_per_px);
    let window = half_window_m(patch, m_per_px);
    let (d, hw) = (geometry.tip_depth_m, geometry.tip_width_m / 2.0);
    let s_max = geometry.b_max_m / 2.0;
    let angles = (std::f32::consts::PI / grid.theta_step_rad)
        .round()
        .max(1.0) as usize;
    let mut best: Option<(Real, Real, Real)> = None;
    let (mut bins, mut clusters) = (Vec::new(), Vec::new());
    let (mut right, mut left) = (Vec::new(), Vec::new());
    let extent = extent(&points);
    for i in 0..angles {
        let theta = i as Real * grid.theta_step_rad;
        runs(
            (&points, extent),
            (theta.cos(), theta.sin()),
            hw,
            d,
            &mut bins,
            &mut clusters,
        );
        gaps(clusters.iter().copied(), d, &mut right);
        // The left tip sees the same runs mirrored.
        gaps(
            clusters.iter().rev().map(|&(lo, hi)| (-hi, -lo)),
            d,
            &mut left,
        );
        // Beyond the patch nothing is known: a tip must stay in it.
        let reach = geometry.reach_in_window(theta, window);
        for g in [&mut right, &mut left] {
            g.retain(|&(lo, _)| lo <= reach);
            for (_, hi) in g.iter_mut() {
                *hi = hi.min(reach);
            }
        }
        if let Some((u, w)) = lowest_pair(&right, &left, 2.0 * grid.t_max_m) {
            let b = u + w;
            if b <= 2.0 * s_max && best.is_none_or(|(bb, _, _)| b < bb) {
                best = Some((b, theta, (u - w) / 2.0));
            }
        }
    }
    if best.is_some() {
        return LoweringDecision {
            pose: best,
            min_collision_px: 0,
        };
    }
    // No free pose: the evidence (fewest pixels under the widest-open
    // tips) from a grid search at no finer than 5 degrees.
    let coarse = SearchGrid {
        theta_step_rad: grid.theta_step_rad.max(5f32.to_radians()),
        ..*grid
    };
    grid_guarded(patch, m_per_px, geometry, &coarse, 0.0)
}

/// The smallest opening of at least `from_b_m` at angle `theta` and shift
/// `t` whose tips keep `clearance_m` from every object pixel centre and
/// stay in the patch (None: none within b_max). What the learned stage
/// opens a pose to when its ELM's tips, a pixel off at an edge, came
/// nearer than the clearance.
pub fn opening_at(
    patch: &BinaryMask,
    m_per_px: Real,
    geometry: &GripperGeometry,
    clearance_m: Real,
    (theta, t): (Real, Real),
    from_b_m: Real,
) -> Option<Real> {
    let c = clearance_m.max(0.0);
    let guard = geometry.guarded(c);
    let (d, hw) = (guard.tip_depth_m, guard.tip_width_m / 2.0);
    let (cos, sin) = (theta.cos(), theta.sin());
    let mut xs: Vec<Real> = object_points(patch, m_per_px)
        .into_iter()
        .filter(|&(x, y)| (-sin * x + cos * y).abs() <= hw)
        .map(|(x, y)| cos * x + sin * y)
        .collect();
    xs.sort_by(Real::total_cmp);
    let split = xs.partition_point(|&x| x < t);
    let right = xs[split..].iter().map(|&x| x - t);
    let left = xs[..split].iter().rev().map(|&x| t - x);
    let limit = (guard.b_max_m / 2.0)
        .min(guard.reach_in_window(theta, half_window_m(patch, m_per_px)) - t.abs());
    let from = ((from_b_m - 2.0 * c) / 2.0).max(t.abs() - c).max(0.0);
    let half = first_free(merge(right, left), d, from, limit);
    (half <= limit).then_some(2.0 * half + 2.0 * c)
}

/// Grid search: every grid angle and every grid shift t, with the exact
/// smallest opening at each (the ground truth, on a fine grid), the tips
/// keeping `clearance_m` from every object pixel centre as in [`decide`].
pub fn decide_on_grid(
    patch: &BinaryMask,
    m_per_px: Real,
    geometry: &GripperGeometry,
    grid: &SearchGrid,
    clearance_m: Real,
) -> LoweringDecision {
    let c = clearance_m.max(0.0);
    let mut decision = grid_guarded(patch, m_per_px, &geometry.guarded(c), grid, c);
    if let Some((b, _, _)) = &mut decision.pose {
        *b += 2.0 * c;
    }
    decision
}

/// [`decide_on_grid`] on guards already grown by `clearance_m` (which
/// only moves where the candidate must lie: between the real tips).
fn grid_guarded(
    patch: &BinaryMask,
    m_per_px: Real,
    geometry: &GripperGeometry,
    grid: &SearchGrid,
    clearance_m: Real,
) -> LoweringDecision {
    let points = object_points(patch, m_per_px);
    let window = half_window_m(patch, m_per_px);
    // What an open tip beyond the patch counts: all its pixels (nothing
    // is known there).
    let unseen_px =
        (geometry.tip_depth_m * geometry.tip_width_m / (m_per_px * m_per_px)).ceil() as u32;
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
        let reach = geometry.reach_in_window(theta, window);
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
            // The tips stay in the patch: s + |t| within reach.
            let in_view = reach - t.abs();
            let unseen = if s_max > in_view { 2 * unseen_px } else { 0 };
            let covered_at_max = merge(right.clone(), left.clone())
                .filter(|r| (s_max..=s_max + d).contains(r))
                .count() as u32
                + unseen;
            min_collision = min_collision.min(covered_at_max);
            // Poses that cannot beat the best so far stop early.
            let limit = best.map_or(s_max, |(b, _, _)| b / 2.0).min(in_view);
            // The candidate stays between the real tips: s + C >= |t|.
            let from = (t.abs() - clearance_m).max(0.0);
            let half = first_free(merge(right, left), d, from, limit);
            if half <= s_max.min(in_view) && best.is_none_or(|(b, _, _)| 2.0 * half < b) {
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
        (0..=800)
            .map(|i| i as Real * 0.0001)
            .filter(|&b| b >= 2.0 * t.abs())
            .find(|&b| {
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
            0.0,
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
            0.0,
        );
        assert_eq!(d.pose, None);
        assert!(d.min_collision_px > 0);
    }

    #[test]
    fn the_grid_search_agrees_with_a_scan_of_rendered_tips() {
        // An L-shaped patch, theta = 0 and a 4 mm shift (whole pixels, so
        // the brute force can shift the patch exactly).
        let l = l_patch();
        let grid = SearchGrid {
            theta_step_rad: 10.0,
            t_step_m: 0.004,
            t_max_m: 0.004,
        };
        let exact = decide_on_grid(&l, 0.002, &GripperGeometry::default(), &grid, 0.0)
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

    fn l_patch() -> BinaryMask {
        BinaryMask::from_fn(51, 51, |u, v| {
            (10..40).contains(&u) && (20..30).contains(&v)
                || (10..20).contains(&u) && (20..45).contains(&v)
        })
        .unwrap()
    }

    /// Whether the open tips at (b, theta, t) cover an object pixel centre.
    fn collides(patch: &BinaryMask, b: Real, theta: Real, t: Real) -> bool {
        let g = GripperGeometry::default();
        let (c, s) = (theta.cos(), theta.sin());
        object_points(patch, 0.002).iter().any(|&(x, y)| {
            let (along, across) = (c * x + s * y - t, -s * x + c * y);
            across.abs() <= g.tip_width_m / 2.0
                && (along.abs() - b / 2.0 - g.tip_depth_m / 2.0).abs() <= g.tip_depth_m / 2.0
        })
    }

    #[test]
    fn the_twin_is_exact_in_t_against_a_fine_scan() {
        let l = l_patch();
        let grid = SearchGrid {
            theta_step_rad: 10.0,
            t_step_m: 1.0,
            t_max_m: 0.004,
        };
        let (b, theta, t) = decide(&l, 0.002, &GripperGeometry::default(), &grid, 0.0)
            .pose
            .unwrap();
        assert_eq!(theta, 0.0);
        assert!(t.abs() <= 0.004 && t.abs() <= b / 2.0, "{t}");
        assert!(!collides(&l, b, 0.0, t), "the twin's pose is free");
        // No free pose on a 0.1 mm scan of (b, t) is narrower.
        let scanned = (0..=800)
            .map(|i| i as Real * 0.0001)
            .find(|&bb| {
                (-40..=40).any(|k| {
                    let tt = k as Real * 0.0001;
                    tt.abs() <= bb / 2.0 && !collides(&l, bb, 0.0, tt)
                })
            })
            .unwrap();
        assert!(b <= scanned + 1e-5, "twin {b} vs scan {scanned}");
        assert!(b >= scanned - 2e-4, "twin {b} vs scan {scanned}");
    }
}
