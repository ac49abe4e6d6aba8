//! The tips' clearance on a mask: every implementation keeps it by
//! searching with the tips grown by it on every side (their guard,
//! [`GripperGeometry::guarded`]): the twin and the grid search on the
//! guards' exact rectangles, the learned model on its guard ELM's images
//! ([`crate::elm::Elm::for_guard`]), each reporting the real tips'
//! opening, 2C wider. Here: what a pose actually kept, for the evidence.

use graspline_geometry::GripperGeometry;
use graspline_geometry::math::Real;
use graspline_proto::BinaryMask;

/// The distance the tips of `geometry` at opening `b_m`, angle `theta_rad`
/// and shift `t_m` about the patch centre keep from the nearest object
/// pixel centre of `patch`, m (0 when a tip covers one): the clearance a
/// pose actually kept, for the evidence.
pub fn kept_on_patch(
    patch: &BinaryMask,
    m_per_px: Real,
    geometry: &GripperGeometry,
    (b_m, theta_rad, t_m): (Real, Real, Real),
) -> Real {
    let (cu, cv) = ((patch.width() / 2) as Real, (patch.height() / 2) as Real);
    let (c, s) = (theta_rad.cos(), theta_rad.sin());
    let (d, hw) = (geometry.tip_depth_m, geometry.tip_width_m / 2.0);
    let mut least = Real::INFINITY;
    for v in 0..patch.height() {
        for u in 0..patch.width() {
            if !patch.get(u, v) {
                continue;
            }
            let (x, y) = ((u as Real - cu) * m_per_px, (v as Real - cv) * m_per_px);
            let (along, across) = (c * x + s * y - t_m, -s * x + c * y);
            // Distance to each tip rectangle: [b/2, b/2 + d] x [-hw, hw]
            // on either side of the centre.
            let dy = (across.abs() - hw).max(0.0);
            let a = along.abs();
            let dx = if a < b_m / 2.0 {
                b_m / 2.0 - a
            } else {
                (a - b_m / 2.0 - d).max(0.0)
            };
            // A point beyond the centre line on the other side is nearer
            // the other tip: |along| measures to the nearer one.
            least = least.min((dx * dx + dy * dy).sqrt());
        }
    }
    least
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_clearance_kept_is_the_distance_to_the_nearest_object_centre() {
        // A 15 px wide bar: centres at +-14 mm from the patch centre.
        let bar = BinaryMask::from_fn(51, 51, |u, _| u.abs_diff(25) <= 7).unwrap();
        let g = GripperGeometry::default();
        let kept = kept_on_patch(&bar, 0.002, &g, (0.032, 0.0, 0.0));
        assert!((kept - 0.002).abs() < 1e-6, "{kept}");
        assert_eq!(kept_on_patch(&bar, 0.002, &g, (0.02, 0.0, 0.0)), 0.0);
    }
}
