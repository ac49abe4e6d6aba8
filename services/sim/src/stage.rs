//! The simulator as a stage: the ground-truth twin of any learned step.
//! Given a candidate as it enters a step, it returns what truly happens in
//! that step, as the pipeline's messages, so it can stand in for the
//! learned stage in the running pipeline.
//!
//! It is stateless per call: the lifting step re-simulates closing from
//! the candidate's pose (deterministic), so any instance can answer any
//! candidate and a replayed candidate gets the same answer.

use std::collections::HashMap;

use graspline_camera::{CeilingCamera, GripperView};
use graspline_geometry::math::{Isometry, Point, Real, unit};
use graspline_proto::{
    AcceptedGrasp, Candidate, CandidateId, DropEvent, Evidence, GripperPose, ImageError, ObjectId,
    ObjectImage, ReasonCode, Stage,
};

use crate::closing::{self, ClosingResult};
use crate::grasp::{Grasp, GripperSpec, SimConfig};
use crate::lifting;
use crate::objects::Part;

/// A part as the ceiling camera sees it: outline and physics in image
/// metres (see `graspline_camera` for the frame).
#[derive(Debug, Clone)]
pub struct PlacedPart {
    /// The part, already moved into the image frame.
    pub part: Part,
    /// The camera that sees it.
    pub camera: CeilingCamera,
}

impl PlacedPart {
    /// `part` (in its own frame) placed by `placement` under `camera`.
    pub fn new(part: &Part, placement: &Isometry, camera: CeilingCamera) -> Self {
        let mut placed = part.clone();
        placed.polygon = part.polygon.transformed(placement);
        Self {
            part: placed,
            camera,
        }
    }

    /// The ceiling image message of this part, for a gripper of `tips`
    /// keeping `clearance_m` from it.
    pub fn object_image(
        &self,
        id: ObjectId,
        clearance_m: Real,
        tips: graspline_proto::TipGeometry,
    ) -> Result<ObjectImage, ImageError> {
        Ok(ObjectImage {
            object_id: id,
            m_per_px: self.camera.m_per_px,
            mask: self
                .camera
                .render(&self.part.polygon, &Isometry::identity())?,
            physics: self.part.physics,
            clearance_m,
            tips,
        })
    }
}

/// What the twin says about a candidate at one step (the pipeline's
/// common stage answer).
pub use graspline_proto::Verdict;

/// The grid of the lowering search over angle and translation; at each
/// grid pose the smallest collision-free opening is found exactly
/// (`GripperGeometry::smallest_free_opening`), not on a grid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoweringGrid {
    /// Angle step, rad (default 5 degrees over [0, pi)).
    pub theta_step_rad: Real,
    /// Translation step, m (default 2.5 mm over [-2, 2] cm).
    pub t_step_m: Real,
    /// Largest |t|, m (default 0.02).
    pub t_max_m: Real,
}

impl Default for LoweringGrid {
    fn default() -> Self {
        Self {
            theta_step_rad: 5f32.to_radians(),
            t_step_m: 0.0025,
            t_max_m: 0.02,
        }
    }
}

/// The ground-truth twin of every step.
#[derive(Debug, Clone, Default)]
pub struct GroundTruth {
    parts: HashMap<ObjectId, PlacedPart>,
    /// The gripper simulated.
    pub gripper: GripperSpec,
    /// Integration settings.
    pub config: SimConfig,
    /// The gripper-camera view of the images it makes.
    pub view: GripperView,
    /// The lowering search grid.
    pub grid: LoweringGrid,
}

fn evidence(stage: Stage, items: &[(&str, Real)]) -> Vec<Evidence> {
    items
        .iter()
        .map(|&(name, value)| Evidence {
            stage,
            name: name.to_owned(),
            value,
        })
        .collect()
}

