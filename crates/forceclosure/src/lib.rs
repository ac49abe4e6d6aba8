//! The paper's analytic check of a grasp (its Section 4.5): force closure
//! of two hard-finger point contacts with Coulomb friction on a part seen
//! from above.
//!
//! 1. The outer boundary of the mask is traced (pixel centres) and
//!    parametrised by a closed uniform cubic B-spline whose control points
//!    are every third boundary pixel: the spline smooths the pixel
//!    staircase, so its normals are the outline's, not the raster's.
//! 2. A contact sits at each knot (about every third boundary pixel), with
//!    the spline's inward normal there.
//! 3. Two contacts are in force closure when the line joining them lies
//!    inside both friction cones (Nguyen's condition for two contacts):
//!    the angle between the line and each inward normal is at most
//!    atan(mu).
//! 4. Pairs farther apart than the gripper opens (`b_max`) are dropped;
//!    the midpoints of the rest are the force-closure grasp points.
//!
//! A contact where the spline turns sharply (a corner) has no normal a
//! hard finger can press along: such knots are not contacts.

use graspline_proto::BinaryMask;
use imageproc::contours::{BorderType, find_contours};
use kurbo::{CubicBez, ParamCurve, ParamCurveDeriv, Point, Vec2};

/// What the check needs to know.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Config {
    /// Friction between tip and part (the cone's half angle is atan(mu)).
    pub mu: f64,
    /// Largest distance between two contacts: the gripper's opening.
    pub b_max_m: f64,
    /// Boundary pixels between knots of the spline (the paper: 3).
    pub every_px: usize,
    /// A knot where the tangent turns by more than this towards either
    /// neighbour is a corner, not a contact (degrees).
    pub corner_deg: f64,
}

impl Config {
    /// The paper's spacing and a corner at more than 35 degrees per knot
    /// (a disc of 5 px radius turns 34 degrees per 3 px), for `mu` and
    /// `b_max_m`.
    pub fn new(mu: f64, b_max_m: f64) -> Self {
        Self {
            mu,
            b_max_m,
            every_px: 3,
            corner_deg: 35.0,
        }
    }

    fn problem(&self) -> Option<String> {
        if !(self.mu.is_finite() && self.mu > 0.0 && self.mu <= 10.0) {
            return Some(format!("tip friction {} is not in (0, 10]", self.mu));
        }
        if !(self.b_max_m.is_finite() && self.b_max_m > 0.0 && self.b_max_m <= 10.0) {
            return Some(format!("b_max {} m is not in (0, 10] m", self.b_max_m));
        }
        if self.every_px == 0 {
            return Some("the knot spacing must be at least one pixel".into());
        }
        None
    }
}

/// Why there is nothing to check.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum Error {
    /// The mask shows no part.
    #[error("the mask shows no part")]
    Empty,
    /// The outline is too short for a spline.
    #[error("the part's outline has {0} boundary pixels, too few for a spline")]
    TooSmall(usize),
    /// A setting is out of range.
    #[error("force closure: {0}")]
    Config(String),
    /// The scale is not a scale.
    #[error("{0} m per pixel is not a scale")]
    Scale(f64),
}

/// A point contact on the outline, image metres (pixel centres at
/// `(u + 0.5) s`, as the ceiling camera puts them).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Contact {
    /// Where, m.
    pub point_m: [f64; 2],
    /// The inward unit normal.
    pub normal: [f64; 2],
}

/// Two contacts in force closure.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Pair {
    /// Indices into [`ForceClosure::contacts`].
    pub contacts: [usize; 2],
    /// The grasp point: the midpoint, m.
    pub midpoint_m: [f64; 2],
    /// The distance between the contacts, m.
    pub distance_m: f64,
}

/// The check's result on one part.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ForceClosure {
    /// Every knot that is a contact, around the outline.
    pub contacts: Vec<Contact>,
    /// Knots left out as corners.
    pub corners: usize,
    /// The pairs in force closure within `b_max`.
    pub pairs: Vec<Pair>,
}

