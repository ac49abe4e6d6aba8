//! Seeded initialisation and weights files.

use std::path::Path;

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::NetError;

/// Re-initialises every variable of `vars` from `seed`, in name order:
/// weights Kaiming-uniform for their fan-in, biases zero (candle's own
/// initialiser draws from an unseedable generator).
pub fn seeded_init(vars: &VarMap, seed: u64) -> Result<(), NetError> {
    let data = vars
        .data()
        .lock()
        .expect("the var map lock is not poisoned");
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for name in names {
        let var = &data[name];
        let dims = var.dims().to_vec();
        let n: usize = dims.iter().product();
        let values: Vec<f32> = if name.ends_with("bias") || dims.len() == 1 {
            vec![0.0; n]
        } else {
            let fan_in: usize = dims[1..].iter().product();
            let bound = (6.0 / fan_in.max(1) as f32).sqrt();
            (0..n).map(|_| rng.random_range(-bound..bound)).collect()
        };
        var.set(&Tensor::from_vec(values, dims, var.device())?)?;
    }
    Ok(())
}

/// A var builder over a weights file, every tensor checked against the
/// shape the network asks for; errors name the file.
pub fn load<'a>(path: &Path, device: &Device) -> Result<VarBuilder<'a>, NetError> {
    let err = |reason: String| NetError::File {
        path: path.display().to_string(),
        reason,
    };
    let bytes = std::fs::read(path).map_err(|e| err(format!("cannot read the weights ({e})")))?;
    safetensors::SafeTensors::deserialize(&bytes)
        .map_err(|e| err(format!("not a safetensors file ({e})")))?;
    VarBuilder::from_buffered_safetensors(bytes, DType::F32, device).map_err(|e| err(e.to_string()))
}

/// Saves every variable (names sorted, so the bytes depend on the values
/// only).
pub fn save(vars: &VarMap, path: &Path) -> Result<(), NetError> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| NetError::File {
            path: dir.display().to_string(),
            reason: e.to_string(),
        })?;
    }
    vars.save(path).map_err(|e| NetError::File {
        path: path.display().to_string(),
        reason: e.to_string(),
    })
}

/// Wraps a shape or lookup error from building a network on a loaded file
/// so it names the file and says what to do.
pub fn refused(path: &Path, e: candle_core::Error, train: &str) -> NetError {
    NetError::File {
        path: path.display().to_string(),
        reason: format!("does not fit this network ({e}); retrain it with `{train}`"),
    }
}
