//! `graspline eval closing`: the rendered image after closing against the
//! simulator's, channel by channel, and closed / pushed out as a
//! confusion matrix.

use std::path::Path;

use graspline_camera::GripperView;
use graspline_geometry::GripperGeometry;
use graspline_nets::NetError;
use graspline_nets::confusion::Confusion;
use graspline_nets::data::Split;
use graspline_nets::encoder::reaches_the_edge;
use graspline_nets::interval;
use serde::Serialize;

use crate::after::{ClosingOutcome, iou, render};
use crate::net::{ClosingModel, SIDE, VIEW_M_PER_PX, closed_shares, physics};

/// The scores.
#[derive(Debug, Clone, Serialize)]
pub struct ClosingScores {
    /// IoU over both channels together.
    pub iou: f64,
    /// IoU of the gripper channel.
    pub iou_gripper: f64,
    /// IoU of the object channel.
    pub iou_object: f64,
    /// The mean of two IoUs over both channels' pixels: of the
    /// covered pixels (`iou`) and of the empty ones. This is the usual
    /// semantic-segmentation "mean IoU" over classes (Keras' `MeanIoU`
    /// with two classes, for one), which the paper may have reported as
    /// its 0.982; it does not say. Reported beside `iou`, not instead of
    /// it: the bar is on `iou`.
    pub iou_mean_with_background: f64,
    /// IoU over both channels of the simulator's own width and motion
    /// rendered the same way (the before image warped): what a perfect
    /// network would score. The rest is pixels: on a set drawn through
    /// the serving chain, the ceiling camera's 2 mm pixels, quantised once
    /// before and once (elsewhere) after the motion; on a gripper camera
    /// set, the warp's resampling of its finer edges.
    pub iou_ceiling: f64,
    /// IoU over both channels of the predicted motion with the
    /// simulator's width: what the motion alone costs.
    pub iou_true_width: f64,
    /// IoU over both channels of the simulator's width with no motion:
    /// the baseline a motion prediction has to beat.
    pub iou_still: f64,
    /// IoU over both channels on the samples the simulator closed on.
    pub iou_closed: f64,
    /// IoU over both channels on the samples it pushed out.
    pub iou_pushed_out: f64,
    /// IoU over both channels where the part lies wholly inside the view
    /// before closing, and where it reaches past the view's edge (a part
    /// whose mass the network partly cannot see), with how many samples
    /// are of the second kind.
    pub iou_whole_in_view: f64,
    /// See `iou_whole_in_view`.
    pub iou_past_the_edge: f64,
    /// Samples whose part reaches past the view's edge.
    pub past_the_edge: usize,
    /// MCC of closed against pushed out where the part lies wholly inside
    /// the view before closing.
    pub mcc_whole_in_view: f64,
    /// The same where it reaches past the view's edge.
    pub mcc_past_the_edge: f64,
    /// IoU over both channels and MCC per part density (kg/m^3, the
    /// material; the key rounded to whole kg/m^3).
    pub by_density: std::collections::BTreeMap<u32, DensityScores>,
    /// MCC of closed (width > 0) against pushed out.
    pub mcc: f64,
    /// The central 95 % of `iou` and of `mcc` over test sets of as many
    /// parts redrawn from this one's ([`graspline_nets::interval`]): how
    /// much the scores owe to which parts were drawn.
    pub iou_interval: [f64; 2],
    /// See `iou_interval`.
    pub mcc_interval: [f64; 2],
    /// Test parts the samples are grasps of.
    pub parts: usize,
    /// Closed, predicted closed.
    pub tp: u32,
    /// Pushed out, predicted closed.
    pub fp: u32,
    /// Closed, predicted pushed out.
    #[serde(rename = "fn")]
    pub fn_: u32,
    /// Pushed out, predicted pushed out.
    pub tn: u32,
    /// Test samples.
    pub samples: usize,
    /// Where the set has `closed_share` (`graspline sim dataset
    /// --closed-share-runs`): how the simulator's own decision holds up
    /// under moves of the gripper its camera cannot see, and the model's
    /// decision where it does.
    pub moved_gripper: Option<MovedGripper>,
    /// Mirror images the first network's estimate averaged over.
    pub mirrors: usize,
    /// Mirror images the refiner's correction averaged over (0 without
    /// one).
    pub refiner_mirrors: usize,
    /// Whether the refiner corrected the first network's estimates.
    pub refined: bool,
    /// With a refiner, the first network's own IoU over both channels and
    /// of the object channel: what the refiner adds.
    pub iou_unrefined: Option<f64>,
    /// See `iou_unrefined`.
    pub iou_object_unrefined: Option<f64>,
    /// On a set made by the gripper camera (the paper's measure, the
    /// scores above), the same scores against the same truth from the
    /// serving chain's image before closing (`input_ceiling`: the 2 mm
    /// ceiling mask, what the stage reads when it runs); absent on a set
    /// drawn through the serving chain alone (then the scores above are
    /// those).
    pub serving: Option<Box<ClosingScores>>,
}

