//! Procedural part families, seeded and reproducible: each part fits the
//! 10 x 10 cm square and is at least 1 cm wide (`ShapeLimits::default`).

use std::f32::consts::{PI, TAU};

use graspline_geometry::math::{Isometry, Point, Real};
use graspline_geometry::{Polygon, ShapeLimits};
use graspline_proto::{Material, PhysicalParams};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::shapes;

/// A family of part outlines.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Family {
    /// Rectangles, square to 1:3.
    Rectangle,
    /// Bars, 1:3 to 1:8.
    Bar,
    /// Ellipses.
    Ellipse,
    /// L brackets.
    LBracket,
    /// T brackets.
    TBracket,
    /// U brackets.
    UBracket,
    /// Crosses.
    Cross,
    /// Stars with 4 to 7 points.
    Star,
    /// Triangles.
    Triangle,
    /// Random convex blobs.
    ConvexBlob,
    /// Random concave blobs.
    ConcaveBlob,
    /// Irregular stars: every tip and notch at its own radius and angle.
    RandomStar,
    /// Thin-limbed, branching plates: strokes 6-12 mm wide, forked.
    Branching,
    /// Unions of two to four rectangles and ellipses.
    Union,
    /// Smooth closed splines through random points (silhouettes).
    Spline,
    /// Rectangles and ellipses with bites and slots cut from the edge.
    Difference,
    /// Rectangles and discs with fine teeth, 3-8 mm apart.
    Toothed,
    /// Plates with combs of slots narrower than a tip.
    Slotted,
    /// Long parts, 84-98 mm: wider than b_max along their length.
    Wide,
    /// Discs crowded with knobs round the rim, closer than a tip.
    Crowded,
}

impl Family {
    /// Every family, in a fixed order: the training ones, the held out,
    /// then those made to fail at Lowering.
    pub const ALL: [Family; 20] = {
        let mut all = [Family::Rectangle; 20];
        let (t, h) = (Family::TRAINING.len(), Family::HELD_OUT.len());
        let mut i = 0;
        while i < all.len() {
            all[i] = if i < t {
                Family::TRAINING[i]
            } else if i < t + h {
                Family::HELD_OUT[i - t]
            } else {
                Family::REACH[i - t - h]
            };
            i += 1;
        }
        all
    };

    /// The families the networks train on: the drafted ones, and three
    /// kinds unlike them (irregular stars, thin limbs, unions).
    pub const TRAINING: [Family; 14] = [
        Family::Rectangle,
        Family::Bar,
        Family::Ellipse,
        Family::LBracket,
        Family::TBracket,
        Family::UBracket,
        Family::Cross,
        Family::Star,
        Family::Triangle,
        Family::ConvexBlob,
        Family::ConcaveBlob,
        Family::RandomStar,
        Family::Branching,
        Family::Union,
    ];

    /// Families no network sees in training, to score them on parts of a
    /// kind they never met: smooth silhouettes, cut-outs, fine teeth.
    pub const HELD_OUT: [Family; 3] = [Family::Spline, Family::Difference, Family::Toothed];

    /// Families made so that many candidates fail at Lowering (the demo
    /// shows every step's reason): slots narrower than a tip, parts wider
    /// than b_max along an axis, outlines crowded with knobs. No network
    /// trained on them.
    pub const REACH: [Family; 3] = [Family::Slotted, Family::Wide, Family::Crowded];

    /// The snake-case name, as in manifests and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Family::Rectangle => "rectangle",
            Family::Bar => "bar",
            Family::Ellipse => "ellipse",
            Family::LBracket => "l_bracket",
            Family::TBracket => "t_bracket",
            Family::UBracket => "u_bracket",
            Family::Cross => "cross",
            Family::Star => "star",
            Family::Triangle => "triangle",
            Family::ConvexBlob => "convex_blob",
            Family::ConcaveBlob => "concave_blob",
            Family::RandomStar => "random_star",
            Family::Branching => "branching",
            Family::Union => "union",
            Family::Spline => "spline",
            Family::Difference => "difference",
            Family::Toothed => "toothed",
            Family::Slotted => "slotted",
            Family::Wide => "wide",
            Family::Crowded => "crowded",
        }
    }
}

/// Which families a set of parts is drawn from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Families {
    /// The training families ([`Family::TRAINING`]).
    #[default]
    Training,
    /// The held-out families ([`Family::HELD_OUT`]).
    HeldOut,
    /// The families made to fail at Lowering ([`Family::REACH`]).
    Reach,
    /// Every family.
    All,
}

