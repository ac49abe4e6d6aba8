//! The Closing refiner: a second network that looks at the image after
//! closing the first estimate implies, beside the image before, and
//! corrects that estimate (render and compare).
//!
//! Why: the first network regresses the motion from a 4 x 4 grid of
//! features, and its errors are spread over all three numbers (on the
//! test split, the predicted shift x alone costs IoU 0.98 -> 0.85, shift
//! y -> 0.83, the turn -> 0.85; `graspline eval closing`'s
//! `iou_true_width` is all three). What the simulator's outcome obeys is
//! local and visible once the estimate is drawn: a gripped part ends
//! between the tips, touching both, flush where it has an edge; a part
//! the drawn tips cut into, or that floats clear of one, is wrong there.
//! A convolution sees that overlap where it happens.
//!
//! Input: four planes, the gripper and object planes before closing and
//! after it as the estimate draws them (tips at the estimate's contact
//! width), and the part's physics. Output: a correction of the motion, a
//! shift and a turn; closed / pushed out stays the first network's (a
//! refiner that corrected its logit too, trained on 18,000 draws, shifted
//! the decision towards closed: width MCC 0.897 -> 0.881). The turn is about where the estimate put the
//! visible part's centre, so that a turn correction does not move the part
//! and a shift correction is a pure shift. Trained with the first
//! network's loss on the corrected estimate, the first network fixed
//! (its estimate for each training draw computed in the step, in that
//! draw's mirror and picture).

use std::path::Path;

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use graspline_nets::encoder::{
    PHYSICS_INPUTS, Physics, PhysicsNet, PhysicsNetShape, batch, picture_terms,
};
use graspline_nets::mirror::{Mirror, mirrored};
use graspline_nets::train::{History, TrainConfig, fit};
use graspline_nets::{NetError, weights};

use crate::net::{
    ClosingNet, SHIFT_SCALE, SIDE, SetOptions, Spread, TURN_SCALE, TrainingSet, settled,
    unmirror_motion,
};

/// Where the refiner's variables sit in the Closing weights file.
pub const REFINER_PREFIX: &str = "refine";
/// The command that adds a refiner to a Closing weights file.
pub const REFINER_TRAIN_COMMAND: &str = "graspline train closing-refiner";
/// Planes the refiner reads: before (gripper, object), then after.
const INPUTS: usize = 4;

/// What the refiner's numbers mean, recorded beside the first
/// network's in the Closing weights file ([`weights::Terms`]).
pub fn terms() -> weights::Terms {
    weights::Terms {
        network: "closing-refiner",
        terms: [
            picture_terms(
                "before closing, gripper and object, then the first network's after",
                crate::net::view_field_m(),
            ),
            Physics::terms(),
            format!("outputs: shift x, y / {SHIFT_SCALE} m, turn / {TURN_SCALE} rad corrections"),
        ]
        .join("; "),
        train: REFINER_TRAIN_COMMAND,
    }
}

/// The network.
#[derive(Debug, Clone)]
pub struct ClosingRefiner(PhysicsNet);

/// Reads before and after; gives the correction of shift x, y and turn.
const SHAPE: PhysicsNetShape = PhysicsNetShape {
    scalars: PHYSICS_INPUTS,
    inputs: INPUTS,
    hidden: 128,
    layers: 1,
    outputs: 3,
};

impl ClosingRefiner {
    /// Builds (or loads) the refiner of `width` first-layer channels.
    pub fn new(vb: VarBuilder<'_>, width: usize) -> candle_core::Result<Self> {
        PhysicsNet::new(&vb, width, SHAPE).map(Self)
    }

    /// A copy for serving, its convolutions' weights laid out once
    /// ([`graspline_nets::encoder::Encoder::frozen`]).
    pub(crate) fn frozen(&self) -> candle_core::Result<Self> {
        self.0.frozen().map(Self)
    }

    /// Multiply-adds of one forward pass for one candidate.
    pub fn multiply_adds(width: usize) -> usize {
        PhysicsNet::multiply_adds(width, SHAPE)
    }

    /// Planes [N, 4, 64, 64] in [0, 1] and physics [N, 3]
    /// ([`graspline_nets::encoder::physics_at`]) to corrections [N, 3]:
    /// shift x, y, turn (scaled).
    pub fn forward(&self, x: &Tensor, physics: &Tensor) -> candle_core::Result<Tensor> {
        self.0.forward(x, physics)
    }