/// Closed / pushed out against the simulator run again with the gripper
/// moved by less than its camera resolves (the set's `closed_share`).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct MovedGripper {
    /// MCC of the label against the moved runs' majority (closed at half
    /// or more): a decider that knew the simulator but not the grasp
    /// beyond what the picture shows. About what the picture lets any
    /// model score.
    pub mcc_simulator: f64,
    /// Samples whose moved runs do not all end as the label: where the
    /// outcome turns on less than the picture shows.
    pub unsure: usize,
    /// The model's MCC on the other samples, where every moved run ends
    /// as the label: errors there are the model's, not the simulator's.
    pub mcc_where_sure: f64,
}

/// The scores of the samples of one density.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct DensityScores {
    /// IoU over both channels.
    pub iou: f64,
    /// MCC of closed against pushed out.
    pub mcc: f64,
    /// Samples.
    pub samples: usize,
}

/// Scores `model` on `dir`'s test split (`limit` samples at most).
pub fn evaluate(model: &ClosingModel, dir: &Path, limit: usize) -> Result<ClosingScores, NetError> {
    evaluate_on(model, dir, "test", limit)
}

/// Scores `model` on `dir`'s `split` ("test" or "train"; its first
/// `limit` samples at most). On the training samples the scores tell a
/// network that cannot fit what it was taught from one that does not
/// carry it to unseen parts.
pub fn evaluate_on(
    model: &ClosingModel,
    dir: &Path,
    split: &str,
    limit: usize,
) -> Result<ClosingScores, NetError> {
    let split = Split::open(dir, split)?;
    let (inputs, _) = split.u8s("input")?;
    let (targets, _) = split.u8s("target")?;
    let (labels, _) = split.u8s("label")?;
    let (truth, _) = split.f32s("outcome")?;
    let physics = physics(&split, dir)?;
    let (density, _) = split.f32s("density")?;
    let parts = split.u64s("object_id")?;
    let closed_share = closed_shares(&split)?;
    let n = split.len.min(limit);
    let set = Truth {
        targets,
        labels,
        outcome: &truth,
        physics: &physics,
        density: &density,
        parts: &parts,
        closed_share: closed_share.as_deref(),
    };
    let mut scores = score(model, inputs, &set, n)?;
    if split.tensors.iter().any(|c| c.name == "input_ceiling") {
        let (serving, _) = split.u8s("input_ceiling")?;
        scores.serving = Some(Box::new(score(model, serving, &set, n)?));
    }
    Ok(scores)
}

/// What a test split says happened, indexed like its images before closing.
struct Truth<'a> {
    targets: &'a [u8],
    labels: &'a [u8],
    outcome: &'a [f32],
    physics: &'a [graspline_nets::encoder::Physics],
    /// kg/m^3, for the scores per material.
    density: &'a [f32],
    /// The part each sample grasps, for the intervals over parts.
    parts: &'a [u64],
    closed_share: Option<&'a [f32]>,
}

