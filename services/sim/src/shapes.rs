//! Outlines of the part families that differ in kind from the drafted
//! ones ([`crate::objects`]): random stars and closed splines, unions and
//! differences of primitives, thin-limbed branching shapes, outlines with
//! fine teeth. Each draws in millimetres from a seeded generator and
//! returns a closed outline, or `None` when a draw made something that is
//! not one simple plate (two pieces, a hole); the caller draws again.
//! Boolean operations and limb strokes are i_overlay's.

use std::f64::consts::{PI, TAU};

use i_overlay::core::fill_rule::FillRule;
use i_overlay::core::overlay_rule::OverlayRule;
use i_overlay::float::single::SingleFloatOverlay;
use i_overlay::mesh::float::stroke::offset::StrokeOffset;
use i_overlay::mesh::float::style::{LineCap, LineJoin, StrokeStyle};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// A closed outline, mm.
pub type Outline = Vec<[f64; 2]>;

/// Points of an ellipse of semi-axes `a`, `b` about `c`, turned by `turn`.
fn ellipse(c: [f64; 2], a: f64, b: f64, turn: f64, n: usize) -> Outline {
    (0..n)
        .map(|i| {
            let t = TAU * i as f64 / n as f64;
            rotate([a * t.cos(), b * t.sin()], turn, c)
        })
        .collect()
}

/// A `w` x `h` rectangle about `c`, turned by `turn`.
fn rectangle(c: [f64; 2], w: f64, h: f64, turn: f64) -> Outline {
    [[-w, -h], [w, -h], [w, h], [-w, h]]
        .into_iter()
        .map(|[x, y]| rotate([x / 2.0, y / 2.0], turn, c))
        .collect()
}

fn rotate([x, y]: [f64; 2], turn: f64, [cx, cy]: [f64; 2]) -> [f64; 2] {
    let (s, c) = turn.sin_cos();
    [cx + c * x - s * y, cy + s * x + c * y]
}

/// A random rectangle or ellipse about `c`, sides `lo..hi` mm.
fn primitive(rng: &mut ChaCha8Rng, c: [f64; 2], lo: f64, hi: f64) -> Outline {
    let (w, h) = (rng.random_range(lo..hi), rng.random_range(lo..hi));
    let turn = rng.random_range(0.0..PI);
    if rng.random_bool(0.5) {
        rectangle(c, w, h, turn)
    } else {
        ellipse(c, w / 2.0, h / 2.0, turn, 28)
    }
}

/// The one outline of `shapes`, if they are one plate without holes.
fn single(shapes: Vec<Vec<Outline>>) -> Option<Outline> {
    match <[_; 1]>::try_from(shapes) {
        Ok([mut shape]) if shape.len() == 1 => shape.pop(),
        _ => None,
    }
}

fn combine(a: &[Outline], b: &[Outline], rule: OverlayRule) -> Vec<Vec<Outline>> {
    a.to_vec().overlay(&b.to_vec(), rule, FillRule::NonZero)
}

/// A star of 5 to 11 points whose tips and notches each lie at their own
/// radius and angle: irregular, unlike the regular [`crate::Family::Star`].
pub fn random_star(rng: &mut ChaCha8Rng) -> Option<Outline> {
    let k = rng.random_range(5..=11);
    let r = rng.random_range(25.0..46.0);
    let step = PI / k as f64;
    Some(
        (0..2 * k)
            .map(|i| {
                let t = step * i as f64 + rng.random_range(-0.3..0.3) * step;
                let rr = if i % 2 == 0 {
                    r * rng.random_range(0.55..1.0)
                } else {
                    r * rng.random_range(0.2..0.6)
                };
                [rr * t.cos(), rr * t.sin()]
            })
            .collect(),
    )
}

