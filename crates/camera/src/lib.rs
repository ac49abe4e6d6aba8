//! The two cameras, one implementation for the simulator and for serving.
//!
//! - [`CeilingCamera`]: the orthographic binary top view (2 mm/px,
//!   128 x 128 by default). Pixel (u, v) covers metres
//!   `[u s, (u + 1) s) x [v s, (v + 1) s)` of the image frame (x right,
//!   y down), `s` = metres per pixel, as in `graspline_proto::ObjectImage`.
//! - [`GripperView`]: the 2-channel (gripper, object) image the Closing and
//!   Lifting models consume, made from a ceiling mask exactly as the paper
//!   does: translate the gripper centre to the middle, rotate into the
//!   gripper frame, scale 5.3x (ceiling to gripper camera), centre-crop
//!   250 gripper-camera pixels, resample to the model size, split the
//!   channels. The simulator renders its ceiling mask first and goes
//!   through the same function, so training and serving images match.
#![warn(missing_docs)]

use graspline_geometry::math::{Isometry, Point, Real, Vector};
use graspline_geometry::{GripperGeometry, GripperPose2, Polygon};
use graspline_proto::{BinaryMask, ImageError, TwoChannelImage};

/// The ceiling camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CeilingCamera {
    /// Image side in pixels (default 128).
    pub size_px: u32,
    /// Metres per pixel (default 0.002: 5 px per cm).
    pub m_per_px: Real,
}

impl Default for CeilingCamera {
    fn default() -> Self {
        Self {
            size_px: 128,
            m_per_px: 0.002,
        }
    }
}

impl CeilingCamera {
    /// Where a part whose own frame sits at the image centre lands.
    pub fn centred(&self) -> Isometry {
        let half = self.size_px as Real * self.m_per_px / 2.0;
        Isometry::translation(half, half)
    }

    /// The binary image of `polygon` (in its own frame) placed by
    /// `placement` into the image frame: a pixel is set when its centre
    /// lies inside.
    pub fn render(
        &self,
        polygon: &Polygon,
        placement: &Isometry,
    ) -> Result<BinaryMask, ImageError> {
        let placed = polygon.transformed(placement);
        let s = self.m_per_px;
        BinaryMask::from_fn(self.size_px, self.size_px, |u, v| {
            placed.contains(&Point::new((u as Real + 0.5) * s, (v as Real + 0.5) * s))
        })
    }

    /// Centre of pixel (u, v) in image metres.
    pub fn px_to_m(&self, px: [Real; 2]) -> Point {
        Point::new((px[0] + 0.5) * self.m_per_px, (px[1] + 0.5) * self.m_per_px)
    }

    /// Pixel coordinates (fractional; centres at integers) of a point.
    pub fn m_to_px(&self, p: &Point) -> [Real; 2] {
        [p.x / self.m_per_px - 0.5, p.y / self.m_per_px - 0.5]
    }
}

/// The gripper-camera view the Closing and Lifting models consume.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GripperView {
    /// Gripper-camera pixels per ceiling pixel (paper: 5.3).
    pub zoom: Real,
    /// Side of the centre crop in gripper-camera pixels (paper: 250).
    pub crop_px: Real,
    /// Side of the model's input image (default 64).
    pub out_px: u32,
    /// Sub-samples per output pixel side for anti-aliasing (default 3).
    pub supersample: u32,
}

impl Default for GripperView {
    fn default() -> Self {
        Self {
            zoom: 5.3,
            crop_px: 250.0,
            out_px: 64,
            supersample: 3,
        }
    }
}

impl GripperView {
    /// Side of the field of view in metres, for a ceiling scale.
    pub fn fov_m(&self, ceiling_m_per_px: Real) -> Real {
        self.crop_px / self.zoom * ceiling_m_per_px
    }

    /// Gripper-frame point (closing axis = x) at the centre of output
    /// sub-sample (i, j) of `n` per side.
    fn sample_point(&self, fov: Real, i: u32, j: u32, n: u32) -> Point {
        let step = fov / n as Real;
        Point::new(
            (i as Real + 0.5) * step - fov / 2.0,
            (j as Real + 0.5) * step - fov / 2.0,
        )
    }

