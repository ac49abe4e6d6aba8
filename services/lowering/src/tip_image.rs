//! The gripper-tip image on a patch, by exact geometry: what the ELM
//! learns to predict. The gripper centre sits on the patch's centre pixel;
//! a pixel is set when its centre lies inside either open tip.

use graspline_geometry::GripperGeometry;
use graspline_geometry::math::{Point, Real};

/// Patch geometry: side and scale.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PatchSpec {
    /// Side in pixels, odd (default 51).
    pub side_px: u32,
    /// Metres per pixel (default 0.002).
    pub m_per_px: Real,
}

impl Default for PatchSpec {
    fn default() -> Self {
        Self {
            side_px: 51,
            m_per_px: 0.002,
        }
    }
}

/// The tip image for opening `b_m` and angle `theta_rad`, row-major.
pub fn render_tips(
    geometry: &GripperGeometry,
    patch: &PatchSpec,
    b_m: Real,
    theta_rad: Real,
) -> Vec<bool> {
    let half = (patch.side_px / 2) as Real;
    let (c, s) = (theta_rad.cos(), theta_rad.sin());
    let (hd, hw) = (geometry.tip_depth_m / 2.0, geometry.tip_width_m / 2.0);
    let tip_x = b_m / 2.0 + hd;
    (0..patch.side_px * patch.side_px)
        .map(|i| {
            let p = Point::new(
                ((i % patch.side_px) as Real - half) * patch.m_per_px,
                ((i / patch.side_px) as Real - half) * patch.m_per_px,
            );
            // Into the gripper frame: x along the closing axis.
            let (x, y) = (c * p.x + s * p.y, -s * p.x + c * p.y);
            (x.abs() - tip_x).abs() <= hd && y.abs() <= hw
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_tip_covers_its_1_x_2_cm_in_pixels() {
        let img = render_tips(
            &GripperGeometry::default(),
            &PatchSpec::default(),
            0.04,
            0.0,
        );
        // 1 cm x 2 cm at 2 mm/px: 5-6 x 9-11 pixel centres per tip (the
        // centres on the edges fall either way by rounding).
        let n = img.iter().filter(|&&p| p).count();
        assert!((90..=132).contains(&n), "{n}");
        // Opening 4 cm: the centre row is clear between x = -2 and 2 cm.
        let row = 25 * 51;
        assert!(!img[row + 25] && !img[row + 25 + 9] && img[row + 25 + 12]);
    }
}