fn drop_event(
    c: &Candidate,
    stage: Stage,
    reason: ReasonCode,
    detail: String,
    numbers: Vec<Evidence>,
) -> DropEvent {
    DropEvent {
        id: c.id,
        of: c.of,
        stage,
        reason,
        detail,
        evidence: numbers,
    }
}

impl GroundTruth {
    /// Registers the part behind `id`.
    pub fn insert(&mut self, id: ObjectId, part: PlacedPart) {
        self.parts.insert(id, part);
    }

    /// Forgets the part behind `id`.
    pub fn remove(&mut self, id: ObjectId) {
        self.parts.remove(&id);
    }

    fn part(&self, id: CandidateId) -> Option<&PlacedPart> {
        self.parts.get(&id.object)
    }

    fn grasp(placed: &PlacedPart, c: &Candidate, pose: &GripperPose) -> Grasp {
        let p = placed.camera.px_to_m(c.point_px);
        Grasp {
            point: [p.x, p.y],
            theta_rad: pose.theta_rad,
            b_m: pose.b_m,
            t_m: pose.t_m,
        }
    }

    /// The gripper simulated for `c`: the tips and the grip force per tip
    /// the candidate carries (a cell's gripper, not the design one), at
    /// this twin's closing speed.
    fn gripper_for(&self, c: &Candidate) -> GripperSpec {
        GripperSpec {
            geometry: c.tips.into(),
            force_n: c.physics.grip_force_n,
            ..self.gripper
        }
    }

    fn invalid(c: &Candidate, stage: Stage, what: &str) -> Verdict {
        Verdict::invalid(c, stage, what)
    }

    /// Step 1: with a pose on the candidate, whether those open tips touch
    /// the part; without one, the search for the smallest collision-free
    /// opening over the angle and translation grid.
    pub fn lowering(&self, c: &Candidate) -> Verdict {
        let Some(placed) = self.part(c.id) else {
            return Self::invalid(c, Stage::Lowering, "unknown object to the simulator");
        };
        if let Some(why) = graspline_proto::clearance_problem(c.clearance_m) {
            return Self::invalid(c, Stage::Lowering, &why);
        }
        if let Some(why) = c.tips.problem() {
            return Self::invalid(c, Stage::Lowering, &why);
        }
        // The candidate's clearance, kept from the exact outline.
        let clearance = c.clearance_m;
        let geo = &self.gripper_for(c).geometry;
        let pieces = placed.part.polygon.convex_pieces();
        let p = placed.camera.px_to_m(c.point_px);
        let overlap = |theta: Real, b: Real, t: Real| {
            let pose = graspline_geometry::GripperPose2 {
                centre: p + unit(theta) * t,
                theta_rad: theta,
                b_m: b,
            };
            geo.overlap_with_clearance(&pieces, &pose, clearance)
        };
        if let Some(pose) = c.pose {
            let area = overlap(pose.theta_rad, pose.b_m, pose.t_m);
            let free = (area <= graspline_geometry::TOUCH_M2).then_some(pose);
            return self.lowering_verdict(placed, &pieces, c, free, area);
        }
        let g = &self.grid;
        let thetas: Vec<Real> = (0..)
            .map(|i| i as Real * g.theta_step_rad)
            .take_while(|&th| th < std::f32::consts::PI)
            .collect();
        let steps = (g.t_max_m / g.t_step_m).round() as i32;
        let ts: Vec<Real> = (-steps..=steps).map(|i| i as Real * g.t_step_m).collect();
        // Exact smallest opening per (theta, t); the best over the grid.
        let mut best: Option<GripperPose> = None;
        for &theta in &thetas {
            for &t in &ts {
                // The candidate stays between the tips: b >= 2 |t|.
                if let Some(b) = geo.smallest_free_opening_with_clearance(
                    &pieces,
                    p + unit(theta) * t,
                    theta,
                    2.0 * t.abs(),
                    clearance,
                ) && best.is_none_or(|pose| b < pose.b_m)
                {
                    best = Some(GripperPose {
                        b_m: b,
                        theta_rad: theta,
                        t_m: t,
                    });
                }
            }
        }
        if best.is_some() {
            return self.lowering_verdict(placed, &pieces, c, best, 0.0);
        }
        let min_overlap = thetas
            .iter()
            .flat_map(|&theta| ts.iter().map(move |&t| (theta, t)))
            .map(|(theta, t)| overlap(theta, geo.b_max_m, t))
            .fold(Real::INFINITY, Real::min);
        self.lowering_verdict(placed, &pieces, c, None, min_overlap)
    }