    /// The estimates `rows` (the first network's outputs for samples `idx`
    /// of packed images, unmirrored) corrected, averaged over `views`.
    pub(crate) fn refine(
        &self,
        bytes: &[u8],
        idx: &[usize],
        rows: &[Vec<f32>],
        physics: &Tensor,
        views: &[Mirror],
    ) -> Result<Vec<Vec<f32>>, NetError> {
        let device = physics.device();
        let mut sum = vec![vec![0.0f32; 5]; idx.len()];
        for &m in views {
            let before = mirrored(bytes, idx, &vec![m; idx.len()]);
            let mut estimate = rows.to_vec();
            // A mirror is its own inverse: mapping back maps there too.
            estimate.iter_mut().for_each(|r| unmirror_motion(m, r));
            let flat: Vec<f32> = estimate.iter().flatten().copied().collect();
            let estimate_t = Tensor::from_vec(flat, (idx.len(), 5), device)?;
            let x = planes(&before, &estimate, device)?;
            let delta = self.forward(&x, physics)?;
            let out = corrected(&estimate_t, &delta, &centres(&before, device)?)?;
            for (s, mut r) in sum.iter_mut().zip(out.to_vec2::<f32>()?) {
                unmirror_motion(m, &mut r);
                s.iter_mut().zip(r).for_each(|(s, r)| *s += r);
            }
        }
        let n = views.len().max(1) as f32;
        sum.iter_mut().flatten().for_each(|v| *v /= n);
        Ok(sum)
    }
}

/// The refiner's input for packed 2-channel images `before` and an
/// estimate (network output row) for each: before, then after as drawn.
fn planes(before: &[u8], estimate: &[Vec<f32>], device: &Device) -> candle_core::Result<Tensor> {
    let plane = SIDE * SIDE;
    let mut packed = Vec::with_capacity(estimate.len() * 4 * plane);
    for (b, row) in before.chunks_exact(2 * plane).zip(estimate) {
        packed.extend_from_slice(b);
        packed.extend(settled(row, b).1);
    }
    // Two 2-channel images per sample, read as one 4-plane one.
    let idx: Vec<usize> = (0..estimate.len() * 2).collect();
    batch(&packed, &idx, device)?.reshape((estimate.len(), INPUTS, SIDE, SIDE))
}

/// The visible part's centre in each packed image, scaled like the shift,
/// [N, 2].
fn centres(before: &[u8], device: &Device) -> candle_core::Result<Tensor> {
    let plane = SIDE * SIDE;
    let c: Vec<f32> = before
        .chunks_exact(2 * plane)
        .flat_map(|b| Spread::of(&b[plane..]).centre.map(|v| v / SHIFT_SCALE))
        .collect();
    let n = c.len() / 2;
    Tensor::from_vec(c, (n, 2), device)
}

/// The estimate [N, 5] (logit, width, shift x, y, turn; scaled) with the
/// correction [N, 3] applied: the part is turned about where the estimate
/// put its visible centre (`centre` [N, 2] is that centre before
/// closing), then shifted. The logit and width are kept (the served width
/// is measured on the corrected image).
fn corrected(estimate: &Tensor, delta: &Tensor, centre: &Tensor) -> candle_core::Result<Tensor> {
    let col = |t: &Tensor, k: usize| t.narrow(1, k, 1);
    let (t0, a) = (
        (col(estimate, 4)? * f64::from(TURN_SCALE))?,
        (col(delta, 2)? * f64::from(TURN_SCALE))?,
    );
    let (c0, s0, ca, sa) = (t0.cos()?, t0.sin()?, a.cos()?, a.sin()?);
    let (qx, qy) = (col(centre, 0)?, col(centre, 1)?);
    let (sx, sy) = (col(estimate, 2)?, col(estimate, 3)?);
    // Where the estimate puts the visible centre: R(t0) q + s.
    let px = (((&c0 * &qx)? - (&s0 * &qy)?)? + &sx)?;
    let py = (((&s0 * &qx)? + (&c0 * &qy)?)? + &sy)?;
    // Turning by a about p: s' = R(a) (s - p) + p, then shifted.
    let (ux, uy) = ((&sx - &px)?, (&sy - &py)?);
    let fx = ((((&ca * &ux)? - (&sa * &uy)?)? + &px)? + col(delta, 0)?)?;
    let fy = ((((&sa * &ux)? + (&ca * &uy)?)? + &py)? + col(delta, 1)?)?;
    let turn = (col(estimate, 4)? + col(delta, 2)?)?;
    Tensor::cat(
        &[&col(estimate, 0)?, &col(estimate, 1)?, &fx, &fy, &turn],
        1,
    )
}

