//! Seeded initialisation and weights files.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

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

/// What a network's numbers mean beyond its tensors' shapes: the scale
/// of the picture, what each number beside it is divided by, what each
/// output is in. A file trained on other terms has the same shapes and
/// would load without complaint, yet misread every candidate. So a file
/// records the terms of each network it holds, and loading checks them.
#[derive(Debug, Clone, PartialEq)]
pub struct Terms {
    /// The network's name in the file, `closing` say.
    pub network: &'static str,
    /// Its terms, `; `-separated, each naming one input or output and its
    /// scale (built from the constants the code reads them with, so
    /// changing one changes the terms).
    pub terms: String,
    /// The command that trains a network on these terms.
    pub train: &'static str,
}

impl Terms {
    fn key(&self) -> String {
        format!("graspline.{}", self.network)
    }
}

/// A weights file: its tensors, shape-checked as a network asks for them,
/// and the terms it records.
pub struct WeightsFile<'a> {
    /// The tensors.
    pub vars: VarBuilder<'a>,
    recorded: HashMap<String, String>,
    shapes: HashMap<String, Vec<usize>>,
    path: PathBuf,
}

impl WeightsFile<'_> {
    /// Reads `path`; errors name the file.
    pub fn open(path: &Path, device: &Device) -> Result<Self, NetError> {
        let err = |reason: String| NetError::File {
            path: path.display().to_string(),
            reason,
        };
        let bytes =
            std::fs::read(path).map_err(|e| err(format!("cannot read the weights ({e})")))?;
        let (_, header) = safetensors::SafeTensors::read_metadata(&bytes)
            .map_err(|e| err(format!("not a safetensors file ({e})")))?;
        let recorded = header.metadata().clone().unwrap_or_default();
        let shapes = header
            .tensors()
            .into_iter()
            .map(|(name, info)| (name, info.shape.clone()))
            .collect();
        let vars = VarBuilder::from_buffered_safetensors(bytes, DType::F32, device)
            .map_err(|e| err(e.to_string()))?;
        Ok(Self {
            vars,
            recorded,
            shapes,
            path: path.to_owned(),
        })
    }

    /// First-layer channels of the network whose variables start with
    /// `prefix` (`""`, or `"refine."` for the Closing refiner), read from
    /// its first convolution's weights: a file serves at the width it was
    /// trained at, whatever `graspline train --width` made it.
    pub fn width(&self, prefix: &str, train: &str) -> Result<usize, NetError> {
        let name = format!("{prefix}c1.weight");
        match self.shapes.get(&name).map(Vec::as_slice) {
            Some([width, ..]) if *width > 0 => Ok(*width),
            _ => Err(NetError::File {
                path: self.path.display().to_string(),
                reason: format!(
                    "has no {name:?} to read the network's width from; retrain it with `{train}`"
                ),
            }),
        }
    }

    /// Refuses the file unless it records exactly `want` for its network,
    /// naming the first term that differs.
    pub fn check(&self, want: &Terms) -> Result<(), NetError> {
        let err = |reason: String| NetError::File {
            path: self.path.display().to_string(),
            reason,
        };
        let Some(have) = self.recorded.get(&want.key()) else {
            let mut others: Vec<&str> = self
                .recorded
                .keys()
                .filter_map(|k| k.strip_prefix("graspline."))
                .collect();
            others.sort_unstable();
            let why = if others.is_empty() {
                "made before files recorded them, or by another tool".to_owned()
            } else {
                format!("it holds a {} network's weights", others.join(" and a "))
            };
            return Err(err(format!(
                "records no terms for a {} network ({why}); retrain it with `{}`",
                want.network, want.train
            )));
        };
        if *have == want.terms {
            return Ok(());
        }
        let (mut old, mut new) = (have.split("; "), want.terms.split("; "));
        let (old, new) = loop {
            match (old.next(), new.next()) {
                (Some(a), Some(b)) if a == b => continue,
                (a, b) => break (a.unwrap_or("(nothing)"), b.unwrap_or("(nothing)")),
            }
        };
        Err(err(format!(
            "its {} network was trained on \"{old}\" where this build reads \"{new}\"; \
             retrain it with `{}`",
            want.network, want.train
        )))
    }

    /// The terms the file records, to write them again beside other
    /// tensors ([`save_tensors`]).
    pub fn recorded(&self) -> &HashMap<String, String> {
        &self.recorded
    }
}

/// Saves every variable with the terms of the network they make.
pub fn save(vars: &VarMap, path: &Path, terms: &Terms) -> Result<(), NetError> {
    let tensors = vars
        .data()
        .lock()
        .expect("the var map lock is not poisoned")
        .iter()
        .map(|(name, var)| (name.clone(), var.as_tensor().clone()))
        .collect();
    save_tensors(tensors, HashMap::from([recorded(terms)]), path)
}

/// Writes `tensors` (the file sorts them by name, so its bytes depend on
/// the values only) recording `terms` (key to terms, as
/// [`WeightsFile::recorded`] gives them).
pub fn save_tensors(
    tensors: HashMap<String, Tensor>,
    terms: HashMap<String, String>,
    path: &Path,
) -> Result<(), NetError> {
    let err = |path: &Path, reason: String| NetError::File {
        path: path.display().to_string(),
        reason,
    };
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| err(dir, e.to_string()))?;
    }
    safetensors::serialize_to_file(tensors, Some(terms), path).map_err(|e| err(path, e.to_string()))
}

/// `terms` as [`save_tensors`] records it beside others.
pub fn recorded(terms: &Terms) -> (String, String) {
    (terms.key(), terms.terms.clone())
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

    fn terms(terms: &str) -> Terms {
        Terms {
            network: "test",
            terms: terms.into(),
            train: "train it",
        }
    }

    #[test]
    fn a_file_loads_on_its_own_terms_and_is_refused_by_the_first_that_differs() {
        let dir = tempfile::Builder::new()
            .prefix("graspline-terms-")
            .tempdir()
            .unwrap();
        let path = dir.path().join("w.safetensors");
        let vars = VarMap::new();
        let vb = VarBuilder::from_varmap(&vars, DType::F32, &Device::Cpu);
        candle_nn::linear(3, 2, vb.pp("fc")).unwrap();
        save(
            &vars,
            &path,
            &terms("picture: 64 px; area / 0.01 m^2; logit"),
        )
        .unwrap();

        let file = WeightsFile::open(&path, &Device::Cpu).unwrap();
        file.check(&terms("picture: 64 px; area / 0.01 m^2; logit"))
            .unwrap();
        let e = file
            .check(&terms("picture: 64 px; area / 0.001 m^2; logit"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("w.safetensors")
                && e.contains(
                    "trained on \"area / 0.01 m^2\" where this build reads \"area / 0.001 m^2\""
                )
                && e.contains("`train it`"),
            "{e}"
        );
        let e = file
            .check(&terms("picture: 64 px; area / 0.01 m^2; logit; margin"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("\"(nothing)\" where this build reads \"margin\""),
            "{e}"
        );
        let other = Terms {
            network: "refiner",
            ..terms("picture: 64 px; area / 0.01 m^2; logit")
        };
        let e = file.check(&other).unwrap_err().to_string();
        assert!(
            e.contains(
                "records no terms for a refiner network (it holds a test network's weights)"
            ),
            "{e}"
        );
    }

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
        save(&old, &path, &terms("a; b")).unwrap();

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