    /// The gripper channel alone: the two tips with their inner faces
    /// `tip_gap_m` apart, coverage 0-255, row-major (as in [`Self::render`]).
    pub fn tips_plane(&self, m_per_px: Real, tips: &GripperGeometry, tip_gap_m: Real) -> Vec<u8> {
        let fov = self.fov_m(m_per_px);
        let ss = self.supersample.max(1);
        let n = self.out_px * ss;
        let (hd, hw) = (tips.tip_depth_m / 2.0, tips.tip_width_m / 2.0);
        let tip_x = tip_gap_m / 2.0 + hd;
        let full = ss * ss;
        // A sub-sample is on a tip when its x is in a tip's span and its y
        // in the tips' band: the count per pixel is the product of the
        // counts along each axis (the Closing stage draws this plane for
        // every candidate and view).
        let count = |on: &dyn Fn(Real) -> bool| -> Vec<u32> {
            (0..self.out_px)
                .map(|o| {
                    (0..ss)
                        .filter(|&k| on(self.sample_point(fov, o * ss + k, 0, n).x))
                        .count() as u32
                })
                .collect()
        };
        let xs = count(&|x| (x.abs() - tip_x).abs() <= hd);
        let ys = count(&|y| y.abs() <= hw);
        let mut plane = Vec::with_capacity((self.out_px * self.out_px) as usize);
        for &gy in &ys {
            plane.extend(
                xs.iter()
                    .map(|&gx| ((gx * gy * 255 + full / 2) / full) as u8),
            );
        }
        plane
    }

    /// The 2-channel image at gripper `pose` (image metres) over the
    /// ceiling `mask`: the gripper channel shows the two tips with their
    /// inner faces `tip_gap_m` apart, the object channel the mask, both as
    /// coverage 0-255.
    pub fn render(
        &self,
        mask: &BinaryMask,
        m_per_px: Real,
        pose: &GripperPose2,
        tips: &GripperGeometry,
        tip_gap_m: Real,
    ) -> TwoChannelImage {
        let fov = self.fov_m(m_per_px);
        let ss = self.supersample.max(1);
        let n = self.out_px * ss;
        // The sub-samples lie on a grid, so each rotated coordinate is a
        // column's term and a row's, made once per column and row: the
        // same products and sums as `frame * p` per sample (the test
        // checks bit for bit), in under half the time (185 us against
        // 397, `cargo bench -p graspline-camera`; Lowering draws this for
        // every candidate it passes).
        let frame = pose.frame();
        let (re, im) = (frame.rotation.re, frame.rotation.im);
        let t = frame.translation.vector;
        let columns: Vec<(Real, Real)> = (0..n)
            .map(|i| {
                let x = self.sample_point(fov, i, 0, n).x;
                (re * x, im * x)
            })
            .collect();
        let side = self.out_px as usize;
        let mut image =
            TwoChannelImage::new(self.out_px, self.out_px).expect("out_px is a valid size");
        let (gripper, object) = image.planes_mut();
        gripper.copy_from_slice(&self.tips_plane(m_per_px, tips, tip_gap_m));
        let full = ss * ss;
        let mut counts = vec![0u32; side];
        for oy in 0..self.out_px {
            counts.fill(0);
            for sy in 0..ss {
                let y = self.sample_point(fov, 0, oy * ss + sy, n).y;
                let (im_y, re_y) = (im * y, re * y);
                for (i, &(re_x, im_x)) in columns.iter().enumerate() {
                    let (u, v) = (
                        ((re_x - im_y) + t.x) / m_per_px,
                        ((im_x + re_y) + t.y) / m_per_px,
                    );
                    // floor(u) >= 0 exactly when u >= 0 (false for NaN), and
                    // then truncation is the floor.
                    let on = u >= 0.0 && v >= 0.0 && mask.get(u as u32, v as u32);
                    counts[i / ss as usize] += on as u32;
                }
            }
            for (ox, &o) in counts.iter().enumerate() {
                object[oy as usize * side + ox] = ((o * 255 + full / 2) / full) as u8;
            }
        }
        image
    }
}