/// A smooth closed curve: a periodic Catmull-Rom spline through 5 to 9
/// points at random radii around the centre (a silhouette's outline).
pub fn spline(rng: &mut ChaCha8Rng) -> Option<Outline> {
    let n = rng.random_range(5..=9);
    let r = rng.random_range(25.0..46.0);
    let step = TAU / n as f64;
    let knots: Vec<[f64; 2]> = (0..n)
        .map(|i| {
            let t = step * i as f64 + rng.random_range(-0.35..0.35) * step;
            let rr = r * rng.random_range(0.4..1.0);
            [rr * t.cos(), rr * t.sin()]
        })
        .collect();
    let per_span = 10;
    let mut out = Vec::with_capacity(n * per_span);
    for i in 0..n {
        let p = |k: usize| knots[(i + k + n - 1) % n];
        let (p0, p1, p2, p3) = (p(0), p(1), p(2), p(3));
        for j in 0..per_span {
            let u = j as f64 / per_span as f64;
            let (u2, u3) = (u * u, u * u * u);
            let at = |d: usize| {
                0.5 * (2.0 * p1[d]
                    + (p2[d] - p0[d]) * u
                    + (2.0 * p0[d] - 5.0 * p1[d] + 4.0 * p2[d] - p3[d]) * u2
                    + (3.0 * p1[d] - p0[d] - 3.0 * p2[d] + p3[d]) * u3)
            };
            out.push([at(0), at(1)]);
        }
    }
    Some(out)
}

/// Two to four rectangles and ellipses joined into one plate.
pub fn union(rng: &mut ChaCha8Rng) -> Option<Outline> {
    let mut acc = vec![primitive(rng, [0.0, 0.0], 12.0, 50.0)];
    for _ in 0..rng.random_range(1..=3) {
        let c = [rng.random_range(-22.0..22.0), rng.random_range(-22.0..22.0)];
        let next = primitive(rng, c, 10.0, 40.0);
        acc = vec![single(combine(&acc, &[next], OverlayRule::Union))?];
    }
    acc.pop()
}

/// A rectangle or ellipse with one to three bites and slots cut from its
/// edge (none wholly inside: a plate has no holes).
pub fn difference(rng: &mut ChaCha8Rng) -> Option<Outline> {
    let (w, h) = (rng.random_range(40.0..85.0), rng.random_range(28.0..65.0));
    let base = if rng.random_bool(0.5) {
        rectangle([0.0, 0.0], w, h, 0.0)
    } else {
        ellipse([0.0, 0.0], w / 2.0, h / 2.0, 0.0, 40)
    };
    let mut acc = vec![base.clone()];
    for _ in 0..rng.random_range(1..=3) {
        // Centred on the base's edge, so the cut opens to the outside.
        let on = base[rng.random_range(0..base.len())];
        let cut = if rng.random_bool(0.5) {
            let r = rng.random_range(5.0..15.0);
            ellipse(
                on,
                r,
                r * rng.random_range(0.6..1.0),
                rng.random_range(0.0..PI),
                24,
            )
        } else {
            // A slot pointing at the centre.
            let inward = (-on[1]).atan2(-on[0]);
            let (depth, width) = (rng.random_range(10.0..32.0), rng.random_range(4.0..11.0));
            rectangle(on, 2.0 * depth, width, inward)
        };
        acc = vec![single(combine(&acc, &[cut], OverlayRule::Difference))?];
    }
    acc.pop()
}

/// A thin-limbed, branching plate: a trunk with two or three limbs, some
/// forked again, each a stroke 6 to 12 mm wide (like a letter or a
/// bracket with arms).
pub fn branching(rng: &mut ChaCha8Rng) -> Option<Outline> {
    let width = rng.random_range(6.0..12.0);
    let heading = rng.random_range(0.0..TAU);
    let trunk = rng.random_range(25.0..50.0);
    let end = [trunk * heading.cos(), trunk * heading.sin()];
    let mut limbs: Vec<[[f64; 2]; 2]> = vec![[[0.0, 0.0], end]];
    for _ in 0..rng.random_range(2..=3) {
        let from = limbs[rng.random_range(0..limbs.len())];
        // From the end or part-way along a limb already drawn.
        let along = if rng.random_bool(0.6) {
            1.0
        } else {
            rng.random_range(0.3..0.8)
        };
        let base = [
            from[0][0] + along * (from[1][0] - from[0][0]),
            from[0][1] + along * (from[1][1] - from[0][1]),
        ];
        let dir = (from[1][1] - from[0][1]).atan2(from[1][0] - from[0][0])
            + rng.random_range(0.4..1.3) * if rng.random_bool(0.5) { 1.0 } else { -1.0 };
        let len = rng.random_range(15.0..38.0);
        limbs.push([base, [base[0] + len * dir.cos(), base[1] + len * dir.sin()]]);
    }
    let style = StrokeStyle::new(width)
        .line_join(LineJoin::Miter(1.0))
        .start_cap(LineCap::Square)
        .end_cap(LineCap::Square);
    let mut acc: Vec<Outline> = Vec::new();
    for limb in &limbs {
        let stroke = single(limb.to_vec().stroke(style.clone(), false))?;
        acc = if acc.is_empty() {
            vec![stroke]
        } else {
            vec![single(combine(&acc, &[stroke], OverlayRule::Union))?]
        };
    }
    acc.pop()
}