impl Families {
    /// The families, in their fixed order.
    pub fn list(self) -> &'static [Family] {
        match self {
            Families::Training => &Family::TRAINING,
            Families::HeldOut => &Family::HELD_OUT,
            Families::Reach => &Family::REACH,
            Families::All => &Family::ALL,
        }
    }
}

impl std::str::FromStr for Families {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "training" => Ok(Families::Training),
            "held-out" => Ok(Families::HeldOut),
            "reach" => Ok(Families::Reach),
            "all" => Ok(Families::All),
            other => Err(format!(
                "unknown families {other:?}: training, held-out, reach or all"
            )),
        }
    }
}

/// A part to grasp: its outline in metres (object frame) and its physics.
#[derive(Debug, Clone)]
pub struct Part {
    /// Which family made it (None for loaded parts).
    pub family: Option<Family>,
    /// The outline.
    pub polygon: Polygon,
    /// Material, thickness, friction.
    pub physics: PhysicalParams,
}

impl Part {
    /// Mass in kg of the uniform plate.
    pub fn mass_kg(&self) -> Real {
        self.polygon.area() * self.physics.thickness_m * self.physics.density_kg_m3
    }
}

fn rect(w: Real, h: Real) -> Vec<Point> {
    let (x, y) = (w / 2.0, h / 2.0);
    vec![
        Point::new(-x, -y),
        Point::new(x, -y),
        Point::new(x, y),
        Point::new(-x, y),
    ]
}

/// Outline of an orthogonal polygon from (x, y) corners in cm.
fn cm(points: &[(Real, Real)]) -> Vec<Point> {
    points
        .iter()
        .map(|&(x, y)| Point::new(x / 100.0, y / 100.0))
        .collect()
}

/// A family's outline from `rng`, m (`None`: the draw is not one plate).
fn outline(family: Family, rng: &mut ChaCha8Rng) -> Option<Vec<Point>> {
    let mm = |o: Option<shapes::Outline>| {
        o.map(|o| {
            o.into_iter()
                .map(|[x, y]| Point::new(x as Real / 1000.0, y as Real / 1000.0))
                .collect()
        })
    };
    Some(match family {
        Family::RandomStar => return mm(shapes::random_star(rng)),
        Family::Branching => return mm(shapes::branching(rng)),
        Family::Union => return mm(shapes::union(rng)),
        Family::Spline => return mm(shapes::spline(rng)),
        Family::Difference => return mm(shapes::difference(rng)),
        Family::Toothed => return mm(shapes::toothed(rng)),
        Family::Slotted => return mm(shapes::slotted(rng)),
        Family::Wide => return mm(shapes::wide(rng)),
        Family::Crowded => return mm(shapes::crowded(rng)),
        Family::Rectangle => {
            let w = rng.random_range(1.5..5.0);
            let h = w * rng.random_range(1.0..2.5_f32);
            rect(w / 100.0, h.min(8.0) / 100.0)
        }
        Family::Bar => {
            let w = rng.random_range(1.2..2.0);
            let h = (w * rng.random_range(3.0..8.0_f32)).min(9.5);
            rect(w / 100.0, h / 100.0)
        }
        Family::Ellipse => {
            let a: Real = rng.random_range(1.0..4.0) / 100.0;
            let b = (a * rng.random_range(0.3..1.0_f32)).max(0.0055);
            (0..40)
                .map(|i| {
                    let t = TAU * i as Real / 40.0;
                    Point::new(a * t.cos(), b * t.sin())
                })
                .collect()
        }
        Family::LBracket => {
            let (w, h) = (rng.random_range(3.0..7.0), rng.random_range(3.0..7.0));
            let (a, b) = (rng.random_range(1.0..2.5), rng.random_range(1.0..2.5));
            cm(&[(0.0, 0.0), (w, 0.0), (w, a), (b, a), (b, h), (0.0, h)])
        }
        Family::TBracket => {
            let (w, h) = (rng.random_range(4.0..7.0), rng.random_range(3.0..7.0));
            let (bar, stem) = (rng.random_range(1.0..2.5), rng.random_range(1.0..2.5));
            let (l, r) = ((w - stem) / 2.0, (w + stem) / 2.0);
            cm(&[
                (0.0, 0.0),
                (w, 0.0),
                (w, bar),
                (r, bar),
                (r, h),
                (l, h),
                (l, bar),
                (0.0, bar),
            ])
        }
        Family::UBracket => {
            let (w, h) = (rng.random_range(4.0..7.0), rng.random_range(3.0..7.0));
            let (base, arm) = (rng.random_range(1.0..2.0), rng.random_range(1.0..1.8));
            cm(&[
                (0.0, 0.0),
                (w, 0.0),
                (w, h),
                (w - arm, h),
                (w - arm, base),
                (arm, base),
                (arm, h),
                (0.0, h),
            ])
        }
        Family::Cross => {
            let s = rng.random_range(4.0..7.0);
            let a = rng.random_range(1.2..2.5_f32).min(s / 2.0);
            let (l, r) = ((s - a) / 2.0, (s + a) / 2.0);
            cm(&[
                (l, 0.0),
                (r, 0.0),
                (r, l),
                (s, l),
                (s, r),
                (r, r),
                (r, s),
                (l, s),
                (l, r),
                (0.0, r),
                (0.0, l),
                (l, l),
            ])
        }
        Family::Star => {
            let k = rng.random_range(4..=7);
            let outer = rng.random_range(2.0..4.0) / 100.0;
            let inner = outer * rng.random_range(0.45..0.7);
            (0..2 * k)
                .map(|i| {
                    let t = PI * i as Real / k as Real;
                    let r = if i % 2 == 0 { outer } else { inner };
                    Point::new(r * t.cos(), r * t.sin())
                })
                .collect()
        }
        Family::Triangle => {
            let base = rng.random_range(3.0..8.0);
            let h = rng.random_range(2.5..7.0);
            let apex = rng.random_range(-0.3..1.3_f32) * base;
            cm(&[(0.0, 0.0), (base, 0.0), (apex.clamp(0.0, base), h)])
        }
        Family::ConvexBlob => {
            let r = rng.random_range(1.5..4.0) / 100.0;
            let pts: Vec<Point> = (0..24)
                .map(|_| {
                    let t = rng.random_range(0.0..TAU);
                    let rr = r * rng.random_range(0.6..1.0_f32);
                    Point::new(rr * t.cos(), rr * t.sin() * rng.random_range(0.6..1.0_f32))
                })
                .collect();
            parry2d::transformation::convex_hull(&pts)
        }
        Family::ConcaveBlob => {
            let r = rng.random_range(2.5..4.0) / 100.0;
            let n = 18;
            let lobes = rng.random_range(2..5) as Real;
            let phase = rng.random_range(0.0..TAU);
            let depth = rng.random_range(0.2..0.4);
            (0..n)
                .map(|i| {
                    let t = TAU * i as Real / n as Real;
                    let rr = r
                        * (1.0 - depth * (0.5 + 0.5 * (lobes * t + phase).cos()))
                        * rng.random_range(0.9..1.0_f32);
                    Point::new(rr * t.cos(), rr * t.sin())
                })
                .collect()
        }
    })
}