    fn lowering_verdict(
        &self,
        placed: &PlacedPart,
        pieces: &[(Isometry, parry2d::shape::SharedShape)],
        c: &Candidate,
        pose: Option<GripperPose>,
        overlap_m2: Real,
    ) -> Verdict {
        match pose {
            Some(pose) => {
                let mut next = c.clone();
                next.pose = Some(pose);
                let grasp = Self::grasp(placed, c, &pose);
                let kept = self
                    .gripper_for(c)
                    .geometry
                    .clearance_kept(pieces, &grasp.pose());
                next.evidence.extend(evidence(
                    Stage::Lowering,
                    &[
                        ("b_m", pose.b_m),
                        ("theta_rad", pose.theta_rad),
                        ("t_m", pose.t_m),
                        ("overlap_m2", 0.0),
                        ("clearance_m", c.clearance_m),
                        ("clearance_kept_m", kept),
                    ],
                ));
                next.image = self.view_before(placed, c, &grasp).ok();
                Verdict::Pass(Box::new(next))
            }
            None => {
                let px = overlap_m2 / (placed.camera.m_per_px * placed.camera.m_per_px);
                Verdict::Drop(drop_event(
                    c,
                    Stage::Lowering,
                    ReasonCode::NoCollisionFreePose,
                    format!(
                        "no collision-free pose keeping {:.1} mm clear within b_max = {:.3} m: the open tips, grown by the clearance, overlap the part by at least {px:.1} px",
                        c.clearance_m * 1e3,
                        c.tips.b_max_m
                    ),
                    evidence(
                        Stage::Lowering,
                        &[
                            ("min_overlap_m2", overlap_m2),
                            ("min_overlap_px", px),
                            ("b_max_m", c.tips.b_max_m),
                            ("clearance_m", c.clearance_m),
                        ],
                    ),
                ))
            }
        }
    }

    fn view_before(
        &self,
        placed: &PlacedPart,
        c: &Candidate,
        grasp: &Grasp,
    ) -> Result<graspline_proto::TwoChannelImage, ImageError> {
        let mask = placed
            .camera
            .render(&placed.part.polygon, &Isometry::identity())?;
        Ok(self.view.render(
            &mask,
            placed.camera.m_per_px,
            &grasp.pose(),
            &c.tips.into(),
            grasp.b_m,
        ))
    }

    fn simulate_closing(
        &self,
        c: &Candidate,
        stage: Stage,
    ) -> Result<(&PlacedPart, Grasp, ClosingResult), Verdict> {
        let Some(placed) = self.part(c.id) else {
            return Err(Self::invalid(c, stage, "unknown object to the simulator"));
        };
        let Some(pose) = c.pose else {
            return Err(Self::invalid(
                c,
                stage,
                "no gripper pose (it has not passed Lowering)",
            ));
        };
        if let Some(why) = c.physics.problem() {
            return Err(Self::invalid(c, stage, &why));
        }
        let grasp = Self::grasp(placed, c, &pose);
        let result = closing::close(&placed.part, &grasp, &self.gripper_for(c), &self.config);
        Ok((placed, grasp, result))
    }

