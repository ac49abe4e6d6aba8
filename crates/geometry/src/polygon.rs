use parry2d::shape::{Compound, SharedShape, TriMesh};

use crate::math::{Isometry, Point, Real, Vector};

/// Why a shape is not a part we can grasp.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ShapeError {
    /// Fewer than three distinct vertices.
    #[error("a polygon needs at least 3 distinct vertices, got {0}")]
    TooFewVertices(usize),
    /// A vertex is NaN or infinite.
    #[error("vertex {0} is not a finite number")]
    NotFinite(usize),
    /// Two edges cross.
    #[error("the outline crosses itself: edges {0} and {1} intersect")]
    SelfIntersecting(usize, usize),
    /// Zero area.
    #[error("the outline encloses no area")]
    Degenerate,
    /// Too large for the gripper's world.
    #[error("the part is {width_mm:.1} x {height_mm:.1} mm; it must fit a {max_mm:.0} mm square")]
    TooLarge {
        /// Bounding-box width in mm.
        width_mm: Real,
        /// Bounding-box height in mm.
        height_mm: Real,
        /// Allowed side in mm.
        max_mm: Real,
    },
    /// Too thin to be a plate we model.
    #[error(
        "the part is only {width_mm:.1} mm wide at its narrowest; at least {min_mm:.0} mm is needed"
    )]
    TooSmall {
        /// Smallest width of the convex hull, mm.
        width_mm: Real,
        /// Required, mm.
        min_mm: Real,
    },
    /// The outline encloses a hole (from image loaders).
    #[error("the part has a hole ({0} inner outline(s)); only plates without holes are modelled")]
    Holed(usize),
}

/// Size bounds of a part (design defaults: fits a 10 cm square, at least
/// 1 cm wide).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShapeLimits {
    /// Largest bounding-box side, m (default 0.10).
    pub max_extent_m: Real,
    /// Smallest width of the convex hull, m (default 0.01).
    pub min_width_m: Real,
}

impl Default for ShapeLimits {
    fn default() -> Self {
        Self {
            max_extent_m: 0.10,
            min_width_m: 0.01,
        }
    }
}

/// A simple polygon (no self-crossing, no holes), counter-clockwise, in
/// metres. Construction validates; every `Polygon` is a usable part.
#[derive(Debug, Clone, PartialEq)]
pub struct Polygon {
    points: Vec<Point>,
}

fn cross(a: Vector, b: Vector) -> Real {
    a.x * b.y - a.y * b.x
}

fn segments_cross(p1: Point, p2: Point, q1: Point, q2: Point) -> bool {
    let d1 = cross(p2 - p1, q1 - p1);
    let d2 = cross(p2 - p1, q2 - p1);
    let d3 = cross(q2 - q1, p1 - q1);
    let d4 = cross(q2 - q1, p2 - q1);
    if ((d1 > 0.0 && d2 < 0.0) || (d1 < 0.0 && d2 > 0.0))
        && ((d3 > 0.0 && d4 < 0.0) || (d3 < 0.0 && d4 > 0.0))
    {
        return true;
    }
    // Touching or collinear overlap counts as crossing: the outline would
    // pinch to zero width there.
    let on = |a: Point, b: Point, p: Point, d: Real| {
        d.abs() <= 1e-12
            && p.x >= a.x.min(b.x)
            && p.x <= a.x.max(b.x)
            && p.y >= a.y.min(b.y)
            && p.y <= a.y.max(b.y)
    };
    on(p1, p2, q1, d1) || on(p1, p2, q2, d2) || on(q1, q2, p1, d3) || on(q1, q2, p2, d4)
}

