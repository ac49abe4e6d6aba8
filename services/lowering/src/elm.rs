//! The gripper-image extreme learning machine (paper section on the
//! Lowering Model): (b, theta) in, the 51 x 51 tip image out. One hidden
//! layer with fixed random input weights and tanh units; output weights by
//! ridge regression on images rendered by exact geometry.
//!
//! Inputs are (2 b / b_max - 1, cos 2 theta, sin 2 theta): the gripper is
//! the same at theta and theta + pi, and the encoding says so.

use std::collections::HashMap;
use std::path::Path;

use graspline_geometry::GripperGeometry;
use graspline_geometry::math::Real;
use nalgebra::{DMatrix, DVector};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use safetensors::{Dtype, SafeTensors, tensor::TensorView};

use crate::tip_image::{PatchSpec, render_tips};

/// Where the committed model is: `$GRASPLINE_MODELS/lowering_elm.safetensors`
/// when that is set, else the source tree's `models/` (so `cargo run`
/// finds it from any directory).
pub fn default_model_path() -> std::path::PathBuf {
    let dir = std::env::var_os("GRASPLINE_MODELS").map_or_else(
        || Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models"),
        std::path::PathBuf::from,
    );
    dir.join("lowering_elm.safetensors")
}

/// Sizes and training settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ElmConfig {
    /// Hidden units (default 400).
    pub hidden: usize,
    /// Spread of the random input weights (default 6).
    pub input_scale: f64,
    /// Ridge penalty, times the number of patterns (default 1e-6).
    pub ridge: f64,
    /// Seed of the random layer.
    pub seed: u64,
    /// Training grid step of b, m (default 1 mm).
    pub b_step_m: Real,
    /// Largest b trained, m (default 0.12: the gripper's 8 cm plus twice
    /// the 2 cm translation, because the search scores each tip of a
    /// translated gripper on its own and the far tip's inner face then
    /// sits up to b_max / 2 + t_max from the candidate).
    pub b_max_m: Real,
    /// Training grid step of theta, degrees (default 1).
    pub theta_step_deg: Real,
}

impl Default for ElmConfig {
    fn default() -> Self {
        Self {
            hidden: 400,
            input_scale: 6.0,
            ridge: 1e-6,
            seed: 1,
            b_step_m: 0.001,
            b_max_m: 0.12,
            theta_step_deg: 1.0,
        }
    }
}

/// Why a model file was refused.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// Missing or unreadable.
    #[error(
        "{path}: cannot read the Lowering model ({error}); train it with `graspline train lowering`"
    )]
    Read {
        /// The file.
        path: String,
        /// Why.
        error: std::io::Error,
    },
    /// Not safetensors.
    #[error("{path}: not a safetensors file ({reason})")]
    Format {
        /// The file.
        path: String,
        /// Why.
        reason: String,
    },
    /// A tensor is missing or has the wrong shape or type.
    #[error("{path}: tensor {tensor:?} should be F32 {expected:?}, found {found}")]
    Shape {
        /// The file.
        path: String,
        /// Which tensor.
        tensor: &'static str,
        /// Expected shape.
        expected: Vec<usize>,
        /// What is there.
        found: String,
    },
}

/// Hidden units of a guard ELM ([`Elm::for_guard`]).
pub const GUARD_HIDDEN: usize = 600;
/// Spread of a guard ELM's random input weights.
pub const GUARD_INPUT_SCALE: f64 = 10.0;

/// A trained gripper-image ELM.
#[derive(Debug, Clone, PartialEq)]
pub struct Elm {
    w: DMatrix<f32>,
    c: DVector<f32>,
    beta: DMatrix<f32>,
    /// The patch it predicts.
    pub patch: PatchSpec,
    /// The largest opening it was trained for, m (beyond the gripper's).
    pub b_max_m: Real,
}

fn features(b: Real, theta: Real, b_max: Real) -> [f64; 3] {
    [
        f64::from(2.0 * b / b_max - 1.0),
        f64::from((2.0 * theta).cos()),
        f64::from((2.0 * theta).sin()),
    ]
}