impl GripperView {
    /// The gripper camera itself, as the paper's training data was made:
    /// the 2-channel image at gripper `pose` drawn straight from the part's
    /// outline (`polygon`, placed in image metres) at the gripper camera's
    /// own pixel, `zoom` times finer than the ceiling's, instead of from a
    /// ceiling mask. Each output pixel is the coverage of
    /// `ceil(crop_px / out_px)`^2 sample points (4 x 4 at the defaults: a
    /// 256-pixel crop, 0.37 mm sampling). Serving has only the ceiling
    /// mask and uses [`Self::render`]; this one gives the simulator images
    /// whose edges are not re-quantised on the 2 mm ceiling grid, so the
    /// image after closing is the image before it moved.
    pub fn render_outline(
        &self,
        polygon: &Polygon,
        m_per_px: Real,
        pose: &GripperPose2,
        tips: &GripperGeometry,
        tip_gap_m: Real,
    ) -> TwoChannelImage {
        let fov = self.fov_m(m_per_px);
        let ss = (self.crop_px / self.out_px as Real).ceil().max(1.0) as u32;
        let n = self.out_px * ss;
        let step = fov / n as Real;
        let into_gripper = pose.frame().inverse();
        let points: Vec<Point> = polygon.points().iter().map(|p| into_gripper * p).collect();
        let mut counts = vec![0u32; (self.out_px * self.out_px) as usize];
        let mut crossings: Vec<Real> = Vec::new();
        for j in 0..n {
            // Even-odd scanline through the sample centres of row j: a
            // sample is inside when its centre is (as the ceiling camera).
            let y = (j as Real + 0.5) * step - fov / 2.0;
            crossings.clear();
            for (k, a) in points.iter().enumerate() {
                let b = points[(k + 1) % points.len()];
                if (a.y <= y) != (b.y <= y) {
                    crossings.push(a.x + (y - a.y) * (b.x - a.x) / (b.y - a.y));
                }
            }
            crossings.sort_by(Real::total_cmp);
            let row = (j / ss * self.out_px) as usize;
            for span in crossings.chunks_exact(2) {
                // Samples i with span[0] <= x_i < span[1].
                let first = ((span[0] + fov / 2.0) / step - 0.5).ceil().max(0.0) as u32;
                let end = (((span[1] + fov / 2.0) / step - 0.5).ceil().max(0.0) as u32).min(n);
                for i in first..end {
                    counts[row + (i / ss) as usize] += 1;
                }
            }
        }
        let full = ss * ss;
        let mut image =
            TwoChannelImage::new(self.out_px, self.out_px).expect("out_px is a valid size");
        let (gripper, object) = image.planes_mut();
        gripper.copy_from_slice(&self.tips_plane(m_per_px, tips, tip_gap_m));
        for (o, c) in object.iter_mut().zip(counts) {
            *o = ((c * 255 + full / 2) / full) as u8;
        }
        image
    }
}