    fn closing_evidence(r: &ClosingResult) -> Vec<Evidence> {
        // The rigid motion about the gripper centre, as the Closing
        // network predicts it: q -> R(turn) q + shift, gripper frame.
        let com = nalgebra::Vector2::new(r.object_com[0], r.object_com[1]);
        let com0 = com - nalgebra::Vector2::new(r.object_shift_m[0], r.object_shift_m[1]);
        let shift = com - nalgebra::Rotation2::new(r.object_turn_rad) * com0;
        evidence(
            Stage::Closing,
            &[
                ("final_width_m", r.final_width_m),
                ("motion_shift_x_m", shift.x),
                ("motion_shift_y_m", shift.y),
                ("motion_turn_rad", r.object_turn_rad),
                ("object_shift_x_m", r.object_shift_m[0]),
                ("object_shift_y_m", r.object_shift_m[1]),
                ("object_turn_rad", r.object_turn_rad),
                (
                    "normal_force_n",
                    r.contacts[0]
                        .normal_force_n
                        .min(r.contacts[1].normal_force_n),
                ),
            ],
        )
    }

    /// Step 2: what the part does while the tips close.
    pub fn closing(&self, c: &Candidate) -> Verdict {
        let (placed, grasp, r) = match self.simulate_closing(c, Stage::Closing) {
            Ok(x) => x,
            Err(v) => return v,
        };
        if r.pushed_out {
            return Verdict::Drop(drop_event(
                c,
                Stage::Closing,
                ReasonCode::PushedOut,
                format!(
                    "pushed out of the gripper: the tips closed to {:.4} m on nothing",
                    r.final_width_m
                ),
                Self::closing_evidence(&r),
            ));
        }
        let mut next = c.clone();
        next.evidence.extend(Self::closing_evidence(&r));
        let moved = placed.part.polygon.transformed(&r.object_motion(&grasp));
        next.image = placed
            .camera
            .render(&moved, &Isometry::identity())
            .ok()
            .map(|mask| {
                self.view.render(
                    &mask,
                    placed.camera.m_per_px,
                    &grasp.pose(),
                    &c.tips.into(),
                    r.final_width_m,
                )
            });
        Verdict::Pass(Box::new(next))
    }

    /// Step 3: whether the part stays between the tips when lifted.
    pub fn lifting(&self, c: &Candidate) -> Verdict {
        let (placed, grasp, r) = match self.simulate_closing(c, Stage::Lifting) {
            Ok(x) => x,
            Err(v) => return v,
        };
        if r.pushed_out {
            return Self::invalid(
                c,
                Stage::Lifting,
                "the tips close on nothing here (it should have dropped at Closing)",
            );
        }
        let l = lifting::lift(&placed.part, &r, &self.gripper_for(c), &self.config);
        let numbers = evidence(
            Stage::Lifting,
            &[
                ("utilisation", l.utilisation),
                ("weight_n", l.weight_n),
                ("com_offset_m", l.com_offset_m),
                ("moment_nm", l.moment_nm),
                ("torsion_capacity_nm", l.torsion_capacity_nm),
            ],
        );
        if !l.holds {
            return Verdict::Drop(drop_event(
                c,
                Stage::Lifting,
                ReasonCode::SlipsWhileLifting,
                format!(
                    "slips while lifting: the weight's moment {:.4} N m about the contact axis needs {:.0} % of what the grip holds",
                    l.moment_nm,
                    l.utilisation * 100.0
                ),
                numbers,
            ));
        }
        // The grasp point on the part as it lay before closing: the point
        // that the closing moved under the gripper centre.
        let centre = grasp.pose().centre;
        let on_part: Point = r.object_motion(&grasp).inverse() * centre;
        let mut all = c.evidence.clone();
        all.extend(Self::closing_evidence(&r));
        all.extend(numbers);
        let pose = c.pose.expect("checked in simulate_closing");
        Verdict::Accept(AcceptedGrasp {
            id: c.id,
            of: c.of,
            grasp_px: placed.camera.m_to_px(&on_part),
            grasp_m: [on_part.x, on_part.y],
            pose,
            evidence: all,
        })
    }
}