impl Elm {
    /// CRC-32 of every weight and of the patch and range it was made
    /// for: what a cache of tables computed from it is keyed by.
    pub fn fingerprint(&self) -> u32 {
        let mut h = crc32fast::Hasher::new();
        for m in [self.w.as_slice(), self.c.as_slice(), self.beta.as_slice()] {
            for v in m {
                h.update(&v.to_le_bytes());
            }
        }
        h.update(&self.patch.side_px.to_le_bytes());
        h.update(&self.patch.m_per_px.to_le_bytes());
        h.update(&self.b_max_m.to_le_bytes());
        h.finalize()
    }

    fn hidden64(w: &DMatrix<f64>, c: &DVector<f64>, x: [f64; 3]) -> DVector<f64> {
        DVector::from_fn(w.nrows(), |j, _| {
            (w[(j, 0)] * x[0] + w[(j, 1)] * x[1] + w[(j, 2)] * x[2] + c[j]).tanh()
        })
    }

    /// Trains on the grid of (b, theta) of `config`, calling `progress`
    /// with the fraction done.
    pub fn train(
        config: &ElmConfig,
        geometry: &GripperGeometry,
        patch: PatchSpec,
        progress: &dyn Fn(f32),
    ) -> Self {
        let l = config.hidden;
        let pixels = (patch.side_px * patch.side_px) as usize;
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        let w = DMatrix::from_fn(l, 3, |_, _| {
            config.input_scale * (rng.random::<f64>() * 2.0 - 1.0)
        });
        let c = DVector::from_fn(l, |_, _| {
            config.input_scale * (rng.random::<f64>() * 2.0 - 1.0)
        });
        let bs: Vec<Real> = (0..=(config.b_max_m / config.b_step_m).round() as usize)
            .map(|i| i as Real * config.b_step_m)
            .collect();
        let thetas: Vec<Real> = (0..(180.0 / config.theta_step_deg).round() as usize)
            .map(|i| (i as Real * config.theta_step_deg).to_radians())
            .collect();
        let mut hth = DMatrix::<f64>::zeros(l, l);
        let mut hty = DMatrix::<f64>::zeros(l, pixels);
        let total = bs.len() * thetas.len();
        let mut done = 0;
        for &b in &bs {
            for &theta in &thetas {
                let h = Self::hidden64(&w, &c, features(b, theta, config.b_max_m));
                hth.ger(1.0, &h, &h, 1.0);
                for (p, on) in render_tips(geometry, &patch, b, theta)
                    .into_iter()
                    .enumerate()
                {
                    if on {
                        let mut col = hty.column_mut(p);
                        col += &h;
                    }
                }
                done += 1;
                if done % 256 == 0 {
                    progress(done as f32 / total as f32);
                }
            }
        }
        for j in 0..l {
            hth[(j, j)] += config.ridge * total as f64;
        }
        // Symmetric positive definite by construction (ridge > 0).
        let beta = hth
            .cholesky()
            .expect("H^T H + ridge I is positive definite")
            .solve(&hty);
        progress(1.0);
        Self {
            w: w.map(|v| v as f32),
            c: c.map(|v| v as f32),
            beta: beta.map(|v| v as f32),
            patch,
            b_max_m: config.b_max_m,
        }
    }

    /// The raw outputs for one pose, row-major (a pixel is set above 0.5).
    pub fn outputs(&self, b_m: Real, theta_rad: Real) -> Vec<f32> {
        let x = features(b_m, theta_rad, self.b_max_m).map(|v| v as f32);
        let h = DVector::from_fn(self.w.nrows(), |j, _| {
            (self.w[(j, 0)] * x[0] + self.w[(j, 1)] * x[1] + self.w[(j, 2)] * x[2] + self.c[j])
                .tanh()
        });
        self.beta.tr_mul(&h).iter().copied().collect()
    }

    /// The predicted tip image (row-major, set where the output > 0.5).
    pub fn predict(&self, b_m: Real, theta_rad: Real) -> Vec<bool> {
        self.outputs(b_m, theta_rad)
            .iter()
            .map(|&y| y > 0.5)
            .collect()
    }