/// One part of `family` from `rng`, centred on its centroid and turned by a
/// random angle. Draws again (a bounded number of times) if a draw breaks
/// the shape limits, so every returned part is valid.
pub fn generate(family: Family, material: Material, rng: &mut ChaCha8Rng) -> Part {
    let limits = ShapeLimits::default();
    for _ in 0..100 {
        let turn = rng.random_range(0.0..TAU);
        let Some(raw) = outline(family, rng) else {
            continue;
        };
        let Ok(p) = Polygon::new(raw, &limits) else {
            continue;
        };
        let c = p.centroid();
        // The families built broad fill the 10 cm box near their own
        // axes only (a 95 mm comb turned 45 degrees is 130 mm across):
        // turned at random, or else as drawn (whoever places them turns
        // them again). Other families keep their one turn, and so their
        // draws and the datasets made of them.
        let turns: &[Real] = if Family::REACH.contains(&family) {
            &[turn, 0.0]
        } else {
            &[turn]
        };
        for &turn in turns {
            let centred =
                p.transformed(&(Isometry::rotation(turn) * Isometry::translation(-c.x, -c.y)));
            // Turning can push a long part past the 10 cm box: check again.
            if let Ok(p) = Polygon::new(centred.points().to_vec(), &limits) {
                return Part {
                    family: Some(family),
                    polygon: p,
                    physics: PhysicalParams::preset(material),
                };
            }
        }
    }
    // Every family's ranges are chosen so that almost every draw is valid.
    unreachable!("no valid {family:?} in 100 draws")
}

/// The materials of the default object set, and so of every dataset the
/// networks were trained on.
pub const MATERIALS: [Material; 3] = [Material::Steel, Material::Aluminium, Material::Plastic];

/// The densities the default object set's parts have, kg/m^3, least and
/// most: at the 5 mm of every part, the weights per area the networks know.
pub fn density_range() -> (f32, f32) {
    MATERIALS
        .iter()
        .map(|&m| PhysicalParams::preset(m).density_kg_m3)
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), d| {
            (lo.min(d), hi.max(d))
        })
}

/// The default object set: `n` parts cycling through the training
/// families and the three material presets ([`MATERIALS`]), from `seed`.
pub fn default_set(n: usize, seed: u64) -> Vec<Part> {
    set_of(Families::Training, n, seed)
}

