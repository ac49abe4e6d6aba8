//! The closed / pushed-out classifier: a network of its own for the one
//! decision the Closing stage drops candidates on, where the first
//! network shares its features with the motion.
//!
//! Why a second network rather than a heavier weight on the first one's
//! logit: the first network's features serve the motion, the width and
//! the decision at once, and its loss is mostly the motion (the
//! displacement of the part's pixels), while whether the tips hold the
//! part is decided at the two contacts. A refiner that also corrected the
//! logit made the decision worse (see [`crate::refine`]).
//!
//! The classifier has the first network's shape (the image after lowering
//! and the density, [`graspline_nets::encoder::DensityNet`]) and one
//! output, trained on binary cross-entropy alone. Where a Closing weights
//! file has one (its variables under [`CLASSIFIER_PREFIX`]), its logit
//! replaces the first network's for closed / pushed out; the motion and
//! the refiner are unchanged.

use std::path::Path;

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use graspline_nets::encoder::{DensityNet, DensityNetShape, batch};
use graspline_nets::mirror::{Mirror, mean_over_mirrors};
use graspline_nets::train::{History, TrainConfig, bce_with_logits, fit};
use graspline_nets::{NetError, weights};

use crate::net::TrainingSet;

/// Where the classifier's variables sit in the Closing weights file.
pub const CLASSIFIER_PREFIX: &str = "closed";
/// The command that adds a classifier to a Closing weights file.
pub const CLASSIFIER_TRAIN_COMMAND: &str = "graspline train closing-classifier";

/// Reads the 2-channel image before closing; gives the closed logit.
const SHAPE: DensityNetShape = DensityNetShape {
    inputs: 2,
    hidden: 128,
    outputs: 1,
};

/// The network.
#[derive(Debug, Clone)]
pub struct ClosedClassifier(DensityNet);

impl ClosedClassifier {
    /// Builds (or loads) the classifier of `width` first-layer channels.
    pub fn new(vb: VarBuilder<'_>, width: usize) -> candle_core::Result<Self> {
        DensityNet::new(&vb, width, SHAPE).map(Self)
    }

    /// Multiply-adds of one forward pass for one candidate.
    pub fn multiply_adds(width: usize) -> usize {
        DensityNet::multiply_adds(width, SHAPE)
    }

    /// Images [N, 2, 64, 64] in [0, 1] and densities [N] in kg/m^3 to
    /// closed logits [N, 1].
    pub fn forward(&self, x: &Tensor, density: &Tensor) -> candle_core::Result<Tensor> {
        self.0.forward(x, density)
    }

    /// The closed logit of samples `idx` of packed images, averaged over
    /// `views` (closed / pushed out is the same in every mirror).
    pub(crate) fn logits(
        &self,
        bytes: &[u8],
        idx: &[usize],
        density: &Tensor,
        views: &[Mirror],
    ) -> candle_core::Result<Vec<f32>> {
        let rows = mean_over_mirrors(
            bytes,
            idx,
            views,
            density.device(),
            &|x| self.forward(x, density),
            &|_, _| {},
        )?;
        Ok(rows.into_iter().map(|r| r[0]).collect())
    }
}

/// Trains a classifier on `dir`'s train split (draws as
/// [`crate::net::train`]'s: the four mirrors, `ceiling_share` of them
/// from the serving chain's image); returns its variables (named under
/// [`CLASSIFIER_PREFIX`]) and the history. Starts from seeded weights or
/// from the classifier in the Closing weights file `from`.
pub fn train(
    dir: &Path,
    width: usize,
    config: &TrainConfig,
    ceiling_share: f64,
    from: Option<&Path>,
    progress: &dyn Fn(usize, usize, usize),
) -> Result<(VarMap, History), NetError> {
    let device = Device::Cpu;
    let mut vars = VarMap::new();
    let vb = VarBuilder::from_varmap(&vars, DType::F32, &device);
    let classifier = ClosedClassifier::new(vb.pp(CLASSIFIER_PREFIX), width)?;
    match from {
        Some(path) => vars.load(path).map_err(|e| NetError::File {
            path: path.display().to_string(),
            reason: format!(
                "no closed / pushed-out classifier of width {width} to start from ({e}); \
                 make one with `{CLASSIFIER_TRAIN_COMMAND}`"
            ),
        })?,
        None => weights::seeded_init(&vars, config.seed)?,
    }
    let set = TrainingSet::open(dir, ceiling_share)?;
    let loss = |idx: &[usize], step: Option<u64>| -> Result<Tensor, NetError> {
        let (before, _) = set.draw(idx, step, config.seed);
        let local: Vec<usize> = (0..idx.len()).collect();
        let logit = classifier
            .forward(
                &batch(&before, &local, &device)?,
                &set.densities(idx, &device)?,
            )?
            .squeeze(1)?;
        Ok(bce_with_logits(&logit, &set.closed(idx, &device)?)?)
    };
    let history = fit(&vars, &set.groups, config, &loss, progress)?;
    Ok((vars, history))
}