impl ForceClosure {
    /// The distance from `p` (m) to the nearest force-closure grasp point,
    /// if there is any.
    pub fn nearest_m(&self, p: [f64; 2]) -> Option<f64> {
        self.pairs
            .iter()
            .map(|q| (q.midpoint_m[0] - p[0]).hypot(q.midpoint_m[1] - p[1]))
            .min_by(f64::total_cmp)
    }
}

/// The force-closure grasp points of the part in `mask` (`m_per_px` its
/// scale).
pub fn check(mask: &BinaryMask, m_per_px: f64, config: &Config) -> Result<ForceClosure, Error> {
    if let Some(why) = config.problem() {
        return Err(Error::Config(why));
    }
    if !(m_per_px.is_finite() && m_per_px > 0.0) {
        return Err(Error::Scale(m_per_px));
    }
    let boundary = outer_boundary(mask)?;
    let (contacts, corners) = contacts(&boundary, m_per_px, config)?;
    let pairs = pairs(&contacts, config);
    Ok(ForceClosure {
        contacts,
        corners,
        pairs,
    })
}

/// The longest outer boundary of the mask, pixel centres in order.
fn outer_boundary(mask: &BinaryMask) -> Result<Vec<Point>, Error> {
    // A background pixel all round: the tracer starts an outer border only
    // beside a background pixel.
    let (w, h) = (mask.width(), mask.height());
    let padded = image::GrayImage::from_fn(w + 2, h + 2, |x, y| {
        let inside = (1..=w).contains(&x) && (1..=h).contains(&y);
        image::Luma([if inside && mask.get(x - 1, y - 1) {
            255
        } else {
            0
        }])
    });
    let outer = find_contours::<i32>(&padded)
        .into_iter()
        .filter(|c| c.border_type == BorderType::Outer)
        .max_by_key(|c| c.points.len())
        .ok_or(Error::Empty)?;
    Ok(outer
        .points
        .iter()
        .map(|p| Point::new(f64::from(p.x - 1), f64::from(p.y - 1)))
        .collect())
}

/// The contacts at the knots of the closed B-spline through every
/// `every_px`-th boundary pixel, and how many knots were corners.
fn contacts(
    boundary: &[Point],
    m_per_px: f64,
    config: &Config,
) -> Result<(Vec<Contact>, usize), Error> {
    let control: Vec<Point> = boundary.iter().step_by(config.every_px).copied().collect();
    let n = control.len();
    if n < 4 {
        return Err(Error::TooSmall(boundary.len()));
    }
    // Segment i of the uniform cubic B-spline, as the Bezier cubic kurbo
    // evaluates: it starts at knot i.
    let segment = |i: usize| {
        let [a, b, c, d] = [n - 1, 0, 1, 2].map(|k| control[(i + k) % n].to_vec2());
        CubicBez::new(
            ((a + 4.0 * b + c) / 6.0).to_point(),
            ((2.0 * b + c) / 3.0).to_point(),
            ((b + 2.0 * c) / 3.0).to_point(),
            ((b + 4.0 * c + d) / 6.0).to_point(),
        )
    };
    let knots: Vec<(Point, Vec2)> = (0..n)
        .map(|i| {
            let s = segment(i);
            (s.eval(0.0), s.deriv().eval(0.0).to_vec2())
        })
        .collect();
    // The boundary runs one way round; the inward side follows from the
    // signed area (image axes: x right, y down).
    let area2: f64 = (0..n)
        .map(|i| knots[i].0.to_vec2().cross(knots[(i + 1) % n].0.to_vec2()))
        .sum();
    let inward = |t: Vec2| {
        let t = t.normalize();
        if area2 > 0.0 {
            Vec2::new(-t.y, t.x)
        } else {
            Vec2::new(t.y, -t.x)
        }
    };
    let turn = |a: Vec2, b: Vec2| a.cross(b).atan2(a.dot(b)).abs().to_degrees();
    let mut out = Vec::new();
    let mut corners = 0;
    for i in 0..n {
        let (p, t) = knots[i];
        let (before, after) = (knots[(i + n - 1) % n].1, knots[(i + 1) % n].1);
        if t.hypot() < 1e-9
            || turn(before, t) > config.corner_deg
            || turn(t, after) > config.corner_deg
        {
            corners += 1;
            continue;
        }
        let normal = inward(t);
        out.push(Contact {
            point_m: [(p.x + 0.5) * m_per_px, (p.y + 0.5) * m_per_px],
            normal: [normal.x, normal.y],
        });
    }
    Ok((out, corners))
}

