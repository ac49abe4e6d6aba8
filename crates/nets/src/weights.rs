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
    // candle appends a backtrace where RUST_BACKTRACE asks for one; the
    // error stays one line.
    let e = e.to_string();
    let e = e.lines().next().unwrap_or_default();
    NetError::File {
        path: path.display().to_string(),
        reason: format!("does not fit this network ({e}); retrain it with `{train}`"),
    }
}

/// Sets every variable of `vars` from the weights file `path`, to train
/// on from there. Where the file's matrix has fewer columns than the
/// variable (a network that reads more numbers beside the picture than
/// the file's did, such as the density-only networks before friction),
/// its columns come first and the new ones start at zero: training starts
/// from the file's function, blind to the new inputs, and learns to use
/// them. Any other difference is refused.
pub fn warm_start(vars: &VarMap, path: &Path, train: &str) -> Result<(), NetError> {
    let err = |reason: String| NetError::File {
        path: path.display().to_string(),
        reason,
    };
    let file = candle_core::safetensors::load(path, &Device::Cpu)
        .map_err(|e| err(format!("cannot read the weights ({e})")))?;
    let data = vars
        .data()
        .lock()
        .expect("the var map lock is not poisoned");
    for (name, var) in data.iter() {
        let saved = file.get(name).ok_or_else(|| {
            err(format!(
                "has no {name:?} to start from; make a network of this width with `{train}`"
            ))
        })?;
        let (want, have) = (var.dims(), saved.dims());
        let value = if want == have {
            saved.clone()
        } else if let ([rows, cols], [r, c]) = (want, have)
            && rows == r
            && c < cols
        {
            let zeros = Tensor::zeros((*rows, cols - c), saved.dtype(), saved.device())?;
            Tensor::cat(&[saved, &zeros], 1)?
        } else {
            return Err(err(format!(
                "{name:?} is {have:?}, this network's {want:?}; make one with `{train}`"
            )));
        };
        var.set(&value.to_dtype(var.dtype())?)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_warm_start_keeps_the_files_columns_and_zeroes_the_new_ones() {
        let dir = tempfile::Builder::new()
            .prefix("graspline-warm-")
            .tempdir()
            .unwrap();
        let path = dir.path().join("old.safetensors");
        let device = Device::Cpu;
        let old = VarMap::new();
        let vb = VarBuilder::from_varmap(&old, DType::F32, &device);
        candle_nn::linear(3, 2, vb.pp("fc")).unwrap();
        seeded_init(&old, 1).unwrap();
        save(&old, &path).unwrap();

        let new = VarMap::new();
        let vb = VarBuilder::from_varmap(&new, DType::F32, &device);
        let fc = candle_nn::linear(5, 2, vb.pp("fc")).unwrap();
        warm_start(&new, &path, "train it").unwrap();
        let w = fc.weight().to_vec2::<f32>().unwrap();
        let was = old.data().lock().unwrap()["fc.weight"]
            .as_tensor()
            .to_vec2::<f32>()
            .unwrap();
        for (row, was) in w.iter().zip(&was) {
            assert_eq!(&row[..3], &was[..]);
            assert_eq!(&row[3..], [0.0, 0.0]);
        }
        assert!(was.iter().flatten().any(|&v| v != 0.0));

        // Fewer inputs than the file's, or other rows: refused, named.
        let narrow = VarMap::new();
        let vb = VarBuilder::from_varmap(&narrow, DType::F32, &device);
        candle_nn::linear(2, 2, vb.pp("fc")).unwrap();
        let e = warm_start(&narrow, &path, "train it")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("old.safetensors") && e.contains("\"fc.weight\""),
            "{e}"
        );
        let other = VarMap::new();
        let vb = VarBuilder::from_varmap(&other, DType::F32, &device);
        candle_nn::linear(3, 2, vb.pp("head")).unwrap();
        let e = warm_start(&other, &path, "train it")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("no \"head.bias\"") || e.contains("no \"head.weight\""),
            "{e}"
        );
    }
}
