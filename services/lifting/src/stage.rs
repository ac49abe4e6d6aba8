//! The Lifting stage's logic for the running pipeline: the network's
//! probability that the part stays, and for an accepted grasp the final
//! grasp point: the translated candidate corrected by the motion Closing
//! predicted (the point of the part that ends up under the gripper
//! centre).

use graspline_geometry::GripperPose2;
use graspline_geometry::math::{Point, Real, Vector, unit};
use graspline_nets::encoder::Physics;
use graspline_nets::whole::WholePart;
use graspline_proto::{AcceptedGrasp, Candidate, DropEvent, Evidence, ReasonCode, Stage, Verdict};

use crate::net::LiftingModel;

/// Side of the gripper image the network reads.
pub const SIDE: u32 = 64;

/// The learned Lifting stage.
#[derive(Debug)]
pub struct LiftingStage {
    /// The network.
    pub model: LiftingModel,
    /// Least probability of staying that is accepted (default
    /// [`SERVED_THRESHOLD`]).
    pub threshold: f32,
}

/// The probability of staying the served stage accepts from. In the chain
/// the network reads the Closing network's predicted images, not the
/// simulator's it trained on, and it leans to "slips" on them: on a
/// validation run of the training families (`graspline eval overall
/// --families training --seed 7 --objects 300 --json`, its
/// `lifting_sweep`) the stage's MCC peaks near 0.2 (0.845, against 0.795
/// at 0.5). Calibrate it again when the weights change.
pub const SERVED_THRESHOLD: f32 = 0.2;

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

/// The gripper frame (x along the closing axis, origin at the gripper
/// centre `p + t u(theta)`) in ceiling metres, once Lowering set the pose.
fn gripper_frame(c: &Candidate) -> Option<graspline_geometry::math::Isometry> {
    let pose = c.pose?;
    let s = c.m_per_px;
    let p = Point::new((c.point_px[0] + 0.5) * s, (c.point_px[1] + 0.5) * s);
    let centre = p + unit(pose.theta_rad) * pose.t_m;
    Some(
        GripperPose2 {
            centre,
            theta_rad: pose.theta_rad,
            b_m: pose.b_m,
        }
        .frame(),
    )
}

/// The closing motion the candidate carries (q -> R(turn) q + shift in the
/// gripper frame; none if it carries none).
fn closing_motion(c: &Candidate) -> (Vector, Real) {
    let shift = Vector::new(
        find(&c.evidence, "motion_shift_x_m").unwrap_or(0.0),
        find(&c.evidence, "motion_shift_y_m").unwrap_or(0.0),
    );
    (shift, find(&c.evidence, "motion_turn_rad").unwrap_or(0.0))
}

/// The whole part in the gripper frame after closing: the source's extent
/// moved by the closing motion the candidate carries.
pub fn whole_part_after(c: &Candidate) -> Result<WholePart, String> {
    let extent = c
        .part
        .ok_or("no whole-part extent (the source sets the part's area and centre of mass)")?;
    let finite = extent.area_m2.is_finite() && extent.com_px.iter().all(|v| v.is_finite());
    if !(finite && extent.area_m2 > 0.0) {
        return Err(format!(
            "whole-part extent {} m^2 at {:?} px is not a part",
            extent.area_m2, extent.com_px
        ));
    }
    let frame = gripper_frame(c).ok_or("no gripper pose")?;
    let com = frame.inverse() * Point::from(extent.com_m(c.m_per_px));
    let (shift, turn) = closing_motion(c);
    Ok(WholePart {
        area_m2: extent.area_m2,
        com_m: [com.x, com.y],
    }
    .moved([shift.x, shift.y], turn))
}

/// The final grasp point, ceiling metres and pixels: the gripper centre
/// `p + t u(theta)`, moved back by the closing motion (q -> R q + s in the
/// gripper frame) when the candidate carries it.
pub fn grasp_point(c: &Candidate) -> Option<([Real; 2], [Real; 2])> {
    let s = c.m_per_px;
    let frame = gripper_frame(c)?;
    let (shift, turn) = closing_motion(c);
    // The part point q with R q + shift = 0 (the gripper centre).
    let q = nalgebra::Rotation2::new(-turn) * (-shift);
    let on_part: Point = frame * Point::from(q);
    Some((
        [on_part.x, on_part.y],
        [on_part.x / s - 0.5, on_part.y / s - 0.5],
    ))
}

impl LiftingStage {
    /// The stage at the served threshold.
    pub fn new(model: LiftingModel) -> Self {
        Self {
            model,
            threshold: SERVED_THRESHOLD,
        }
    }