/// A rectangle or disc whose outline, all round or along some sides,
/// carries fine teeth: 3 to 8 mm apart and 1.5 to 5 mm deep, one to four
/// pixels of the ceiling camera.
pub fn toothed(rng: &mut ChaCha8Rng) -> Option<Outline> {
    let pitch = rng.random_range(3.0..8.0);
    let depth: f64 = rng.random_range(1.5..5.0_f64).min(pitch);
    if rng.random_bool(0.5) {
        // A gear: teeth all round, or round an arc of it.
        let r = rng.random_range(18.0..42.0);
        let teeth = (TAU * r / pitch).floor().max(6.0) as usize;
        let arc = if rng.random_bool(0.5) {
            teeth
        } else {
            rng.random_range(teeth / 4..=3 * teeth / 4)
        };
        return Some(
            (0..2 * teeth)
                .map(|k| {
                    let t = PI * k as f64 / teeth as f64;
                    let rr = if k % 2 == 1 && k / 2 < arc {
                        r + depth
                    } else {
                        r
                    };
                    [rr * t.cos(), rr * t.sin()]
                })
                .collect(),
        );
    }
    let (w, h) = (rng.random_range(30.0..80.0), rng.random_range(22.0..60.0));
    let base = rectangle([0.0, 0.0], w, h, 0.0);
    // Which edges carry teeth: any of the sixteen subsets but none.
    let toothed_edges: u32 = rng.random_range(1..16);
    let n = base.len();
    let mut out = Vec::new();
    for i in 0..n {
        let (a, b) = (base[i], base[(i + 1) % n]);
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let len = dx.hypot(dy);
        out.push(a);
        if toothed_edges & (1 << i) == 0 || len < pitch {
            continue;
        }
        // Outward normal of a counter-clockwise outline.
        let (nx, ny) = (dy / len, -dx / len);
        let teeth = (len / pitch).floor() as usize;
        for k in 0..teeth {
            let s = (k as f64 + 0.5) / teeth as f64;
            out.push([a[0] + s * dx + depth * nx, a[1] + s * dy + depth * ny]);
            let s = (k as f64 + 1.0) / teeth as f64;
            if k + 1 < teeth {
                out.push([a[0] + s * dx, a[1] + s * dy]);
            }
        }
    }
    Some(out)
}

/// A comb: a bar 15 to 25 mm high with four to eight fingers 55 to 75 mm
/// long, 8 to 14 mm wide and 4 to 9 mm apart (narrower than a 10 mm tip
/// and its clearance): a finger can only be taken along its length, and
/// the comb no way at all where that is wider than b_max (80 to 100 mm
/// across its fingers, most often 80 mm or more along them too).
pub fn slotted(rng: &mut ChaCha8Rng) -> Option<Outline> {
    let fingers = rng.random_range(4..=8);
    let (finger, gap) = (rng.random_range(8.0..14.0), rng.random_range(4.0..9.0));
    let (base, long) = (rng.random_range(15.0..25.0), rng.random_range(55.0..75.0));
    let w = fingers as f64 * finger + (fingers - 1) as f64 * gap;
    if !(80.0..=100.0).contains(&w) {
        return None;
    }
    let mut acc = vec![rectangle([0.0, 0.0], w, base, 0.0)];
    for k in 0..fingers {
        let x = -w / 2.0 + finger / 2.0 + k as f64 * (finger + gap);
        // Overlapping the bar by a millimetre: one plate.
        let f = rectangle([x, base / 2.0 + long / 2.0 - 1.0], finger, long, 0.0);
        acc = vec![single(combine(&acc, &[f], OverlayRule::Union))?];
    }
    acc.pop()
}

