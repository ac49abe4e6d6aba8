//! The picture a person checks a plan by: the object, every candidate as
//! a dot coloured by the stage that dropped it (green: accepted), and each
//! accepted grasp's tips drawn at its opening b and angle theta.

use graspline_proto::{BinaryMask, GripperPose, Stage};
use image::{Rgb, RgbImage};
use imageproc::drawing::{draw_filled_circle_mut, draw_hollow_circle_mut, draw_hollow_polygon_mut};
use imageproc::point::Point;

/// One candidate as drawn.
#[derive(Debug, Clone, PartialEq)]
pub struct Mark {
    /// The candidate point, ceiling pixels.
    pub point_px: [f32; 2],
    /// `None`: accepted; else the stage that dropped it.
    pub dropped_by: Option<Stage>,
    /// Accepted only: the final grasp point and the gripper pose.
    pub grasp: Option<([f32; 2], GripperPose)>,
}

/// Pixels of overlay per mask pixel, chosen so the picture is at least
/// 512 px wide.
pub fn zoom_for(mask: &BinaryMask) -> u32 {
    (512 / mask.width().max(1)).clamp(1, 8)
}

/// The colour of an outcome (the same as the Foxglove annotations).
pub fn colour(dropped_by: Option<Stage>) -> Rgb<u8> {
    let [r, g, b, _] = crate::json::outcome_colour(dropped_by);
    Rgb([(r * 255.0) as u8, (g * 255.0) as u8, (b * 255.0) as u8])
}

/// Draws the overlay; `tip` is (depth, width) of a tip in m.
pub fn draw(mask: &BinaryMask, m_per_px: f32, marks: &[Mark], tip: (f32, f32)) -> RgbImage {
    let k = zoom_for(mask);
    let mut img = RgbImage::from_fn(mask.width() * k, mask.height() * k, |x, y| {
        if mask.get(x / k, y / k) {
            Rgb([170, 170, 170])
        } else {
            Rgb([30, 30, 30])
        }
    });
    let to_img = |px: [f32; 2]| ((px[0] + 0.5) * k as f32, (px[1] + 0.5) * k as f32);
    let r = (k as i32 * 3 / 4).max(2);
    // Tips first, as outlines, so that no candidate's dot is hidden.
    for m in marks {
        let Some((g, pose)) = m.grasp else { continue };
        let (cx, cy) = to_img(g);
        let s = k as f32 / m_per_px;
        let (ux, uy) = (pose.theta_rad.cos(), pose.theta_rad.sin());
        let (vx, vy) = (-uy, ux);
        for side in [-1.0f32, 1.0] {
            // A tip: its inner face b/2 from the centre, depth outwards.
            let inner = side * pose.b_m / 2.0 * s;
            let outer = side * (pose.b_m / 2.0 + tip.0) * s;
            let half = tip.1 / 2.0 * s;
            let corner = |a: f32, w: f32| Point::new(cx + a * ux + w * vx, cy + a * uy + w * vy);
            let poly = [
                corner(inner, -half),
                corner(outer, -half),
                corner(outer, half),
                corner(inner, half),
            ];
            draw_hollow_polygon_mut(&mut img, &poly, Rgb([255, 255, 255]));
        }
        draw_hollow_circle_mut(
            &mut img,
            (cx as i32, cy as i32),
            r + 2,
            Rgb([255, 255, 255]),
        );
    }
    for m in marks {
        let (x, y) = to_img(m.point_px);
        draw_filled_circle_mut(&mut img, (x as i32, y as i32), r, colour(m.dropped_by));
    }
    img
}
