//! The image after closing, from the numbers the network predicts.

use graspline_camera::GripperView;
use graspline_geometry::GripperGeometry;
use graspline_geometry::math::Real;

/// What closing did, in the gripper frame.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ClosingOutcome {
    /// The tips stopped on the part (did not close on nothing).
    pub closed: bool,
    /// Probability of `closed`.
    pub p_closed: Real,
    /// Gap between the inner tip faces at the end, m.
    pub width_m: Real,
    /// The part's motion: q -> R(turn) q + shift, about the gripper centre.
    pub shift_m: [Real; 2],
    /// Rotation of that motion, rad.
    pub turn_rad: Real,
}

impl ClosingOutcome {
    /// What the simulator did, from a closing set's `label` (1 = closed)
    /// and `outcome` row (width m, shift x, y m, turn rad).
    pub fn simulated(label: u8, outcome: &[f32]) -> Self {
        Self {
            closed: label == 1,
            p_closed: 1.0,
            width_m: outcome[0],
            shift_m: [outcome[1], outcome[2]],
            turn_rad: outcome[3],
        }
    }
}

/// The 2-channel image after closing (row-major planes: gripper, object):
/// the tips `width_m` apart (closed on each other when pushed out) and the
/// object plane of `before` moved by the outcome's motion (bilinear).
pub fn render(
    before_object: &[u8],
    outcome: &ClosingOutcome,
    view: &GripperView,
    geometry: &GripperGeometry,
    m_per_px: Real,
) -> Vec<u8> {
    let gap = if outcome.closed { outcome.width_m } else { 0.0 };
    let mut out = view.tips_plane(m_per_px, geometry, gap);
    out.extend(moved(before_object, outcome, view, m_per_px));
    out
}

/// The object plane of [`render`] alone: `before_object` moved by the
/// outcome's motion (bilinear).
pub fn moved(
    before_object: &[u8],
    outcome: &ClosingOutcome,
    view: &GripperView,
    m_per_px: Real,
) -> Vec<u8> {
    let side = view.out_px as usize;
    let fov = view.fov_m(m_per_px);
    let step = fov / side as Real;
    let (c, s) = (outcome.turn_rad.cos(), outcome.turn_rad.sin());
    // Where the part is in the before image: a point whose four taps all
    // lie outside it samples 0, so only the rest pay for the bilinear
    // sample (the stage warps every candidate's view several times).
    let Some([(c0, c1), (r0, r1)]) = extent(before_object, side) else {
        return vec![0; side * side];
    };
    let sample = |u: Real, v: Real| -> Real {
        if u <= c0 - 1.0 || u >= c1 + 1.0 || v <= r0 - 1.0 || v >= r1 + 1.0 {
            return 0.0;
        }
        let (u0, v0) = (u.floor(), v.floor());
        let (fu, fv) = (u - u0, v - v0);
        let at = |uu: Real, vv: Real| -> Real {
            if uu < 0.0 || vv < 0.0 || uu >= side as Real || vv >= side as Real {
                0.0
            } else {
                before_object[vv as usize * side + uu as usize] as Real
            }
        };
        at(u0, v0) * (1.0 - fu) * (1.0 - fv)
            + at(u0 + 1.0, v0) * fu * (1.0 - fv)
            + at(u0, v0 + 1.0) * (1.0 - fu) * fv
            + at(u0 + 1.0, v0 + 1.0) * fu * fv
    };
    let mut out = Vec::with_capacity(side * side);
    for oy in 0..side {
        for ox in 0..side {
            let (x, y) = (
                (ox as Real + 0.5) * step - fov / 2.0 - outcome.shift_m[0],
                (oy as Real + 0.5) * step - fov / 2.0 - outcome.shift_m[1],
            );
            // The inverse motion: where this point of the part was, in
            // the before image's pixel coordinates.
            let (bx, by) = (c * x + s * y, -s * x + c * y);
            let (u, v) = ((bx + fov / 2.0) / step - 0.5, (by + fov / 2.0) / step - 0.5);
            out.push(sample(u, v).round().clamp(0.0, 255.0) as u8);
        }
    }
    out
}

/// The columns and rows (first, last) holding a non-zero pixel of a
/// `side`-wide plane; `None` for an empty one.
fn extent(plane: &[u8], side: usize) -> Option<[(Real, Real); 2]> {
    let rows: Vec<usize> = (0..side)
        .filter(|&r| plane[r * side..(r + 1) * side].iter().any(|&v| v != 0))
        .collect();
    let (&r0, &r1) = (rows.first()?, rows.last()?);
    let (mut c0, mut c1) = (side, 0);
    for &r in &rows {
        let row = &plane[r * side..(r + 1) * side];
        if let (Some(a), Some(b)) = (
            row.iter().position(|&v| v != 0),
            row.iter().rposition(|&v| v != 0),
        ) {
            (c0, c1) = (c0.min(a), c1.max(b));
        }
    }
    Some([(c0 as Real, c1 as Real), (r0 as Real, r1 as Real)])
}