/// Trains a refiner for the fixed first network `base` on `dir`'s train
/// split (draws as [`crate::net::train`]'s); returns its variables (named
/// under [`REFINER_PREFIX`]) and the history. It starts at no correction,
/// or from the refiner in the Closing weights file `from` (to train one
/// further than an hour allows, in steps anyone can rerun).
pub fn train(
    dir: &Path,
    base: &ClosingNet,
    width: usize,
    config: &TrainConfig,
    options: SetOptions,
    from: Option<&Path>,
    progress: &dyn Fn(usize, usize, usize),
) -> Result<(VarMap, History), NetError> {
    let device = Device::Cpu;
    let vars = VarMap::new();
    let vb = VarBuilder::from_varmap(&vars, DType::F32, &device);
    let refiner = ClosingRefiner::new(vb.pp(REFINER_PREFIX), width)?;
    match from {
        Some(path) => weights::warm_start(&vars, path, REFINER_TRAIN_COMMAND)?,
        None => {
            weights::seeded_init(&vars, config.seed)?;
            // Start at no correction: the first epochs then only improve
            // on the estimate instead of first undoing a random one.
            let head = format!("{REFINER_PREFIX}.head.weight");
            if let Some(w) = vars
                .data()
                .lock()
                .expect("the var map lock is not poisoned")
                .get(&head)
            {
                w.set(&w.as_tensor().zeros_like()?)?;
            }
        }
    }
    let set = TrainingSet::open(dir, options)?;
    let loss = |idx: &[usize], step: Option<u64>| -> Result<Tensor, NetError> {
        let (before, mirrors) = set.draw(idx, step, config.seed);
        let local: Vec<usize> = (0..idx.len()).collect();
        let d = set.physics(idx, &device)?;
        let estimate = base
            .forward(&batch(&before, &local, &device)?, &d)?
            .detach();
        let x = planes(&before, &estimate.to_vec2()?, &device)?;
        let delta = refiner.forward(&x, &d)?;
        let out = corrected(&estimate, &delta, &centres(&before, &device)?)?;
        let logit = out.narrow(1, 0, 1)?.squeeze(1)?;
        let targets = set.targets(idx, &mirrors, &device)?;
        Ok(targets.loss(&logit, &out.narrow(1, 2, 3)?)?)
    };
    let history = fit(&vars, &set.groups, config, &loss, progress)?;
    Ok((vars, history))
}

/// The first network of a Closing weights file (at the width it was
/// trained at), without any refiner it has: what a new refiner corrects.
pub fn load_base(path: &Path) -> Result<ClosingNet, NetError> {
    ClosingNet::of_file(&weights::WeightsFile::open(path, &Device::Cpu)?, path)
}

/// Writes `base`'s first network with the `refiner` variables to `out`
/// (`out` may be `base`): one file serves both. A refiner already in
/// `base` is replaced.
pub fn save_with_refiner(base: &Path, refiner: &VarMap, out: &Path) -> Result<(), NetError> {
    let err = |path: &Path, e: candle_core::Error| NetError::File {
        path: path.display().to_string(),
        reason: e.to_string(),
    };
    // Its first network's terms are checked and kept.
    let file = weights::WeightsFile::open(base, &Device::Cpu)?;
    file.check(&crate::net::terms())?;
    let mut recorded = file.recorded().clone();
    let (key, value) = weights::recorded(&terms());
    recorded.insert(key, value);
    let mut tensors =
        candle_core::safetensors::load(base, &Device::Cpu).map_err(|e| err(base, e))?;
    tensors.retain(|name, _| !name.starts_with(&format!("{REFINER_PREFIX}.")));
    for (name, var) in refiner
        .data()
        .lock()
        .expect("the var map lock is not poisoned")
        .iter()
    {
        tensors.insert(name.clone(), var.as_tensor().clone());
    }
    weights::save_tensors(tensors, recorded, out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rows(t: &Tensor) -> Vec<Vec<f32>> {
        t.to_vec2().unwrap()
    }

    #[test]
    fn a_turn_correction_keeps_the_part_where_the_estimate_put_it() {
        let device = Device::Cpu;
        // logit, width, shift x, y, turn (scaled); centre before (scaled).
        let estimate = Tensor::new(&[[1.5f32, 0.3, 0.4, -0.2, 0.6]], &device).unwrap();
        let centre = Tensor::new(&[[1.2f32, 0.7]], &device).unwrap();
        let none = Tensor::zeros((1, 3), DType::F32, &device).unwrap();
        let same = rows(&corrected(&estimate, &none, &centre).unwrap());
        for (a, b) in same[0].iter().zip(&rows(&estimate)[0]) {
            assert!((a - b).abs() < 1e-6, "{same:?}");
        }
        // Where a motion (scaled) puts the centre q: R(turn) q + shift.
        let moved = |r: &[f32]| {
            let (c, s) = ((r[4] * TURN_SCALE).cos(), (r[4] * TURN_SCALE).sin());
            [c * 1.2 - s * 0.7 + r[2], s * 1.2 + c * 0.7 + r[3]]
        };
        let turn = Tensor::new(&[[0.0f32, 0.0, 0.8]], &device).unwrap();
        let turned = rows(&corrected(&estimate, &turn, &centre).unwrap());
        let (before, after) = (moved(&rows(&estimate)[0]), moved(&turned[0]));
        assert!((before[0] - after[0]).abs() < 1e-5 && (before[1] - after[1]).abs() < 1e-5);
        assert!((turned[0][4] - 1.4).abs() < 1e-6, "{turned:?}");
        assert_eq!(turned[0][..2], [1.5, 0.3], "logit and width are kept");
        // A shift correction moves the part by itself.
        let shift = Tensor::new(&[[0.5f32, -0.25, 0.0]], &device).unwrap();
        let shifted = moved(&rows(&corrected(&estimate, &shift, &centre).unwrap())[0]);
        assert!((shifted[0] - before[0] - 0.5).abs() < 1e-5);
        assert!((shifted[1] - before[1] + 0.25).abs() < 1e-5);
    }
}