/// A broad ellipse or round-ended plate, 84 to 98 mm long and 82 to 98 mm
/// across: wider than the 80 mm the gripper opens every way, so that only
/// points at the very rim, where a tip's strip cuts a short chord, have a
/// pose (a tip shifted to reach past a narrower side finds one: a part
/// only long is graspable across).
pub fn wide(rng: &mut ChaCha8Rng) -> Option<Outline> {
    let long = rng.random_range(84.0..98.0);
    let short = rng.random_range(82.0..98.0_f64).min(long);
    if rng.random_bool(0.5) {
        return Some(ellipse([0.0, 0.0], long / 2.0, short / 2.0, 0.0, 48));
    }
    // A plate with half-disc ends.
    let r = short / 2.0;
    let straight = long / 2.0 - r;
    let mut out = Vec::new();
    for (cx, from) in [(straight, -PI / 2.0), (-straight, PI / 2.0)] {
        for i in 0..=16 {
            let t = from + PI * i as f64 / 16.0;
            out.push([cx + r * t.cos(), r * t.sin()]);
        }
    }
    Some(out)
}

/// A disc or plate crowded with knobs 8 to 14 mm across round its rim,
/// 2 to 8 mm apart: no tip fits between them, and the knobs make it too
/// broad to open round whole (about 80 to 100 mm across the knobs).
pub fn crowded(rng: &mut ChaCha8Rng) -> Option<Outline> {
    let r = rng.random_range(33.0..42.0);
    let knob = rng.random_range(8.0..14.0);
    let gap = rng.random_range(2.0..8.0);
    let n = ((TAU * (r + knob / 2.0)) / (knob + gap)).floor().max(5.0) as usize;
    let mut acc = vec![ellipse(
        [0.0, 0.0],
        r,
        r * rng.random_range(0.7..1.0),
        0.0,
        40,
    )];
    let arc = rng.random_range(0.5..1.0);
    for k in 0..((n as f64 * arc) as usize).max(3) {
        let t = TAU * k as f64 / n as f64;
        let c = [(r + knob * 0.2) * t.cos(), (r + knob * 0.2) * t.sin()];
        let bump = ellipse(c, knob / 2.0, knob / 2.0, 0.0, 16);
        acc = vec![single(combine(&acc, &[bump], OverlayRule::Union))?];
    }
    acc.pop()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn area(o: &Outline) -> f64 {
        let n = o.len();
        (0..n)
            .map(|i| o[i][0] * o[(i + 1) % n][1] - o[(i + 1) % n][0] * o[i][1])
            .sum::<f64>()
            / 2.0
    }

    #[test]
    fn unions_and_differences_are_one_plate_or_none() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (mut made, mut tried) = (0, 0);
        for _ in 0..60 {
            for make in [union, difference, branching] {
                tried += 1;
                if let Some(o) = make(&mut rng) {
                    made += 1;
                    assert!(area(&o).abs() > 50.0, "{o:?}");
                }
            }
        }
        // Most draws are one plate; the rest are drawn again.
        assert!(made * 3 > tried * 2, "{made} of {tried}");
    }

    #[test]
    fn a_difference_is_smaller_than_its_base_and_teeth_add_points() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let cut = (0..20).filter_map(|_| difference(&mut rng)).next().unwrap();
        assert!(area(&cut) < 85.0 * 65.0);
        for _ in 0..10 {
            // A rectangle has 4 corners and a disc 64 points; teeth add
            // two points each.
            let teeth = toothed(&mut rng).unwrap();
            assert!(teeth.len() >= 4 + 6, "{}", teeth.len());
        }
    }
}
