//! The outcome split over random grasps on the default object set: the
//! check that every failure cause and success occur often enough to learn.

use graspline_geometry::math::Point;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::grasp::{Grasp, GraspReport, GripperSpec, Outcome, SimConfig, simulate};
use crate::objects::Part;

/// A uniformly random point of `part`'s area (rejection sampling in its
/// bounding box).
pub fn random_point(part: &Part, rng: &mut ChaCha8Rng) -> Point {
    let (lo, hi) = part.polygon.bounds();
    loop {
        let p = Point::new(rng.random_range(lo.x..=hi.x), rng.random_range(lo.y..=hi.y));
        if part.polygon.contains(&p) {
            return p;
        }
    }
}

/// A random grasp: p on the part, theta in [0, pi), t in [-1, 1] cm, the
/// gripper opened fully (b = b_max): lowering then fails exactly where no
/// opening would do, which is the Lowering stage's drop reason. t spans
/// half of Lowering's search range: near its ends a tip mostly lands on
/// the part, a pose the Lowering search would never pick.
pub fn random_grasp(part: &Part, gripper: &GripperSpec, rng: &mut ChaCha8Rng) -> Grasp {
    let p = random_point(part, rng);
    Grasp {
        point: [p.x, p.y],
        theta_rad: rng.random_range(0.0..std::f32::consts::PI),
        b_m: gripper.geometry.b_max_m,
        t_m: rng.random_range(-0.01..=0.01),
    }
}

/// Shares of each outcome.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Split {
    /// No collision-free lowering.
    pub collision: f64,
    /// Pushed out while closing.
    pub pushed_out: f64,
    /// Slipped while lifting.
    pub slipped: f64,
    /// Held.
    pub success: f64,
}

impl Split {
    /// Shares from outcome counts.
    pub fn from_outcomes(outcomes: &[Outcome]) -> Self {
        let n = outcomes.len().max(1) as f64;
        let share = |o| outcomes.iter().filter(|&&x| x == o).count() as f64 / n;
        Self {
            collision: share(Outcome::Collision),
            pushed_out: share(Outcome::PushedOut),
            slipped: share(Outcome::Slipped),
            success: share(Outcome::Success),
        }
    }

    /// The smallest share.
    pub fn min(&self) -> f64 {
        self.collision
            .min(self.pushed_out)
            .min(self.slipped)
            .min(self.success)
    }
}

/// Outcome of grasp `i` of the calibration run: the part cycles through
/// `parts`, the grasp is drawn from a generator seeded by (seed, i), so any
/// split of the work over threads gives the same answers.
pub fn calibration_outcome(
    parts: &[Part],
    i: usize,
    seed: u64,
    gripper: &GripperSpec,
    config: &SimConfig,
) -> Outcome {
    calibration_report(parts, i, seed, gripper, config).outcome
}

/// Everything the simulator found of [`calibration_outcome`]'s grasp.
pub fn calibration_report(
    parts: &[Part],
    i: usize,
    seed: u64,
    gripper: &GripperSpec,
    config: &SimConfig,
) -> GraspReport {
    let part = &parts[i % parts.len()];
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ (i as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15));
    let grasp = random_grasp(part, gripper, &mut rng);
    simulate(part, &grasp, gripper, config)
}

/// The settled squeeze over the grasps that reach Lifting: both tips'
/// normal forces together, as a multiple of twice the grip force (1 on
/// flat faces across the axis; a slanted edge raises it by the geometry).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SqueezeSpread {
    /// Grasps that reached Lifting.
    pub grasps: usize,
    /// Median multiple.
    pub p50: f64,
    /// 90th percentile.
    pub p90: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Largest.
    pub max: f64,
}

impl SqueezeSpread {
    /// The spread over `reports`, at grip force `grip_n` per tip.
    pub fn of(reports: &[GraspReport], grip_n: f32) -> Self {
        let mut k: Vec<f64> = reports
            .iter()
            .filter(|r| r.lifting.is_some())
            .filter_map(|r| r.closing.as_ref())
            .map(|c| {
                f64::from(c.contacts[0].normal_force_n + c.contacts[1].normal_force_n)
                    / f64::from(2.0 * grip_n)
            })
            .collect();
        k.sort_by(f64::total_cmp);
        let at = |p: f64| {
            k.get(((k.len().max(1) - 1) as f64 * p).round() as usize)
                .copied()
                .unwrap_or(f64::NAN)
        };
        Self {
            grasps: k.len(),
            p50: at(0.5),
            p90: at(0.9),
            p99: at(0.99),
            max: k.last().copied().unwrap_or(f64::NAN),
        }
    }
}