impl Polygon {
    /// Validates an outline (either orientation, closed implicitly) against
    /// the shape rules and `limits`.
    pub fn new(points: Vec<Point>, limits: &ShapeLimits) -> Result<Self, ShapeError> {
        if let Some(i) = points
            .iter()
            .position(|p| !p.x.is_finite() || !p.y.is_finite())
        {
            return Err(ShapeError::NotFinite(i));
        }
        let mut points = points;
        points.dedup_by(|a, b| (*a - *b).norm() < 1e-9);
        if points.len() > 1 && (points[0] - points[points.len() - 1]).norm() < 1e-9 {
            points.pop();
        }
        if points.len() < 3 {
            return Err(ShapeError::TooFewVertices(points.len()));
        }
        let n = points.len();
        for i in 0..n {
            for j in i + 1..n {
                // Neighbouring edges share a vertex by construction.
                if j == i + 1 || (i == 0 && j == n - 1) {
                    continue;
                }
                if segments_cross(
                    points[i],
                    points[(i + 1) % n],
                    points[j],
                    points[(j + 1) % n],
                ) {
                    return Err(ShapeError::SelfIntersecting(i, j));
                }
            }
        }
        let mut polygon = Self { points };
        let area = polygon.signed_area();
        if area.abs() < 1e-10 {
            return Err(ShapeError::Degenerate);
        }
        if area < 0.0 {
            polygon.points.reverse();
        }
        let (lo, hi) = polygon.bounds();
        let size = hi - lo;
        if size.x > limits.max_extent_m + 1e-6 || size.y > limits.max_extent_m + 1e-6 {
            return Err(ShapeError::TooLarge {
                width_mm: size.x * 1e3,
                height_mm: size.y * 1e3,
                max_mm: limits.max_extent_m * 1e3,
            });
        }
        let width = polygon.min_width();
        if width < limits.min_width_m - 1e-6 {
            return Err(ShapeError::TooSmall {
                width_mm: width * 1e3,
                min_mm: limits.min_width_m * 1e3,
            });
        }
        Ok(polygon)
    }

    /// The vertices, counter-clockwise.
    pub fn points(&self) -> &[Point] {
        &self.points
    }

    fn signed_area(&self) -> Real {
        crate::math::signed_area(&self.points)
    }

    /// Area in m^2.
    pub fn area(&self) -> Real {
        self.signed_area().abs()
    }

    /// Centroid (the centre of mass of a uniform plate).
    pub fn centroid(&self) -> Point {
        let n = self.points.len();
        let mut c = Vector::zeros();
        for i in 0..n {
            let (a, b) = (self.points[i].coords, self.points[(i + 1) % n].coords);
            c += (a + b) * cross(a, b);
        }
        Point::from(c / (6.0 * self.signed_area()))
    }

    /// Axis-aligned bounds (min, max).
    pub fn bounds(&self) -> (Point, Point) {
        crate::math::bounds(&self.points)
    }

    /// Smallest width of the convex hull over all directions, m (rotating
    /// calipers over hull edges).
    pub fn min_width(&self) -> Real {
        let hull = parry2d::transformation::convex_hull(&self.points);
        let n = hull.len();
        let mut best = Real::INFINITY;
        for i in 0..n {
            let (a, b) = (hull[i], hull[(i + 1) % n]);
            let Some(dir) = (b - a).try_normalize(1e-12) else {
                continue;
            };
            let far = hull
                .iter()
                .map(|p| cross(dir, p - a).abs())
                .fold(0.0, Real::max);
            best = best.min(far);
        }
        best
    }

    /// Whether `p` lies inside (even-odd rule).
    pub fn contains(&self, p: &Point) -> bool {
        let n = self.points.len();
        let mut inside = false;
        for i in 0..n {
            let (a, b) = (self.points[i], self.points[(i + 1) % n]);
            if (a.y > p.y) != (b.y > p.y) && p.x < a.x + (p.y - a.y) / (b.y - a.y) * (b.x - a.x) {
                inside = !inside;
            }
        }
        inside
    }

    /// The polygon moved by `iso` (rigid, so still valid).
    pub fn transformed(&self, iso: &Isometry) -> Self {
        Self {
            points: self.points.iter().map(|p| iso * p).collect(),
        }
    }

