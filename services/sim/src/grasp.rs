//! One grasp and what happens to it: the parameters, the gripper, and the
//! outcome of the three steps with the numbers that decided it.

use graspline_geometry::math::{Point, Real, unit};
use graspline_geometry::{GripperGeometry, GripperPose2};
use serde::Serialize;

use crate::closing::{self, ClosingResult};
use crate::lifting::{self, LiftingResult};
use crate::lowering::{self, LoweringResult};
use crate::objects::Part;

/// Grasp parameters (p, theta, b, t); p in the part's frame, metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Grasp {
    /// Grasp point p, m.
    pub point: [Real; 2],
    /// Closing-axis angle theta, rad.
    pub theta_rad: Real,
    /// Opening width b, m.
    pub b_m: Real,
    /// Translation t along the closing axis, m.
    pub t_m: Real,
}

impl Grasp {
    /// Where the gripper stands: centre p + t u(theta).
    pub fn pose(&self) -> GripperPose2 {
        let p = Point::new(self.point[0], self.point[1]);
        GripperPose2 {
            centre: p + unit(self.theta_rad) * self.t_m,
            theta_rad: self.theta_rad,
            b_m: self.b_m,
        }
    }
}

/// The gripper: tip geometry and actuation (design defaults: a light
/// pneumatic gripper pressing 2 N per tip).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GripperSpec {
    /// Tip geometry.
    pub geometry: GripperGeometry,
    /// Grip force limit per tip, N (default 2).
    pub force_n: Real,
    /// Closing speed of each tip while free, m/s (default 0.1).
    pub close_speed_m_s: Real,
    /// Mass of one tip, kg (default 0.02).
    pub tip_mass_kg: Real,
    /// Clearance the open tips keep from the part while lowered, m
    /// (default [`graspline_proto::DEFAULT_CLEARANCE_M`]): the lowering
    /// truth judges the exact outline grown by it.
    pub clearance_m: Real,
}

impl Default for GripperSpec {
    fn default() -> Self {
        Self {
            geometry: GripperGeometry::default(),
            force_n: 2.0,
            close_speed_m_s: 0.1,
            tip_mass_kg: 0.02,
            clearance_m: graspline_proto::DEFAULT_CLEARANCE_M,
        }
    }
}

/// Integration settings of the closing simulation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SimConfig {
    /// Time step, s (default 1/500).
    pub dt_s: Real,
    /// Longest simulated closing, s (default 1.5).
    pub max_time_s: Real,
    /// About how many points sample the part's area for table friction
    /// (default 200).
    pub friction_samples: usize,
    /// Standard gravity, m/s^2.
    pub gravity_m_s2: Real,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            dt_s: 1.0 / 500.0,
            max_time_s: 1.5,
            friction_samples: 200,
            gravity_m_s2: 9.81,
        }
    }
}

/// How a grasp ends.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// Lowering failed: the open tips touch the part.
    Collision,
    /// Closing failed: the tips closed on nothing.
    PushedOut,
    /// Lifting failed: the part slips out.
    Slipped,
    /// All three steps passed.
    Success,
}

/// Everything the simulator found out about one grasp.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GraspReport {
    /// The first failing step, or success.
    pub outcome: Outcome,
    /// Step 1.
    pub lowering: LoweringResult,
    /// Step 2, if lowering passed.
    pub closing: Option<ClosingResult>,
    /// Step 3, if closing passed.
    pub lifting: Option<LiftingResult>,
}

/// Simulates `grasp` on `part` through all three steps, stopping at the
/// first that fails.
pub fn simulate(
    part: &Part,
    grasp: &Grasp,
    gripper: &GripperSpec,
    config: &SimConfig,
) -> GraspReport {
    let lowering = lowering::lower(part, grasp, gripper);
    if lowering.collides {
        return GraspReport {
            outcome: Outcome::Collision,
            lowering,
            closing: None,
            lifting: None,
        };
    }
    let closing = closing::close(part, grasp, gripper, config);
    if closing.pushed_out {
        return GraspReport {
            outcome: Outcome::PushedOut,
            lowering,
            closing: Some(closing),
            lifting: None,
        };
    }
    let lifting = lifting::lift(part, &closing, gripper, config);
    GraspReport {
        outcome: if lifting.holds {
            Outcome::Success
        } else {
            Outcome::Slipped
        },
        lowering,
        closing: Some(closing),
        lifting: Some(lifting),
    }
}
