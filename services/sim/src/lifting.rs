//! Step 3: does the part stay between the tips when lifted?
//!
//! Soft-finger contacts: each tip presses a patch of the part's edge (the
//! contact spread across the closing axis, at least `MIN_PATCH_M`, times
//! the plate thickness). Lifted, the part's weight W loads the patches
//! tangentially (W in all) and, when the centre of mass lies a distance d
//! from the axis through the two patches, twists them by W d about that
//! axis. A patch of normal force N resists a tangential force up to mu N
//! and a torsion up to mu N e, e the mean distance of the patch's points
//! from its centre (uniform pressure). Both together follow the elliptic
//! limit surface (f / mu N)^2 + (tau / mu N e)^2 <= 1, summed over the
//! two patches. N is the settled squeeze's (`closing::settle`): the
//! contact force held over 50 ms after closing, bounded by the grip and
//! the contact's slant, not one step's transient impulse.

use graspline_geometry::math::{Real, Vector};
use serde::Serialize;

use crate::closing::ClosingResult;
use crate::grasp::{GripperSpec, SimConfig};
use crate::objects::Part;

/// Smallest contact patch across the closing axis, m: the tip pads are
/// soft, so even a corner contact presses a couple of millimetres.
pub const MIN_PATCH_M: Real = 0.002;

/// What lifting found.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LiftingResult {
    /// Whether the part stays between the tips.
    pub holds: bool,
    /// Load over capacity on the limit surface (<= 1 holds).
    pub utilisation: Real,
    /// The part's weight, N.
    pub weight_n: Real,
    /// Distance of the centre of mass from the contact axis, m.
    pub com_offset_m: Real,
    /// Weight moment about the contact axis, N m.
    pub moment_nm: Real,
    /// Torsion both patches can hold at this grip, N m.
    pub torsion_capacity_nm: Real,
    /// Tangential force both patches can hold, N.
    pub tangential_capacity_n: Real,
}

/// Mean distance from the centre of a `a` x `b` rectangle's points.
pub fn mean_radius(a: Real, b: Real) -> Real {
    let n = 24;
    let mut sum = 0.0;
    for i in 0..n {
        for j in 0..n {
            let x = (i as Real + 0.5) / n as Real * a - a / 2.0;
            let y = (j as Real + 0.5) / n as Real * b - b / 2.0;
            sum += (x * x + y * y).sqrt();
        }
    }
    sum / (n * n) as Real
}

/// The soft-finger test on the state closing left behind.
pub fn lift(
    part: &Part,
    closing: &ClosingResult,
    _gripper: &GripperSpec,
    config: &SimConfig,
) -> LiftingResult {
    let mu = part.physics.mu_tip;
    let weight_n = part.mass_kg() * config.gravity_m_s2;
    let [a, b] = &closing.contacts;
    let ca = Vector::new(a.centre[0], a.centre[1]);
    let cb = Vector::new(b.centre[0], b.centre[1]);
    let com = Vector::new(closing.object_com[0], closing.object_com[1]);
    let axis = cb - ca;
    let com_offset_m = if axis.norm() > 1e-6 {
        (axis.x * (com - ca).y - axis.y * (com - ca).x).abs() / axis.norm()
    } else {
        (com - ca).norm()
    };
    let moment_nm = weight_n * com_offset_m;
    let e = |c: &crate::closing::TipContact| {
        mean_radius(c.spread_m.max(MIN_PATCH_M), part.physics.thickness_m)
    };
    let tangential_capacity_n = mu * (a.normal_force_n + b.normal_force_n);
    let torsion_capacity_nm = mu * (a.normal_force_n * e(a) + b.normal_force_n * e(b));
    // A part touched by one tip only is not held at all.
    let gripped = a.normal_force_n > 1e-3 && b.normal_force_n > 1e-3;
    let utilisation = if gripped {
        ((weight_n / tangential_capacity_n).powi(2) + (moment_nm / torsion_capacity_nm).powi(2))
            .sqrt()
    } else {
        Real::INFINITY
    };
    LiftingResult {
        holds: utilisation <= 1.0,
        utilisation,
        weight_n,
        com_offset_m,
        moment_nm,
        torsion_capacity_nm,
        tangential_capacity_n,
    }
}