/// Every pair of contacts within `b_max` whose joining line lies in both
/// friction cones.
fn pairs(contacts: &[Contact], config: &Config) -> Vec<Pair> {
    let cos_cone = config.mu.atan().cos();
    let mut out = Vec::new();
    for (i, a) in contacts.iter().enumerate() {
        for (j, b) in contacts.iter().enumerate().skip(i + 1) {
            let d = [b.point_m[0] - a.point_m[0], b.point_m[1] - a.point_m[1]];
            let distance = d[0].hypot(d[1]);
            if distance > config.b_max_m || distance == 0.0 {
                continue;
            }
            let u = [d[0] / distance, d[1] / distance];
            // The line from a to b along a's inward normal, and back from
            // b to a along b's.
            let at_a = u[0] * a.normal[0] + u[1] * a.normal[1];
            let at_b = -(u[0] * b.normal[0] + u[1] * b.normal[1]);
            if at_a >= cos_cone && at_b >= cos_cone {
                out.push(Pair {
                    contacts: [i, j],
                    midpoint_m: [
                        (a.point_m[0] + b.point_m[0]) / 2.0,
                        (a.point_m[1] + b.point_m[1]) / 2.0,
                    ],
                    distance_m: distance,
                });
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: f64 = 0.002;

    fn mask(side: u32, inside: impl Fn(f64, f64) -> bool) -> BinaryMask {
        BinaryMask::from_fn(side, side, |u, v| {
            inside((f64::from(u) + 0.5) * S, (f64::from(v) + 0.5) * S)
        })
        .expect("a mask")
    }

    fn angle_deg(u: [f64; 2], v: [f64; 2]) -> f64 {
        (u[0] * v[1] - u[1] * v[0])
            .atan2(u[0] * v[0] + u[1] * v[1])
            .abs()
            .to_degrees()
    }

    #[test]
    fn a_disc_pairs_only_antipodal_points_and_every_point_has_its_partner() {
        let (c, r) = (0.064, 0.03);
        let disc = mask(128, |x, y| (x - c).hypot(y - c) <= r);
        let fc = check(&disc, S, &Config::new(0.1, 0.08)).unwrap();
        assert_eq!(fc.corners, 0);
        assert!(fc.contacts.len() > 20);
        let mut partnered = vec![false; fc.contacts.len()];
        for p in &fc.pairs {
            let [a, b] = p.contacts.map(|i| fc.contacts[i].point_m);
            let (ta, tb) = ((a[1] - c).atan2(a[0] - c), (b[1] - c).atan2(b[0] - c));
            let apart = angle_deg([ta.cos(), ta.sin()], [tb.cos(), tb.sin()]);
            // 2 atan(0.1) = 11 degrees of cone, a few of spline.
            assert!(apart > 180.0 - 16.0, "{apart} degrees apart");
            assert!(
                (p.midpoint_m[0] - c).hypot(p.midpoint_m[1] - c) < 0.004,
                "{p:?}"
            );
            partnered[p.contacts[0]] = true;
            partnered[p.contacts[1]] = true;
        }
        let share = partnered.iter().filter(|&&x| x).count() as f64 / partnered.len() as f64;
        assert!(share > 0.9, "{share}");
    }

    #[test]
    fn a_square_pairs_opposite_faces_only() {
        let (lo, hi) = (0.04, 0.088);
        let square = mask(128, |x, y| (lo..hi).contains(&x) && (lo..hi).contains(&y));
        let fc = check(&square, S, &Config::new(0.6, 0.08)).unwrap();
        assert!(fc.corners >= 4, "{} corners", fc.corners);
        assert!(!fc.pairs.is_empty());
        let cone = 0.6f64.atan().to_degrees();
        let (mut across_x, mut across_y) = (0, 0);
        for p in &fc.pairs {
            let [a, b] = p.contacts.map(|i| fc.contacts[i]);
            let d = [b.point_m[0] - a.point_m[0], b.point_m[1] - a.point_m[1]];
            // Both normals along one axis, opposite: opposite faces.
            let (na, nb) = (a.normal, b.normal);
            assert!(angle_deg(na, [-nb[0], -nb[1]]) < 10.0, "{p:?}");
            let axis = if na[0].abs() > na[1].abs() {
                across_x += 1;
                [1.0, 0.0]
            } else {
                across_y += 1;
                [0.0, 1.0]
            };
            assert!(angle_deg(na, axis).min(180.0 - angle_deg(na, axis)) < 10.0);
            // The line inside the faces' true cones (the faces' normals
            // are the axes), with a pixel of slack.
            let off = angle_deg(d, axis).min(180.0 - angle_deg(d, axis));
            assert!(off <= cone + 3.0, "{off} degrees off the face normal");
        }
        assert!(across_x > 0 && across_y > 0);
    }

    #[test]
    fn a_thin_bar_is_held_across_its_width_along_its_middle() {
        let bar = mask(128, |x, y| {
            (0.02..0.1).contains(&x) && (0.059..0.069).contains(&y)
        });
        let fc = check(&bar, S, &Config::new(0.6, 0.08)).unwrap();
        assert!(fc.pairs.len() >= 10, "{}", fc.pairs.len());
        for p in &fc.pairs {
            assert!((p.midpoint_m[1] - 0.064).abs() < 0.002, "{p:?}");
            assert!(p.distance_m < 0.02, "{p:?}");
        }
    }

    #[test]
    fn a_part_wider_than_the_gripper_opens_has_no_pairs() {
        let c = 0.128;
        // 99 mm across: at mu 0.6 the shortest chord in both cones is
        // 2 r sin(59 deg) = 85 mm.
        let disc = mask(256, |x, y| (x - c).hypot(y - c) <= 0.099 / 2.0);
        let fc = check(&disc, S, &Config::new(0.6, 0.08)).unwrap();
        assert!(fc.contacts.len() > 40);
        assert!(fc.pairs.is_empty(), "{} pairs", fc.pairs.len());
        assert!(
            !check(&disc, S, &Config::new(0.6, 0.11))
                .unwrap()
                .pairs
                .is_empty()
        );
    }

    #[test]
    fn nothing_to_check_is_said() {
        let empty = mask(16, |_, _| false);
        assert_eq!(check(&empty, S, &Config::new(0.6, 0.08)), Err(Error::Empty));
        let speck = mask(16, |x, y| x < S && y < S);
        assert!(matches!(
            check(&speck, S, &Config::new(0.6, 0.08)),
            Err(Error::TooSmall(_))
        ));
        let disc = mask(64, |x, y| (x - 0.064).hypot(y - 0.064) < 0.03);
        assert!(matches!(
            check(&disc, S, &Config::new(f64::NAN, 0.08)),
            Err(Error::Config(_))
        ));
        assert_eq!(
            check(&disc, -1.0, &Config::new(0.6, 0.08)),
            Err(Error::Scale(-1.0))
        );
    }
}