/// The gap between the inner tip faces of a gripper plane (the opening
/// the tips were lowered at), from the row through the centre; `None`
/// when no tip shows right of the centre.
pub fn tip_gap(gripper: &[u8], view: &GripperView, m_per_px: Real) -> Option<Real> {
    let side = view.out_px as usize;
    let step = view.fov_m(m_per_px) / side as Real;
    let row = &gripper[side / 2 * side..(side / 2 + 1) * side];
    (side / 2..side)
        .find(|&c| row[c] >= 128)
        .map(|c| 2.0 * (c - side / 2) as Real * step)
}

/// The gap the tips close to on a moved part: its extent along the closing
/// axis within the tips' band (|y| <= tip width / 2) and between the open
/// inner faces `open_gap_m` apart, from an object plane. `None` when no
/// part lies there. The tips stop where the part is, so once the motion is
/// predicted the width follows from it: measured on the closing test
/// split, this halves the width error of a regressed width.
pub fn contact_width(
    object: &[u8],
    open_gap_m: Real,
    view: &GripperView,
    geometry: &GripperGeometry,
    m_per_px: Real,
) -> Option<Real> {
    contact_extent(object, open_gap_m, view, geometry, m_per_px).map(|[lo, hi]| hi - lo)
}

/// Where [`contact_width`]'s extent lies: [lo, hi] along the closing axis,
/// m from the gripper centre.
pub fn contact_extent(
    object: &[u8],
    open_gap_m: Real,
    view: &GripperView,
    geometry: &GripperGeometry,
    m_per_px: Real,
) -> Option<[Real; 2]> {
    let side = view.out_px as usize;
    let fov = view.fov_m(m_per_px);
    let step = fov / side as Real;
    let centre = |k: usize| (k as Real + 0.5) * step - fov / 2.0;
    let (mut lo, mut hi) = (Real::INFINITY, Real::NEG_INFINITY);
    for r in (0..side).filter(|&r| centre(r).abs() <= geometry.tip_width_m / 2.0) {
        for c in (0..side).filter(|&c| centre(c).abs() <= open_gap_m / 2.0) {
            if object[r * side + c] >= 128 {
                lo = lo.min(centre(c) - step / 2.0);
                hi = hi.max(centre(c) + step / 2.0);
            }
        }
    }
    (hi > lo).then_some([lo, hi])
}

/// Intersection over union of two planes thresholded at half coverage.
pub fn iou(a: &[u8], b: &[u8]) -> (u32, u32) {
    a.iter().zip(b).fold((0, 0), |(i, u), (&x, &y)| {
        let (x, y) = (x >= 128, y >= 128);
        (i + (x && y) as u32, u + (x || y) as u32)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn no_motion_reproduces_the_object_and_a_shift_moves_it() {
        let view = GripperView::default();
        let side = view.out_px as usize;
        let object: Vec<u8> = (0..side * side)
            .map(|k| {
                if (20..40).contains(&(k % side)) && (10..50).contains(&(k / side)) {
                    255
                } else {
                    0
                }
            })
            .collect();
        let still = ClosingOutcome {
            closed: true,
            p_closed: 1.0,
            width_m: 0.02,
            shift_m: [0.0, 0.0],
            turn_rad: 0.0,
        };
        let g = GripperGeometry::default();
        let out = render(&object, &still, &view, &g, 0.002);
        assert_eq!(&out[side * side..], &object[..]);
        let step = view.fov_m(0.002) / side as Real;
        let moved = render(
            &object,
            &ClosingOutcome {
                shift_m: [3.0 * step, 0.0],
                ..still
            },
            &view,
            &g,
            0.002,
        );
        let o = &moved[side * side..];
        assert!(o[30 * side + 21] < 128 && o[30 * side + 23] >= 128 && o[30 * side + 42] >= 128);
        assert_eq!(iou(&object, &object), (800, 800));
        // The bar spans columns 20..40 (2.9 cm) and the open tips 5 cm.
        let gap = tip_gap(&view.tips_plane(0.002, &g, 0.05), &view, 0.002).unwrap();
        assert!((gap - 0.05).abs() < 2.0 * step, "{gap}");
        let w = contact_width(&object, gap, &view, &g, 0.002).unwrap();
        assert!((w - 20.0 * step).abs() < 1e-4, "{w}");
        let w = contact_width(o, gap, &view, &g, 0.002).unwrap();
        assert!((w - 20.0 * step).abs() < 1e-4, "{w}");
        assert_eq!(contact_width(&[0; 64 * 64], gap, &view, &g, 0.002), None);
    }
}
