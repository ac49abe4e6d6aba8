//! The Lifting stage's logic for the running pipeline: the network's
//! probability that the part stays, and for an accepted grasp the final
//! grasp point: the translated candidate corrected by the motion Closing
//! predicted (the point of the part that ends up under the gripper
//! centre).

use graspline_geometry::GripperPose2;
use graspline_geometry::math::{Point, Real, Vector, unit};
use graspline_nets::encoder::Physics;
use graspline_proto::{AcceptedGrasp, Candidate, DropEvent, Evidence, ReasonCode, Stage, Verdict};

use crate::net::LiftingModel;

/// Side of the gripper image the network reads.
pub const SIDE: u32 = 64;

/// The learned Lifting stage.
#[derive(Debug)]
pub struct LiftingStage {
    /// The network.
    pub model: LiftingModel,
    /// Least probability of staying that is accepted (default 0.5).
    pub threshold: f32,
}

fn invalid(c: &Candidate, what: String) -> Verdict {
    Verdict::invalid(c, Stage::Lifting, what)
}

fn find(evidence: &[Evidence], name: &str) -> Option<f32> {
    evidence
        .iter()
        .rev()
        .find(|e| e.name == name)
        .map(|e| e.value)
}

/// The final grasp point, ceiling metres and pixels: the gripper centre
/// `p + t u(theta)`, moved back by the closing motion (q -> R q + s in the
/// gripper frame) when the candidate carries it.
pub fn grasp_point(c: &Candidate) -> Option<([Real; 2], [Real; 2])> {
    let pose = c.pose?;
    let s = c.m_per_px;
    let p = Point::new((c.point_px[0] + 0.5) * s, (c.point_px[1] + 0.5) * s);
    let centre = p + unit(pose.theta_rad) * pose.t_m;
    let frame = GripperPose2 {
        centre,
        theta_rad: pose.theta_rad,
        b_m: pose.b_m,
    }
    .frame();
    let shift = Vector::new(
        find(&c.evidence, "motion_shift_x_m").unwrap_or(0.0),
        find(&c.evidence, "motion_shift_y_m").unwrap_or(0.0),
    );
    let turn = find(&c.evidence, "motion_turn_rad").unwrap_or(0.0);
    // The part point q with R q + shift = 0 (the gripper centre).
    let q = nalgebra::Rotation2::new(-turn) * (-shift);
    let on_part: Point = frame * Point::from(q);
    Some((
        [on_part.x, on_part.y],
        [on_part.x / s - 0.5, on_part.y / s - 0.5],
    ))
}

impl LiftingStage {
    /// The stage at the default threshold.
    pub fn new(model: LiftingModel) -> Self {
        Self {
            model,
            threshold: 0.5,
        }
    }

    /// Decides a batch; one verdict per candidate, in order.
    pub fn decide(&self, batch: &[Candidate]) -> Vec<Verdict> {
        let mut images = Vec::new();
        let mut refused: Vec<Option<Verdict>> = Vec::with_capacity(batch.len());
        for c in batch {
            if let Some(why) = c.physics.problem() {
                // The network reads the physics: the camera cannot see it.
                refused.push(Some(invalid(c, format!("part physics: {why}"))));
                continue;
            }
            if let Some(why) = graspline_nets::encoder::scale_problem(c.m_per_px) {
                refused.push(Some(invalid(c, why)));
                continue;
            }
            match (c.pose, &c.image) {
                (None, _) => refused.push(Some(invalid(c, "no gripper pose".into()))),
                (_, None) => refused.push(Some(invalid(c, "no image after closing".into()))),
                (_, Some(image)) if image.width() != SIDE || image.height() != SIDE => refused
                    .push(Some(invalid(
                        c,
                        format!(
                            "image after closing is {} x {}, the network reads {SIDE} x {SIDE}",
                            image.width(),
                            image.height()
                        ),
                    ))),
                (_, Some(image)) => {
                    images.push(image);
                    refused.push(None);
                }
            }
        }
        let physics: Vec<Physics> = batch
            .iter()
            .zip(&refused)
            .filter(|(_, r)| r.is_none())
            .map(|(c, _)| Physics::of(&c.physics))
            .collect();
        let p = match self.model.predict(&images, &physics) {
            Ok(p) => p,
            Err(e) => {
                return batch
                    .iter()
                    .map(|c| invalid(c, format!("lifting network failed: {e}")))
                    .collect();
            }
        };
        let mut p = p.into_iter();
        batch
            .iter()
            .zip(refused)
            .map(|(c, r)| r.unwrap_or_else(|| self.verdict(c, p.next().expect("one per image"))))
            .collect()
    }

    fn verdict(&self, c: &Candidate, p_stays: f32) -> Verdict {
        let physics = Physics::of(&c.physics);
        let mut evidence = vec![Evidence {
            stage: Stage::Lifting,
            name: "p_stays".into(),
            value: p_stays,
        }];
        evidence.extend(physics.evidence(Stage::Lifting));
        if p_stays < self.threshold {
            return Verdict::Drop(DropEvent {
                id: c.id,
                of: c.of,
                stage: Stage::Lifting,
                reason: ReasonCode::SlipsWhileLifting,
                detail: format!(
                    "slips while lifting: the network gives the part a {:.0} % chance of staying between the tips ({})",
                    p_stays * 100.0,
                    physics.describe()
                ),
                evidence,
            });
        }
        let Some((grasp_m, grasp_px)) = grasp_point(c) else {
            return invalid(c, "no gripper pose".into());
        };
        let mut all = c.evidence.clone();
        all.extend(evidence);
        Verdict::Accept(AcceptedGrasp {
            id: c.id,
            of: c.of,
            grasp_px,
            grasp_m,
            pose: c.pose.expect("checked by grasp_point"),
            evidence: all,
        })
    }
}