/// Centre of mass (in gripper-frame metres) and principal axis angle of an
/// image channel, weighting pixels by value; `None` for an empty channel.
/// Comparing the object channel before and after closing gives the motion
/// the closing implies.
pub fn channel_pose(plane: &[u8], side: u32, fov_m: Real) -> Option<(Point, Real)> {
    let step = fov_m / side as Real;
    let (mut m, mut sum) = (0.0, Vector::zeros());
    for (k, &w) in plane.iter().enumerate() {
        let (x, y) = ((k as u32 % side) as Real, (k as u32 / side) as Real);
        let p = Vector::new(
            (x + 0.5) * step - fov_m / 2.0,
            (y + 0.5) * step - fov_m / 2.0,
        );
        m += w as Real;
        sum += p * w as Real;
    }
    if m <= 0.0 {
        return None;
    }
    let c = sum / m;
    let (mut sxx, mut syy, mut sxy) = (0.0, 0.0, 0.0);
    for (k, &w) in plane.iter().enumerate() {
        let (x, y) = ((k as u32 % side) as Real, (k as u32 / side) as Real);
        let d = Vector::new(
            (x + 0.5) * step - fov_m / 2.0,
            (y + 0.5) * step - fov_m / 2.0,
        ) - c;
        let w = w as Real;
        sxx += w * d.x * d.x;
        syy += w * d.y * d.y;
        sxy += w * d.x * d.y;
    }
    Some((Point::from(c), 0.5 * (2.0 * sxy).atan2(sxx - syy)))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The object channel as `render` drew it before its per-column
    /// terms: each sub-sample's point through `frame * p`.
    fn object_plane_per_sample(
        view: &GripperView,
        mask: &BinaryMask,
        m_per_px: Real,
        pose: &GripperPose2,
    ) -> Vec<u8> {
        let fov = view.fov_m(m_per_px);
        let ss = view.supersample.max(1);
        let n = view.out_px * ss;
        let frame = pose.frame();
        let mut plane = Vec::new();
        for oy in 0..view.out_px {
            for ox in 0..view.out_px {
                let mut o = 0u32;
                for sy in 0..ss {
                    for sx in 0..ss {
                        let w = frame * view.sample_point(fov, ox * ss + sx, oy * ss + sy, n);
                        let (u, v) = ((w.x / m_per_px).floor(), (w.y / m_per_px).floor());
                        o += (u >= 0.0 && v >= 0.0 && mask.get(u as u32, v as u32)) as u32;
                    }
                }
                plane.push(((o * 255 + ss * ss / 2) / (ss * ss)) as u8);
            }
        }
        plane
    }

    #[test]
    fn render_draws_the_object_as_each_sample_through_the_frame_would() {
        let (view, g) = (GripperView::default(), GripperGeometry::default());
        let m_per_px = 0.002;
        // A mask with detail at every scale: rings, and a checkerboard.
        let mask = BinaryMask::from_fn(90, 70, |u, v| {
            let (x, y) = (u as Real - 40.0, v as Real - 30.0);
            ((x * x + y * y).sqrt() as u32 / 4).is_multiple_of(2)
                || (u / 3 + v / 3).is_multiple_of(2) && u > 60
        })
        .unwrap();
        let mut drawn = 0;
        for k in 0..60u32 {
            // Centres and angles that look random, several off the mask.
            let f = k as Real;
            let pose = GripperPose2 {
                centre: Point::new(
                    (f * 0.0137).sin() * 0.09 + 0.08,
                    (f * 0.0291).cos() * 0.07 + 0.06,
                ),
                theta_rad: f * 0.734 - 20.0,
                b_m: 0.03,
            };
            let image = view.render(&mask, m_per_px, &pose, &g, 0.03);
            let object = image.object();
            let want = object_plane_per_sample(&view, &mask, m_per_px, &pose);
            assert_eq!(object, &want[..], "pose {k}");
            drawn += object.iter().any(|&o| o > 0 && o < 255) as u32;
        }
        assert!(drawn > 30, "edges drawn in {drawn} of 60 poses");
    }

    #[test]
    fn the_tips_plane_counts_every_sub_sample_on_a_tip() {
        let (view, g) = (GripperView::default(), GripperGeometry::default());
        let (m_per_px, ss) = (0.002, view.supersample);
        let fov = view.fov_m(m_per_px);
        let n = view.out_px * ss;
        let (hd, hw) = (g.tip_depth_m / 2.0, g.tip_width_m / 2.0);
        for gap in [0.0, 0.013, 0.05, 0.0817] {
            let tip_x = gap / 2.0 + hd;
            let plane = view.tips_plane(m_per_px, &g, gap);
            for oy in 0..view.out_px {
                for ox in 0..view.out_px {
                    let mut on = 0u32;
                    for sy in 0..ss {
                        for sx in 0..ss {
                            let p = view.sample_point(fov, ox * ss + sx, oy * ss + sy, n);
                            on += ((p.x.abs() - tip_x).abs() <= hd && p.y.abs() <= hw) as u32;
                        }
                    }
                    let want = ((on * 255 + ss * ss / 2) / (ss * ss)) as u8;
                    assert_eq!(
                        plane[(oy * view.out_px + ox) as usize],
                        want,
                        "gap {gap} at ({ox}, {oy})"
                    );
                }
            }
            assert!(plane.contains(&255), "gap {gap}: tips drawn");
        }
    }
    use graspline_geometry::ShapeLimits;

    fn square(side: Real) -> Polygon {
        let h = side / 2.0;
        Polygon::new(
            vec![
                Point::new(-h, -h),
                Point::new(h, -h),
                Point::new(h, h),
                Point::new(-h, h),
            ],
            &ShapeLimits::default(),
        )
        .unwrap()
    }

    #[test]
    fn a_4_cm_square_covers_20_x_20_ceiling_pixels() {
        let cam = CeilingCamera::default();
        let mask = cam.render(&square(0.04), &cam.centred()).unwrap();
        assert_eq!(mask.count_ones(), 400);
        assert!(mask.get(64, 64) && !mask.get(64 - 11, 64));
    }

    #[test]
    fn the_gripper_camera_draws_the_outline_as_a_fine_ceiling_mask_would() {
        // The outline drawn straight at the gripper camera's pixel must
        // agree with a ceiling mask 4x finer (the same sample points)
        // pushed through the serving chain.
        let part = Polygon::new(
            vec![
                Point::new(-0.021, -0.013),
                Point::new(0.017, -0.018),
                Point::new(0.024, 0.011),
                Point::new(0.002, 0.004),
                Point::new(-0.012, 0.019),
            ],
            &ShapeLimits::default(),
        )
        .unwrap();
        let cam = CeilingCamera::default();
        let pose = GripperPose2 {
            centre: cam.centred() * Point::new(0.003, -0.002),
            theta_rad: 0.7,
            b_m: 0.05,
        };
        let view = GripperView::default();
        let g = GripperGeometry::default();
        let placed = part.transformed(&cam.centred());
        let direct = view.render_outline(&placed, cam.m_per_px, &pose, &g, 0.05);
        let fine = CeilingCamera {
            size_px: 128 * 16,
            m_per_px: cam.m_per_px / 16.0,
        };
        let mask = fine.render(&placed, &Isometry::identity()).unwrap();
        let chain = GripperView {
            supersample: 4,
            ..view
        };
        // The chain's field of view scales with the ceiling pixel; keep
        // it at the coarse camera's by zooming out as much.
        let chain = GripperView {
            zoom: chain.zoom / 16.0,
            ..chain
        };
        let fine_image = chain.render(&mask, fine.m_per_px, &pose, &g, 0.05);
        assert!(direct.gripper() == view.tips_plane(cam.m_per_px, &g, 0.05).as_slice());
        let worst = direct
            .object()
            .iter()
            .zip(fine_image.object())
            .map(|(&a, &b)| (a as i32 - b as i32).abs())
            .max()
            .unwrap();
        // A 1/16-pixel ceiling grid moves each sample by at most 0.06 mm.
        assert!(worst <= 64, "largest coverage difference {worst}");
        let set = direct.object().iter().filter(|&&v| v >= 128).count();
        let expected = part.area() / (view.fov_m(cam.m_per_px) / 64.0).powi(2);
        assert!(
            (set as Real - expected).abs() / expected < 0.03,
            "{set} pixels vs {expected}"
        );
    }

    #[test]
    fn the_gripper_view_centres_the_gripper_and_shows_the_part_between_the_tips() {
        let cam = CeilingCamera::default();
        let mask = cam.render(&square(0.04), &cam.centred()).unwrap();
        let centre = cam.centred() * Point::origin();
        let view = GripperView::default();
        let pose = GripperPose2 {
            centre,
            theta_rad: 0.3,
            b_m: 0.06,
        };
        let img = view.render(
            &mask,
            cam.m_per_px,
            &pose,
            &GripperGeometry::default(),
            0.06,
        );
        let fov = view.fov_m(cam.m_per_px);
        let (c, _) = channel_pose(img.object(), 64, fov).unwrap();
        assert!(c.coords.norm() < 0.002, "object centred: {c}");
        let (g, _) = channel_pose(img.gripper(), 64, fov).unwrap();
        assert!(
            g.coords.norm() < 0.001,
            "tips symmetric about the centre: {g}"
        );
        let tip_pixels = img.gripper().iter().filter(|&&v| v > 127).count();
        let expected = 2.0 * 0.01 * 0.02 / (fov / 64.0).powi(2);
        assert!(
            (tip_pixels as Real - expected).abs() / expected < 0.1,
            "{tip_pixels} vs {expected}"
        );
    }
}
