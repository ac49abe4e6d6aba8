//! The one set of math aliases (f32, like rapier and parry).

/// Scalar type.
pub type Real = f32;
/// A point in the table plane, metres.
pub type Point = nalgebra::Point2<Real>;
/// A vector in the table plane, metres.
pub type Vector = nalgebra::Vector2<Real>;
/// A rigid motion of the plane.
pub type Isometry = nalgebra::Isometry2<Real>;

/// Unit vector at angle `theta_rad`.
pub fn unit(theta_rad: Real) -> Vector {
    Vector::new(theta_rad.cos(), theta_rad.sin())
}

/// Signed area of a closed outline (positive when counter-clockwise), m^2.
pub fn signed_area(points: &[Point]) -> Real {
    let n = points.len();
    (0..n)
        .map(|i| {
            let (a, b) = (points[i], points[(i + 1) % n]);
            a.x * b.y - a.y * b.x
        })
        .sum::<Real>()
        / 2.0
}

/// The smallest axis-aligned box around `points` (min, max corners);
/// inside out (infinite) for none.
pub fn bounds(points: &[Point]) -> (Point, Point) {
    let far = Point::new(Real::INFINITY, Real::INFINITY);
    points
        .iter()
        .fold((far, -far), |(lo, hi), p| (lo.inf(p), hi.sup(p)))
}