/// `n` parts cycling through `families` and the three material presets,
/// from `seed`.
pub fn set_of(families: Families, n: usize, seed: u64) -> Vec<Part> {
    parts(families, seed).take(n).collect()
}

/// The parts of [`set_of`], one at a time and without end: a day's feed
/// need not hold its parts all at once.
pub fn parts(families: Families, seed: u64) -> impl Iterator<Item = Part> + Send {
    let list = families.list();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..).map(move |i| {
        generate(
            list[i % list.len()],
            MATERIALS[(i / list.len()) % MATERIALS.len()],
            &mut rng,
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_family_makes_valid_parts_reproducibly() {
        let a = default_set(44, 7);
        let b = default_set(44, 7);
        for (x, y) in a.iter().zip(&b) {
            assert_eq!(x.polygon, y.polygon);
            let (lo, hi) = x.polygon.bounds();
            assert!((hi - lo).max() <= 0.1 + 1e-6);
            assert!(x.polygon.min_width() >= 0.01 - 1e-6);
            assert!(x.polygon.centroid().coords.norm() < 1e-5);
        }
        assert_ne!(a[0].polygon, default_set(1, 8)[0].polygon);
    }

    #[test]
    fn the_broad_families_draw_a_valid_part_every_time() {
        // A broad family that fits the box only near its axes once ran out
        // of draws now and then, which ended the source that streamed it.
        for family in Family::REACH {
            let mut rng = ChaCha8Rng::seed_from_u64(11);
            for _ in 0..300 {
                let part = generate(family, Material::Steel, &mut rng);
                let (lo, hi) = part.polygon.bounds();
                assert!((hi - lo).max() <= 0.1 + 1e-6, "{family:?}");
            }
        }
    }

    #[test]
    fn every_family_of_every_set_makes_valid_parts_and_the_sets_are_disjoint() {
        for families in [
            Families::Training,
            Families::HeldOut,
            Families::Reach,
            Families::All,
        ] {
            let set = set_of(families, 3 * families.list().len(), 11);
            for (i, p) in set.iter().enumerate() {
                let f = families.list()[i % families.list().len()];
                assert_eq!(p.family, Some(f));
                let (lo, hi) = p.polygon.bounds();
                assert!((hi - lo).max() <= 0.1 + 1e-6, "{f:?}");
                assert!(p.polygon.min_width() >= 0.01 - 1e-6, "{f:?}");
            }
        }
        assert!(
            Family::TRAINING
                .iter()
                .all(|f| !Family::HELD_OUT.contains(f))
        );
        assert!(
            Family::REACH
                .iter()
                .all(|f| !Family::TRAINING.contains(f) && !Family::HELD_OUT.contains(f))
        );
        assert_eq!(
            Family::TRAINING.len() + Family::HELD_OUT.len() + Family::REACH.len(),
            Family::ALL.len()
        );
        assert_eq!("held-out".parse::<Families>(), Ok(Families::HeldOut));
    }

    #[test]
    fn the_set_spans_the_materials_and_density_range_it_names() {
        let set = default_set(3 * Family::TRAINING.len(), 1);
        let densities: Vec<f32> = set.iter().map(|p| p.physics.density_kg_m3).collect();
        let (lo, hi) = density_range();
        assert_eq!((lo, hi), (1200.0, 7850.0));
        assert!(densities.contains(&lo) && densities.contains(&hi));
        assert!(densities.iter().all(|d| (lo..=hi).contains(d)));
    }
}

#[cfg(test)]
mod pieces_tests {
    use super::*;

    /// The physics and the overlap test see the convex pieces; the camera
    /// sees the polygon: they must be the same plate.
    #[test]
    fn every_part_s_convex_pieces_cover_its_area_and_no_more_than_a_few_per_cent_beyond() {
        for seed in [1, 2, 0x6f76_6572_616c_6c01] {
            for (i, p) in set_of(Families::All, 3 * Family::ALL.len(), seed)
                .iter()
                .enumerate()
            {
                let pieces: f32 = p
                    .polygon
                    .convex_pieces()
                    .iter()
                    .map(|(_, s)| s.mass_properties(1.0).mass())
                    .sum();
                let area = p.polygon.area();
                // parry's decomposition drops slivers of up to 0.2 % and
                // on some brackets overlaps its pieces by a few per cent
                // (more mass, the same outline); it never leaves part out.
                assert!(
                    pieces > 0.99 * area && pieces < 1.06 * area,
                    "seed {seed} part {i} ({:?}): pieces {pieces} m^2, polygon {area} m^2",
                    p.family
                );
            }
        }
    }
}
