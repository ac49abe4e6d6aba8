//! The picture a person checks a plan by: the object, every candidate as
//! a dot coloured by the stage that dropped it (green: accepted) and
//! labelled with its index (the table's and the JSON's `id`), and each
//! accepted grasp's tips drawn at its opening b and angle theta.

use graspline_proto::{BinaryMask, GripperPose, Outcome, Stage};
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
    /// The candidate's index among its object's.
    pub index: u16,
}

impl Mark {
    /// The mark of a candidate at `point_px` that ended as `outcome`.
    pub fn new(point_px: [f32; 2], outcome: &Outcome) -> Self {
        Self {
            point_px,
            dropped_by: match outcome {
                Outcome::Accepted(_) => None,
                Outcome::Dropped(d) => Some(d.stage),
            },
            grasp: match outcome {
                Outcome::Accepted(a) => Some((a.grasp_px, a.pose)),
                Outcome::Dropped(_) => None,
            },
            index: outcome.id().index,
        }
    }
}

/// The colour of an outcome (the same as the Foxglove annotations).
pub fn colour(dropped_by: Option<Stage>) -> Rgb<u8> {
    let [r, g, b, _] = crate::json::outcome_colour(dropped_by);
    Rgb([(r * 255.0) as u8, (g * 255.0) as u8, (b * 255.0) as u8])
}

/// The longer side an overlay is magnified towards, px (at most this:
/// each mask pixel becomes a whole number of pixels).
pub const OVERLAY_PX: u32 = 512;

/// Draws the overlay of the part and what is drawn around it (the
/// candidates, the accepted grasps' tips), cropped to them and magnified
/// to about [`OVERLAY_PX`]: the camera's picture leaves room for the
/// gripper all round, and at 2 mm a pixel a 4 cm part would be a small
/// blob in it. `tip` is (depth, width) of a tip in m.
pub fn draw(mask: &BinaryMask, m_per_px: f32, marks: &[Mark], tip: (f32, f32)) -> RgbImage {
    let (mut lo, mut hi) = ([f32::INFINITY; 2], [f32::NEG_INFINITY; 2]);
    let mut cover = |p: [f32; 2], r: f32| {
        for i in 0..2 {
            lo[i] = lo[i].min(p[i] - r);
            hi[i] = hi[i].max(p[i] + r + 1.0);
        }
    };
    for v in 0..mask.height() {
        for u in 0..mask.width() {
            if mask.get(u, v) {
                cover([u as f32, v as f32], 0.0);
            }
        }
    }
    for m in marks {
        cover(m.point_px, 1.0);
        if let Some((g, pose)) = m.grasp {
            cover(g, (pose.b_m / 2.0 + tip.0).hypot(tip.1 / 2.0) / m_per_px);
        }
    }
    let pad = 0.1 * (hi[0] - lo[0]).max(hi[1] - lo[1]) + 2.0;
    let window = if lo[0] <= hi[0] {
        let x0 = (lo[0] - pad).floor().max(0.0) as u32;
        let y0 = (lo[1] - pad).floor().max(0.0) as u32;
        let x1 = ((hi[0] + pad).ceil() as u32).clamp(x0 + 1, mask.width().max(x0 + 1));
        let y1 = ((hi[1] + pad).ceil() as u32).clamp(y0 + 1, mask.height().max(y0 + 1));
        Window {
            x0,
            y0,
            width: x1 - x0,
            height: y1 - y0,
        }
    } else {
        Window::all(mask)
    };
    let k = (OVERLAY_PX / window.width.max(window.height)).clamp(1, 16);
    let to_img = |px: [f32; 2]| {
        (
            (px[0] - window.x0 as f32 + 0.5) * k as f32,
            (px[1] - window.y0 as f32 + 0.5) * k as f32,
        )
    };
    let dot = (k as i32 * 3 / 4).clamp(2, 6);
    draw_marks(
        background(mask, window, k),
        &to_img,
        k as f32 / m_per_px,
        dot,
        marks,
        tip,
    )
}

/// A rectangle of a mask's pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Window {
    /// Its first column.
    pub x0: u32,
    /// Its first row.
    pub y0: u32,
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
}

impl Window {
    /// The whole of `mask`.
    pub fn all(mask: &BinaryMask) -> Self {
        Self {
            x0: 0,
            y0: 0,
            width: mask.width(),
            height: mask.height(),
        }
    }
}

/// The part grey on a dark table: `window` of `mask`, each pixel `k` x
/// `k` pixels (outside the mask: table).
pub fn background(mask: &BinaryMask, window: Window, k: u32) -> RgbImage {
    RgbImage::from_fn(window.width * k, window.height * k, |x, y| {
        let (u, v) = (window.x0 + x / k, window.y0 + y / k);
        if u < mask.width() && v < mask.height() && mask.get(u, v) {
            Rgb([170, 170, 170])
        } else {
            Rgb([30, 30, 30])
        }
    })
}