    /// Raw outputs (pixels x poses) for a batch of (b, theta): one matrix
    /// product for the whole batch.
    pub fn forward_batch(&self, poses: &[(Real, Real)]) -> DMatrix<f32> {
        let x = DMatrix::from_fn(3, poses.len(), |r, k| {
            let (b, theta) = poses[k];
            features(b, theta, self.b_max_m)[r] as f32
        });
        let mut h = &self.w * x;
        for (mut col, _) in h.column_iter_mut().zip(0..) {
            col += &self.c;
            col.apply(|v| *v = v.tanh());
        }
        self.beta.tr_mul(&h)
    }

    /// Hidden units.
    pub fn hidden(&self) -> usize {
        self.w.nrows()
    }

    /// The ELM of `geometry`'s tips grown by `clearance_m` on every side
    /// (their guard, [`GripperGeometry::guarded`]), trained as this one
    /// was (its hidden units, patch and range; the default settings of
    /// `graspline train lowering`, which made the committed model): the
    /// search on its images keeps the clearance exactly as the twin does.
    /// Training takes about a second, so the model is kept in `cache`,
    /// named by a CRC-32 of this model and the guard; a file that does not
    /// load is trained again and rewritten.
    pub fn for_guard(
        &self,
        geometry: &GripperGeometry,
        clearance_m: Real,
        cache: Option<&Path>,
    ) -> Self {
        let guard = geometry.guarded(clearance_m);
        let config = ElmConfig {
            hidden: GUARD_HIDDEN.max(self.hidden()),
            input_scale: GUARD_INPUT_SCALE,
            b_max_m: self.b_max_m,
            ..ElmConfig::default()
        };
        let train = || Self::train(&config, &guard, self.patch, &|_| {});
        let Some(dir) = cache else {
            return train();
        };
        let mut h = crc32fast::Hasher::new();
        h.update(&self.fingerprint().to_le_bytes());
        for v in [guard.tip_depth_m, guard.tip_width_m, guard.b_max_m] {
            h.update(&v.to_le_bytes());
        }
        let path = dir.join(format!("elm-guard-{:08x}.safetensors", h.finalize()));
        if let Ok(elm) = Self::load(&path)
            && elm.hidden() == config.hidden
            && elm.patch == self.patch
        {
            return elm;
        }
        let elm = train();
        let tmp = dir.join(format!(".elm-guard.{}", std::process::id()));
        let written = std::fs::create_dir_all(dir)
            .and_then(|()| elm.save(&tmp))
            .and_then(|()| std::fs::rename(&tmp, &path));
        if let Err(e) = written {
            let _ = std::fs::remove_file(&tmp);
            tracing::debug!("guard ELM not cached in {}: {e}", dir.display());
        }
        elm
    }