/// The scores of the first `n` samples, predicting from `inputs`.
fn score(
    model: &ClosingModel,
    inputs: &[u8],
    set: &Truth<'_>,
    n: usize,
) -> Result<ClosingScores, NetError> {
    let Truth {
        targets,
        labels,
        outcome: truth,
        physics,
        density,
        parts,
        closed_share,
    } = *set;
    let (view, geometry) = (GripperView::default(), GripperGeometry::default());
    let plane = SIDE * SIDE;
    let (mut gripper, mut object) = (Tally::default(), Tally::default());
    let (mut ceiling, mut true_width, mut still) =
        (Tally::default(), Tally::default(), Tally::default());
    let mut by_label = [Tally::default(), Tally::default()];
    let mut by_extent = [Tally::default(), Tally::default()];
    let mut decided_by_extent = [Confusion::default(), Confusion::default()];
    let mut past_the_edge = 0;
    // Closed or not, predicted closed or not; and per density, with the
    // pixel tally.
    let mut confusion = Confusion::default();
    // Against the moved runs: the simulator's majority, and the model
    // where every run agrees with the label.
    let (mut simulator, mut where_sure, mut unsure) =
        (Confusion::default(), Confusion::default(), 0);
    let mut per_density = std::collections::BTreeMap::<u32, (Tally, Confusion)>::new();
    let mut per_part = std::collections::BTreeMap::<u64, (Tally, Confusion)>::new();
    // The first network's own, where a refiner corrects it: both
    // channels, then the object's.
    let mut unrefined = [Tally::default(), Tally::default()];
    let idx: Vec<usize> = (0..n).collect();
    for chunk in idx.chunks(64) {
        let (outcomes, first) = model.predict_bytes_and_unrefined(inputs, physics, chunk)?;
        for (k, (&i, o)) in chunk.iter().zip(&outcomes).enumerate() {
            let before = &inputs[i * 2 * plane..(i + 1) * 2 * plane];
            let target = &targets[i * 2 * plane..(i + 1) * 2 * plane];
            let draw =
                |o: &ClosingOutcome| render(&before[plane..], o, &view, &geometry, VIEW_M_PER_PX);
            if let Some(first) = &first {
                let after = draw(&first[k]);
                unrefined[0].add(&after, target);
                unrefined[1].add(&after[plane..], &target[plane..]);
            }
            let after = draw(o);
            gripper.add(&after[..plane], &target[..plane]);
            object.add(&after[plane..], &target[plane..]);
            by_label[usize::from(labels[i] == 1)].add(&after, target);
            let cut = reaches_the_edge(&before[plane..]);
            past_the_edge += usize::from(cut);
            by_extent[usize::from(cut)].add(&after, target);
            decided_by_extent[usize::from(cut)].add(labels[i] == 1, o.closed);
            let perfect = ClosingOutcome::simulated(labels[i], &truth[i * 4..i * 4 + 4]);
            ceiling.add(&draw(&perfect), target);
            true_width.add(
                &draw(&ClosingOutcome {
                    shift_m: o.shift_m,
                    turn_rad: o.turn_rad,
                    ..perfect
                }),
                target,
            );
            still.add(
                &draw(&ClosingOutcome {
                    shift_m: [0.0, 0.0],
                    turn_rad: 0.0,
                    ..perfect
                }),
                target,
            );
            let closed = labels[i] == 1;
            if let Some(share) = closed_share {
                simulator.add(closed, share[i] >= 0.5);
                if share[i] == f32::from(labels[i]) {
                    where_sure.add(closed, o.closed);
                } else {
                    unsure += 1;
                }
            }
            for entry in [
                per_density.entry(density[i].round() as u32).or_default(),
                per_part.entry(parts[i]).or_default(),
            ] {
                entry.0.add(&after, target);
                entry.1.add(closed, o.closed);
            }
            confusion.add(closed, o.closed);
        }
    }
    let Confusion { tp, fp, fn_, tn } = confusion;
    let both = Tally {
        intersection: gripper.intersection + object.intersection,
        union: gripper.union + object.union,
        pixels: gripper.pixels + object.pixels,
    };
    Ok(ClosingScores {
        iou: both.ratio(),
        iou_mean_with_background: both.mean_with_background(),
        iou_gripper: gripper.ratio(),
        iou_object: object.ratio(),
        iou_ceiling: ceiling.ratio(),
        iou_true_width: true_width.ratio(),
        iou_still: still.ratio(),
        iou_closed: by_label[1].ratio(),
        iou_pushed_out: by_label[0].ratio(),
        iou_whole_in_view: by_extent[0].ratio(),
        iou_past_the_edge: by_extent[1].ratio(),
        past_the_edge,
        mcc_whole_in_view: decided_by_extent[0].mcc(),
        mcc_past_the_edge: decided_by_extent[1].mcc(),
        by_density: per_density
            .into_iter()
            .map(|(d, (tally, c))| {
                let scores = DensityScores {
                    iou: tally.ratio(),
                    mcc: c.mcc(),
                    samples: c.total() as usize,
                };
                (d, scores)
            })
            .collect(),
        mcc: confusion.mcc(),
        iou_interval: interval::over_parts(&per_part, Tally::merge, |(t, _)| t.ratio()),
        mcc_interval: interval::over_parts(&per_part, Tally::merge, |(_, c)| c.mcc()),
        parts: per_part.len(),
        tp,
        fp,
        fn_,
        tn,
        samples: n,
        moved_gripper: closed_share.map(|_| MovedGripper {
            mcc_simulator: simulator.mcc(),
            unsure,
            mcc_where_sure: where_sure.mcc(),
        }),
        mirrors: model.views().len(),
        refiner_mirrors: model.refiner_views().len(),
        refined: model.refined(),
        iou_unrefined: model.refined().then(|| unrefined[0].ratio()),
        iou_object_unrefined: model.refined().then(|| unrefined[1].ratio()),
        serving: None,
    })
}