/// Draws `marks` onto `img`: `to_img` takes a mark's ceiling pixels to
/// the picture's, `px_per_m` is the picture's scale (for the tips),
/// `dot` the candidates' radius in the picture's pixels.
pub fn draw_marks(
    mut img: RgbImage,
    to_img: &dyn Fn([f32; 2]) -> (f32, f32),
    px_per_m: f32,
    dot: i32,
    marks: &[Mark],
    tip: (f32, f32),
) -> RgbImage {
    // Tips first, as outlines, so that no candidate's dot is hidden.
    for m in marks {
        let Some((g, pose)) = m.grasp else { continue };
        let (cx, cy) = to_img(g);
        let s = px_per_m;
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
            dot + 2,
            Rgb([255, 255, 255]),
        );
    }
    for m in marks {
        let (x, y) = to_img(m.point_px);
        draw_filled_circle_mut(&mut img, (x as i32, y as i32), dot, colour(m.dropped_by));
    }
    // Labels last, so no tip outline crosses one; beside the dot, in its
    // colour.
    let scale = (dot / 3).clamp(1, 3) as u32;
    for m in marks {
        let (x, y) = to_img(m.point_px);
        let at = (x as i32 + dot + 1, y as i32 - (4 * scale) as i32);
        label(
            &mut img,
            at,
            &m.index.to_string(),
            scale,
            colour(m.dropped_by),
        );
    }
    img
}

/// Writes `text` (ASCII) with its top-left corner at `at`, each font
/// pixel `scale` x `scale`, on a dark box so that it reads on the part
/// and on the table alike.
fn label(img: &mut RgbImage, at: (i32, i32), text: &str, scale: u32, ink: Rgb<u8>) {
    let (w, h) = (img.width() as i32, img.height() as i32);
    let mut put = |x: i32, y: i32, c: Rgb<u8>| {
        if (0..w).contains(&x) && (0..h).contains(&y) {
            img.put_pixel(x as u32, y as u32, c);
        }
    };
    let s = scale as i32;
    let width = 8 * s * text.len() as i32;
    for y in at.1 - 1..at.1 + 8 * s + 1 {
        for x in at.0 - 1..at.0 + width + 1 {
            put(x, y, Rgb([0, 0, 0]));
        }
    }
    for (k, ch) in text.bytes().enumerate() {
        let glyph = font8x8::legacy::BASIC_LEGACY
            .get(ch as usize)
            .copied()
            .unwrap_or([0; 8]);
        for (row, bits) in glyph.iter().enumerate() {
            for col in 0..8 {
                if bits >> col & 1 == 1 {
                    let (x0, y0) = (at.0 + (8 * k as i32 + col) * s, at.1 + row as i32 * s);
                    for (dx, dy) in (0..s).flat_map(|dx| (0..s).map(move |dy| (dx, dy))) {
                        put(x0 + dx, y0 + dy, ink);
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_overlay_frames_the_part_and_its_grasps_and_labels_each_candidate() {
        // A 4 cm disc in the camera's 25.6 cm picture.
        let mask = BinaryMask::from_fn(128, 128, |u, v| {
            let (x, y) = (u as f32 - 40.0, v as f32 - 80.0);
            x * x + y * y <= 100.0
        })
        .unwrap();
        let pose = GripperPose {
            b_m: 0.045,
            theta_rad: 0.0,
            t_m: 0.0,
        };
        let marks = [
            Mark {
                point_px: [40.0, 80.0],
                dropped_by: None,
                grasp: Some(([40.0, 80.0], pose)),
                index: 7,
            },
            Mark {
                point_px: [35.0, 75.0],
                dropped_by: Some(Stage::Closing),
                grasp: None,
                index: 3,
            },
        ];
        let img = draw(&mask, 0.002, &marks, (0.01, 0.02));
        let part = img.pixels().filter(|p| p.0 == [170, 170, 170]).count();
        // The disc is 2 % of the camera's picture; framed with the tips, a
        // tenth at least.
        let share = part as f32 / (img.width() * img.height()) as f32;
        assert!(share > 0.1, "{share}");
        assert!(img.width().max(img.height()) > 400);
        // Both tips drawn whole, to either side of the disc.
        let white_in = |x0: u32, x1: u32| {
            (x0..x1).any(|x| (0..img.height()).any(|y| img.get_pixel(x, y).0 == [255; 3]))
        };
        let third = img.width() / 3;
        assert!(white_in(0, third) && white_in(img.width() - third, img.width()));
        // Each label: its mark's colour reaching right of its dot, further
        // than a dot (at most 13 px across) would.
        for m in &marks {
            let xs: Vec<u32> = img
                .enumerate_pixels()
                .filter(|(_, _, q)| **q == colour(m.dropped_by))
                .map(|(x, _, _)| x)
                .collect();
            let span = xs.iter().max().unwrap() - xs.iter().min().unwrap();
            assert!(span > 20, "candidate {}: {span} px", m.index);
        }
    }
}