    /// The polygon as convex pieces (ear clipping, then Hertel-Mehlhorn
    /// merging): an exact decomposition for collision tests and physics.
    pub fn convex_pieces(&self) -> Vec<(Isometry, SharedShape)> {
        // A validated simple polygon always triangulates; the fallback to
        // the hull only guards against a numerical failure in parry.
        let compound = TriMesh::from_polygon(self.points.clone())
            .and_then(|mesh| Compound::decompose_trimesh(&mesh));
        match compound {
            Some(c) => c.shapes().to_vec(),
            None => vec![(
                Isometry::identity(),
                SharedShape::convex_hull(&self.points).expect("a valid polygon has a hull"),
            )],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(side: Real) -> Vec<Point> {
        vec![
            Point::new(0.0, 0.0),
            Point::new(side, 0.0),
            Point::new(side, side),
            Point::new(0.0, side),
        ]
    }

    #[test]
    fn a_square_has_the_area_centroid_and_width_of_a_square() {
        let p = Polygon::new(square(0.05), &ShapeLimits::default()).unwrap();
        assert!((p.area() - 0.0025).abs() < 1e-9);
        assert!((p.centroid() - Point::new(0.025, 0.025)).norm() < 1e-7);
        assert!((p.min_width() - 0.05).abs() < 1e-7);
        assert!(p.contains(&Point::new(0.01, 0.04)) && !p.contains(&Point::new(0.06, 0.01)));
    }

    #[test]
    fn clockwise_input_is_turned_counter_clockwise() {
        let mut pts = square(0.05);
        pts.reverse();
        let p = Polygon::new(pts, &ShapeLimits::default()).unwrap();
        assert!(p.signed_area() > 0.0);
    }

    #[test]
    fn bad_shapes_are_named() {
        let limits = ShapeLimits::default();
        let bow_tie = vec![
            Point::new(0.0, 0.0),
            Point::new(0.04, 0.04),
            Point::new(0.04, 0.0),
            Point::new(0.0, 0.04),
        ];
        assert!(matches!(
            Polygon::new(bow_tie, &limits),
            Err(ShapeError::SelfIntersecting(..))
        ));
        let err = Polygon::new(square(0.12), &limits).unwrap_err();
        assert_eq!(
            err.to_string(),
            "the part is 120.0 x 120.0 mm; it must fit a 100 mm square"
        );
        let sliver = vec![
            Point::new(0.0, 0.0),
            Point::new(0.05, 0.0),
            Point::new(0.05, 0.005),
            Point::new(0.0, 0.005),
        ];
        assert!(matches!(
            Polygon::new(sliver, &limits),
            Err(ShapeError::TooSmall { .. })
        ));
        let line = vec![
            Point::new(0.0, 0.0),
            Point::new(0.05, 0.0),
            Point::new(0.02, 0.0),
        ];
        assert!(Polygon::new(line, &limits).is_err());
        assert!(matches!(
            Polygon::new(vec![Point::new(0.0, Real::NAN); 3], &limits),
            Err(ShapeError::NotFinite(0))
        ));
    }

    #[test]
    fn an_l_bracket_decomposes_into_pieces_covering_its_area() {
        let l = vec![
            Point::new(0.0, 0.0),
            Point::new(0.06, 0.0),
            Point::new(0.06, 0.02),
            Point::new(0.02, 0.02),
            Point::new(0.02, 0.06),
            Point::new(0.0, 0.06),
        ];
        let p = Polygon::new(l, &ShapeLimits::default()).unwrap();
        let pieces = p.convex_pieces();
        let area: Real = pieces
            .iter()
            .map(|(_, s)| s.mass_properties(1.0).mass())
            .sum();
        assert!((area - p.area()).abs() < 1e-8, "{area} vs {}", p.area());
        assert!(pieces.len() >= 2);
    }
}