/// Pixels covered in both and in either of two images, and all pixels,
/// summed over samples.
#[derive(Debug, Default)]
struct Tally {
    intersection: u64,
    union: u64,
    pixels: u64,
}

impl Tally {
    fn add(&mut self, a: &[u8], b: &[u8]) {
        let (i, u) = iou(a, b);
        self.intersection += u64::from(i);
        self.union += u64::from(u);
        self.pixels += a.len() as u64;
    }

    /// Adds one part's tally and decisions to another's (for
    /// [`interval::over_parts`]).
    fn merge(into: &mut (Tally, Confusion), part: &(Tally, Confusion)) {
        into.0.intersection += part.0.intersection;
        into.0.union += part.0.union;
        into.0.pixels += part.0.pixels;
        into.1 += part.1;
    }

    /// The covered pixels' IoU and the empty pixels' averaged: a pixel
    /// empty in both is the empty class's intersection, one empty in
    /// either its union.
    fn mean_with_background(&self) -> f64 {
        let empty = Tally {
            intersection: self.pixels - self.union,
            union: self.pixels - self.intersection,
            pixels: self.pixels,
        };
        (self.ratio() + empty.ratio()) / 2.0
    }

    fn ratio(&self) -> f64 {
        if self.union == 0 {
            1.0
        } else {
            self.intersection as f64 / self.union as f64
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_mean_with_background_averages_the_covered_and_the_empty_pixels_iou() {
        // 10 pixels: covered in a at 0..4, in b at 2..6; both covered at
        // 2..4 (2 of 6 covered in either), both empty at 6..10 (4 of 8).
        let a: Vec<u8> = (0..10).map(|k| if k < 4 { 255 } else { 0 }).collect();
        let b: Vec<u8> = (0..10)
            .map(|k| if (2..6).contains(&k) { 255 } else { 0 })
            .collect();
        let mut t = Tally::default();
        t.add(&a, &b);
        assert!((t.ratio() - 2.0 / 6.0).abs() < 1e-12);
        assert!((t.mean_with_background() - (2.0 / 6.0 + 4.0 / 8.0) / 2.0).abs() < 1e-12);
        let mut same = Tally::default();
        same.add(&a, &a);
        assert_eq!(same.mean_with_background(), 1.0);
    }
}
