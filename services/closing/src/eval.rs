//! `graspline eval closing`: the rendered image after closing against the
//! simulator's, channel by channel, and closed / pushed out as a
//! confusion matrix.

use std::path::Path;

use graspline_camera::GripperView;
use graspline_geometry::GripperGeometry;
use graspline_nets::NetError;
use graspline_nets::data::Split;
use graspline_nets::encoder::mcc;
use serde::Serialize;

use crate::after::{ClosingOutcome, iou, render};
use crate::net::{ClosingModel, SIDE, VIEW_M_PER_PX};

/// The scores.
#[derive(Debug, Clone, Serialize)]
pub struct ClosingScores {
    /// IoU over both channels together.
    pub iou: f64,
    /// IoU of the gripper channel.
    pub iou_gripper: f64,
    /// IoU of the object channel.
    pub iou_object: f64,
    /// IoU over both channels of the simulator's own width and motion
    /// rendered the same way (the before image warped): what a perfect
    /// network would score. The rest is the ceiling camera's 2 mm pixels,
    /// quantised once before and once (elsewhere) after the motion.
    pub iou_ceiling: f64,
    /// MCC of closed (width > 0) against pushed out.
    pub mcc: f64,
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
}

/// Scores `model` on `dir`'s test split (`limit` samples at most).
pub fn evaluate(model: &ClosingModel, dir: &Path, limit: usize) -> Result<ClosingScores, NetError> {
    let split = Split::open(dir, "test")?;
    let (inputs, _) = split.u8s("input")?;
    let (targets, _) = split.u8s("target")?;
    let (labels, _) = split.u8s("label")?;
    let (truth, _) = split.f32s("outcome")?;
    let n = split.len.min(limit);
    let (view, geometry) = (GripperView::default(), GripperGeometry::default());
    let plane = SIDE * SIDE;
    let (mut ig, mut ug, mut io, mut uo) = (0u64, 0u64, 0u64, 0u64);
    let (mut ic, mut uc) = (0u64, 0u64);
    let (mut tp, mut fp, mut fn_, mut tn) = (0, 0, 0, 0);
    let idx: Vec<usize> = (0..n).collect();
    for chunk in idx.chunks(64) {
        let outcomes = model.predict_bytes(inputs, chunk)?;
        for (&i, o) in chunk.iter().zip(&outcomes) {
            let before = &inputs[i * 2 * plane..(i + 1) * 2 * plane];
            let target = &targets[i * 2 * plane..(i + 1) * 2 * plane];
            let after = render(&before[plane..], o, &view, &geometry, VIEW_M_PER_PX);
            let (a, b) = iou(&after[..plane], &target[..plane]);
            ig += a as u64;
            ug += b as u64;
            let (a, b) = iou(&after[plane..], &target[plane..]);
            io += a as u64;
            uo += b as u64;
            let t = &truth[i * 4..i * 4 + 4];
            let perfect = ClosingOutcome {
                closed: labels[i] == 1,
                p_closed: 1.0,
                width_m: t[0],
                shift_m: [t[1], t[2]],
                turn_rad: t[3],
            };
            let best = render(&before[plane..], &perfect, &view, &geometry, VIEW_M_PER_PX);
            for c in 0..2 {
                let (a, b) = iou(
                    &best[c * plane..(c + 1) * plane],
                    &target[c * plane..(c + 1) * plane],
                );
                ic += a as u64;
                uc += b as u64;
            }
            match (labels[i] == 1, o.closed) {
                (true, true) => tp += 1,
                (false, true) => fp += 1,
                (true, false) => fn_ += 1,
                (false, false) => tn += 1,
            }
        }
    }
    let ratio = |i: u64, u: u64| if u == 0 { 1.0 } else { i as f64 / u as f64 };
    Ok(ClosingScores {
        iou: ratio(ig + io, ug + uo),
        iou_gripper: ratio(ig, ug),
        iou_object: ratio(io, uo),
        iou_ceiling: ratio(ic, uc),
        mcc: mcc(tp, fp, fn_, tn),
        tp,
        fp,
        fn_,
        tn,
        samples: n,
    })
}
