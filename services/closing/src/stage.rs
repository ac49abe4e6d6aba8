//! The Closing stage's logic for the running pipeline: the candidates of
//! one object decided in one batch by the network, each with the evidence
//! a person checks: the predicted width and motion, and where the object
//! channel's centre of mass and principal axis sit before and after.

use graspline_camera::{GripperView, channel_pose};
use graspline_geometry::GripperGeometry;
use graspline_nets::encoder::Physics;
use graspline_proto::{
    Candidate, DropEvent, Evidence, ReasonCode, Stage, TwoChannelImage, Verdict,
};

use crate::after::{ClosingOutcome, render};
use crate::net::ClosingModel;

/// The learned Closing stage.
#[derive(Debug)]
pub struct ClosingStage {
    /// The network.
    pub model: ClosingModel,
    /// The gripper-camera view its images are in.
    pub view: GripperView,
    /// The gripper.
    pub geometry: GripperGeometry,
    /// Least probability of closing on the part that passes (default
    /// [`SERVED_THRESHOLD`]).
    pub threshold: f32,
}

/// The probability of closing on the part the served stage passes from.
/// Candidates that reach Closing in the chain are those the Lowering step
/// passed, a mix unlike the training set's; on a validation run of the
/// training families (`graspline eval overall --families training --seed
/// 7 --objects 300 --json`, its `closing_sweep`) the step's MCC peaks at
/// 0.3 (0.892, against 0.871 at 0.5). Calibrate it again when the weights
/// or the candidates change.
pub const SERVED_THRESHOLD: f32 = 0.3;

/// The gripper image a candidate must carry into Closing or Lifting, or
/// why it is refused.
pub fn checked_image(c: &Candidate, side: u32) -> Result<&TwoChannelImage, String> {
    if c.pose.is_none() {
        return Err("no gripper pose (it has not passed Lowering)".into());
    }
    let image = c.image.as_ref().ok_or("no gripper-camera image")?;
    if let Some(why) = c.physics.problem() {
        // Both networks read the physics: the camera cannot see it.
        return Err(format!("part physics: {why}"));
    }
    if let Some(why) = graspline_nets::encoder::scale_problem(c.m_per_px) {
        return Err(why);
    }
    if image.width() != side || image.height() != side {
        return Err(format!(
            "gripper image is {} x {}, the network reads {side} x {side}",
            image.width(),
            image.height()
        ));
    }
    Ok(image)
}

fn named(stage: Stage, items: &[(&str, f32)]) -> Vec<Evidence> {
    items
        .iter()
        .map(|&(name, value)| Evidence {
            stage,
            name: name.to_owned(),
            value,
        })
        .collect()
}

impl ClosingStage {
    /// The stage with the default view and gripper.
    pub fn new(model: ClosingModel) -> Self {
        Self {
            model,
            view: GripperView::default(),
            geometry: GripperGeometry::default(),
            threshold: SERVED_THRESHOLD,
        }
    }

    /// Decides a batch; one verdict per candidate, in order.
    pub fn decide(&self, batch: &[Candidate]) -> Vec<Verdict> {
        let side = self.view.out_px;
        let mut verdicts: Vec<Option<Verdict>> = Vec::with_capacity(batch.len());
        let mut images = Vec::new();
        let mut physics = Vec::new();
        for c in batch {
            match checked_image(c, side).and_then(|image| Ok((image, Physics::of_candidate(c)?))) {
                Ok((image, p)) => {
                    images.push(image);
                    physics.push(p);
                    verdicts.push(None);
                }
                Err(why) => verdicts.push(Some(Verdict::invalid(c, Stage::Closing, why))),
            }
        }
        let outcomes = match self.model.predict(&images, &physics) {
            Ok(o) => o,
            Err(e) => {
                // Sizes were checked above; a failure here is the
                // network's own and drops the batch loudly, not silently.
                return batch
                    .iter()
                    .map(|c| {
                        Verdict::invalid(c, Stage::Closing, format!("closing network failed: {e}"))
                    })
                    .collect();
            }
        };
        let mut outcomes = outcomes.into_iter();
        batch
            .iter()
            .zip(verdicts)
            .map(|(c, v)| {
                v.unwrap_or_else(|| self.verdict(c, outcomes.next().expect("one per image")))
            })
            .collect()
    }

    fn verdict(&self, c: &Candidate, mut o: ClosingOutcome) -> Verdict {
        o.closed = o.p_closed >= self.threshold;
        let image = c.image.as_ref().expect("checked");
        let m_per_px = c.m_per_px;
        let side = self.view.out_px;
        let fov = self.view.fov_m(m_per_px);
        let mut evidence = named(
            Stage::Closing,
            &[
                ("p_closed", o.p_closed),
                ("p_closed_threshold", self.threshold),
                ("final_width_m", if o.closed { o.width_m } else { 0.0 }),
                ("motion_shift_x_m", o.shift_m[0]),
                ("motion_shift_y_m", o.shift_m[1]),
                ("motion_turn_rad", o.turn_rad),
            ],
        );
        let physics = Physics::of_candidate(c).expect("checked");
        evidence.extend(physics.evidence(Stage::Closing));
        if !o.closed {
            return Verdict::Drop(DropEvent {
                id: c.id,
                of: c.of,
                stage: Stage::Closing,
                reason: ReasonCode::PushedOut,
                detail: format!(
                    "pushed out of the gripper: the network gives the tips a {:.0} % chance of stopping on the part, under the {:.0} % it passes from ({})",
                    o.p_closed * 100.0,
                    self.threshold * 100.0,
                    physics.describe()
                ),
                evidence,
            });
        }
        let after = render(image.object(), &o, &self.view, &c.tips.into(), m_per_px);
        let before_pose = channel_pose(image.object(), side, fov);
        let after_pose = channel_pose(&after[after.len() / 2..], side, fov);
        for (when, pose) in [("before", before_pose), ("after", after_pose)] {
            if let Some((com, axis)) = pose {
                evidence.extend(named(
                    Stage::Closing,
                    &[
                        (&format!("object_com_x_m_{when}"), com.x),
                        (&format!("object_com_y_m_{when}"), com.y),
                        (&format!("object_axis_rad_{when}"), axis),
                    ],
                ));
            }
        }
        let mut next = c.clone();
        next.evidence.extend(evidence);
        next.image = TwoChannelImage::from_planes(side, side, after).ok();
        Verdict::Pass(Box::new(next))
    }
}