    /// Writes the model as safetensors (`w` L x 3, `c` L, `beta` L x P,
    /// `meta` [side_px, m_per_px, b_max_m]).
    pub fn save(&self, path: &Path) -> std::io::Result<()> {
        let meta = [self.patch.side_px as f32, self.patch.m_per_px, self.b_max_m];
        let bytes = |m: &[f32]| m.iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>();
        // nalgebra is column-major; store row-major as safetensors expects.
        let (wt, bt) = (self.w.transpose(), self.beta.transpose());
        let buffers = [
            (
                "beta",
                vec![self.beta.nrows(), self.beta.ncols()],
                bytes(bt.as_slice()),
            ),
            ("c", vec![self.c.len()], bytes(self.c.as_slice())),
            ("meta", vec![3], bytes(&meta)),
            ("w", vec![self.w.nrows(), 3], bytes(wt.as_slice())),
        ];
        let views: Vec<(&str, TensorView<'_>)> = buffers
            .iter()
            .map(|(n, shape, data)| {
                (
                    *n,
                    TensorView::new(Dtype::F32, shape.clone(), data).expect("shapes match"),
                )
            })
            .collect();
        let out = safetensors::serialize(views, None).map_err(std::io::Error::other)?;
        std::fs::write(path, out)
    }

    /// Loads a model, checking every tensor's type and shape.
    pub fn load(path: &Path) -> Result<Self, ModelError> {
        let name = path.display().to_string();
        let data = std::fs::read(path).map_err(|error| ModelError::Read {
            path: name.clone(),
            error,
        })?;
        let st = SafeTensors::deserialize(&data).map_err(|e| ModelError::Format {
            path: name.clone(),
            reason: e.to_string(),
        })?;
        let mut tensors = HashMap::new();
        for (n, view) in st.tensors() {
            tensors.insert(n, view);
        }
        let get = |tensor: &'static str,
                   expected: Vec<Option<usize>>|
         -> Result<(Vec<usize>, Vec<f32>), ModelError> {
            let shape_err = |found: String| ModelError::Shape {
                path: name.clone(),
                tensor,
                expected: expected.iter().map(|d| d.unwrap_or(0)).collect(),
                found,
            };
            let view = tensors
                .get(tensor)
                .ok_or_else(|| shape_err("nothing".into()))?;
            let shape = view.shape().to_vec();
            let fits = shape.len() == expected.len()
                && shape
                    .iter()
                    .zip(&expected)
                    .all(|(s, e)| e.is_none_or(|e| e == *s));
            if view.dtype() != Dtype::F32 || !fits {
                return Err(shape_err(format!("{:?} {:?}", view.dtype(), shape)));
            }
            let values = view
                .data()
                .chunks(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect();
            Ok((shape, values))
        };
        let (_, meta) = get("meta", vec![Some(3)])?;
        let side = meta[0] as u32;
        let pixels = (side * side) as usize;
        let (w_shape, w) = get("w", vec![None, Some(3)])?;
        let l = w_shape[0];
        let (_, c) = get("c", vec![Some(l)])?;
        let (_, beta) = get("beta", vec![Some(l), Some(pixels)])?;
        Ok(Self {
            w: DMatrix::from_row_slice(l, 3, &w),
            c: DVector::from_vec(c),
            beta: DMatrix::from_row_slice(l, pixels, &beta),
            patch: PatchSpec {
                side_px: side,
                m_per_px: meta[1],
            },
            b_max_m: meta[2],
        })
    }
}

/// The paper's error metric over `samples` random (b, theta): wrongly
/// predicted pixels per pattern, (mean, max).
pub fn pixel_errors(
    elm: &Elm,
    geometry: &GripperGeometry,
    samples: usize,
    seed: u64,
) -> (f64, usize) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut total = 0usize;
    let mut worst = 0usize;
    for _ in 0..samples {
        let b = rng.random_range(0.0..=elm.b_max_m);
        let theta = rng.random_range(0.0..std::f32::consts::PI);
        let truth = render_tips(geometry, &elm.patch, b, theta);
        let wrong = elm
            .predict(b, theta)
            .iter()
            .zip(&truth)
            .filter(|(a, b)| a != b)
            .count();
        total += wrong;
        worst = worst.max(wrong);
    }
    (total as f64 / samples.max(1) as f64, worst)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> (Elm, GripperGeometry) {
        let geometry = GripperGeometry::default();
        let config = ElmConfig {
            hidden: 120,
            b_step_m: 0.004,
            theta_step_deg: 6.0,
            ..ElmConfig::default()
        };
        (
            Elm::train(&config, &geometry, PatchSpec::default(), &|_| {}),
            geometry,
        )
    }

    #[test]
    fn a_tiny_elm_beats_predicting_no_tips_at_all() {
        let (elm, geometry) = tiny();
        let (mean, _) = pixel_errors(&elm, &geometry, 50, 3);
        // Predicting an empty image is wrong on every tip pixel (~120).
        assert!(mean < 60.0, "mean wrong pixels {mean}");
    }

    #[test]
    fn a_saved_model_loads_back_identical_and_bad_files_are_named() {
        let (elm, _) = tiny();
        let tmp = tempfile::Builder::new()
            .prefix("graspline-elm-")
            .tempdir()
            .unwrap();
        let dir = tmp.path();
        let path = dir.join("elm.safetensors");
        elm.save(&path).unwrap();
        assert_eq!(Elm::load(&path).unwrap(), elm);
        let missing = Elm::load(&dir.join("none.safetensors")).unwrap_err();
        assert!(
            missing.to_string().contains("graspline train lowering"),
            "{missing}"
        );
        std::fs::write(dir.join("junk.safetensors"), b"junk").unwrap();
        assert!(matches!(
            Elm::load(&dir.join("junk.safetensors")),
            Err(ModelError::Format { .. })
        ));
    }
}