    /// Decides a batch; one verdict per candidate, in order.
    pub fn decide(&self, batch: &[Candidate]) -> Vec<Verdict> {
        let mut images = Vec::new();
        let mut parts = Vec::new();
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
                (_, Some(image)) => match whole_part_after(c) {
                    Ok(part) => {
                        images.push(image);
                        parts.push(part);
                        refused.push(None);
                    }
                    Err(why) => refused.push(Some(invalid(c, why))),
                },
            }
        }
        let physics: Vec<Physics> = batch
            .iter()
            .zip(&refused)
            .filter(|(_, r)| r.is_none())
            .map(|(c, _)| Physics::of_candidate(c).expect("checked with its whole part"))
            .collect();
        let p = match self.model.predict(&images, &physics, &parts) {
            Ok(p) => p,
            Err(e) => {
                return batch
                    .iter()
                    .map(|c| invalid(c, format!("lifting network failed: {e}")))
                    .collect();
            }
        };
        let mut decided = p.into_iter().zip(parts);
        batch
            .iter()
            .zip(refused)
            .map(|(c, r)| {
                r.unwrap_or_else(|| {
                    let (p, part) = decided.next().expect("one per image");
                    self.verdict(c, p, &part)
                })
            })
            .collect()
    }

    fn verdict(&self, c: &Candidate, p_stays: f32, part: &WholePart) -> Verdict {
        let physics = Physics::of_candidate(c).expect("checked with its whole part");
        let mut evidence: Vec<Evidence> = [
            ("p_stays", p_stays),
            ("p_stays_threshold", self.threshold),
            // What the network read beside the picture: the whole part's
            // weight against the grip, and where it acts.
            ("part_area_m2", part.area_m2),
            ("part_com_x_m_after", part.com_m[0]),
            ("part_com_y_m_after", part.com_m[1]),
            ("part_load", part.load(&physics)),
        ]
        .into_iter()
        .map(|(name, value)| Evidence {
            stage: Stage::Lifting,
            name: name.into(),
            value,
        })
        .collect();
        evidence.extend(physics.evidence(Stage::Lifting));
        if p_stays < self.threshold {
            return Verdict::Drop(DropEvent {
                id: c.id,
                of: c.of,
                stage: Stage::Lifting,
                reason: ReasonCode::SlipsWhileLifting,
                detail: format!(
                    "slips while lifting: the network gives the part a {:.0} % chance of staying between the tips, under the {:.0} % it accepts from ({}; the part weighs {:.0} % of what friction at both tips carries, its centre of mass {:.1} mm off the closing axis)",
                    p_stays * 100.0,
                    self.threshold * 100.0,
                    physics.describe(),
                    part.load(&physics) * 100.0,
                    part.com_m[1].abs() * 1e3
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

#[cfg(test)]
mod tests {
    use graspline_proto::{GripperPose, PartExtent};

    use super::*;

    fn candidate(part: Option<PartExtent>, turn: f32) -> Candidate {
        let mut c = graspline_proto::fixtures::candidate_with_patch(1, 0);
        c.point_px = [49.5, 49.5]; // (0.1, 0.1) m
        c.pose = Some(GripperPose {
            b_m: 0.04,
            theta_rad: std::f32::consts::FRAC_PI_2,
            t_m: 0.01,
        });
        c.part = part;
        c.evidence = [
            ("motion_shift_x_m", 0.002),
            ("motion_shift_y_m", 0.0),
            ("motion_turn_rad", turn),
        ]
        .into_iter()
        .map(|(name, value)| Evidence {
            stage: Stage::Closing,
            name: name.into(),
            value,
        })
        .collect();
        c
    }

    #[test]
    fn the_whole_part_is_seen_from_the_gripper_and_moved_as_closing_moved_it() {
        // The gripper centre is 10 mm along +v from the point, at (0.1,
        // 0.11) m, its closing axis along +v; the centre of mass 20 mm
        // further along +v lies 20 mm along the axis.
        let part = PartExtent {
            area_m2: 0.0015,
            com_px: [49.5, 64.5],
        };
        let still = whole_part_after(&candidate(Some(part), 0.0)).unwrap();
        assert_eq!(still.area_m2, 0.0015);
        assert!((still.com_m[0] - 0.022).abs() < 1e-5, "{still:?}");
        assert!(still.com_m[1].abs() < 1e-5, "{still:?}");
        let turned = whole_part_after(&candidate(Some(part), std::f32::consts::FRAC_PI_2)).unwrap();
        assert!((turned.com_m[0] - 0.002).abs() < 1e-5, "{turned:?}");
        assert!((turned.com_m[1] - 0.02).abs() < 1e-5, "{turned:?}");
        let err = whole_part_after(&candidate(None, 0.0)).unwrap_err();
        assert!(err.contains("no whole-part extent"), "{err}");
        let empty = PartExtent {
            area_m2: 0.0,
            ..part
        };
        let err = whole_part_after(&candidate(Some(empty), 0.0)).unwrap_err();
        assert!(err.contains("is not a part"), "{err}");
    }
}
