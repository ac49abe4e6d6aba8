//! A split of a simulator dataset (`graspline sim dataset`) in memory.

use std::path::Path;

use safetensors::{Dtype, SafeTensors};

use crate::NetError;

/// The named tensors of every shard of one split, concatenated.
#[derive(Debug, Clone, Default)]
pub struct Split {
    /// Samples.
    pub len: usize,
    /// The tensors, in name order.
    pub tensors: Vec<Column>,
}

/// One named tensor of a split, all its samples.
#[derive(Debug, Clone)]
pub struct Column {
    /// Tensor name.
    pub name: String,
    /// Element type as stored.
    pub dtype: Dtype,
    /// Shape of one sample.
    pub shape: Vec<usize>,
    /// Little-endian bytes of all samples.
    pub data: Vec<u8>,
}

impl Split {
    /// Reads the shards of `split` ("train" or "test") under `dir`: those
    /// its `manifest.json` lists where there is one (so shards left by an
    /// earlier, larger run in the same folder are not mixed in), else every
    /// `{split}-*.safetensors`.
    pub fn open(dir: &Path, split: &str) -> Result<Self, NetError> {
        let err = |path: &Path, reason: String| NetError::File {
            path: path.display().to_string(),
            reason,
        };
        let manifest = dir.join("manifest.json");
        let files = if manifest.is_file() {
            let text =
                std::fs::read_to_string(&manifest).map_err(|e| err(&manifest, e.to_string()))?;
            let value: serde_json::Value =
                serde_json::from_str(&text).map_err(|e| err(&manifest, e.to_string()))?;
            let names = value[split]["shards"].as_array().ok_or_else(|| {
                err(
                    &manifest,
                    format!("has no list of {split} shards ({split}.shards)"),
                )
            })?;
            names
                .iter()
                .map(|n| {
                    n.as_str().map(|n| dir.join(n)).ok_or_else(|| {
                        err(
                            &manifest,
                            format!("{split}.shards holds {n}, not a file name"),
                        )
                    })
                })
                .collect::<Result<Vec<_>, _>>()?
        } else {
            let mut files: Vec<_> = std::fs::read_dir(dir)
                .map_err(|e| {
                    err(
                        dir,
                        format!(
                            "{e}; make it with `graspline sim dataset --out {}`",
                            dir.display()
                        ),
                    )
                })?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| {
                    p.file_name().and_then(|n| n.to_str()).is_some_and(|n| {
                        n.starts_with(&format!("{split}-")) && n.ends_with(".safetensors")
                    })
                })
                .collect();
            files.sort();
            files
        };
        if files.is_empty() {
            return Err(err(dir, format!("no {split}-*.safetensors shards")));
        }
        let mut out = Split::default();
        for file in &files {
            let bytes = std::fs::read(file).map_err(|e| err(file, e.to_string()))?;
            let st = SafeTensors::deserialize(&bytes).map_err(|e| err(file, e.to_string()))?;
            let mut n = None;
            let mut names: Vec<String> = st.names().into_iter().map(str::to_owned).collect();
            names.sort();
            // Every shard must hold the same tensors, or a column would
            // come out shorter than `len`.
            if !out.tensors.is_empty() && out.tensors.iter().map(|c| &c.name).ne(names.iter()) {
                let earlier: Vec<&str> = out.tensors.iter().map(|c| c.name.as_str()).collect();
                return Err(err(
                    file,
                    format!("holds tensors {names:?}, earlier shards {earlier:?}"),
                ));
            }
            for name in names {
                let view = st.tensor(&name).map_err(|e| err(file, e.to_string()))?;
                let shape = view.shape().to_vec();
                let rows = *shape
                    .first()
                    .ok_or_else(|| err(file, format!("{name} is a scalar")))?;
                if n.is_some_and(|n| n != rows) {
                    return Err(err(
                        file,
                        format!("{name} has {rows} samples, others {n:?}"),
                    ));
                }
                n = Some(rows);
                let dtype = view.dtype();
                match out.tensors.iter_mut().find(|c| c.name == name) {
                    Some(c) if c.shape == shape[1..] && c.dtype == dtype => {
                        c.data.extend_from_slice(view.data())
                    }
                    Some(c) => {
                        return Err(err(
                            file,
                            format!(
                                "{name} is {dtype:?} {:?} per sample, earlier shards {:?} {:?}",
                                &shape[1..],
                                c.dtype,
                                c.shape
                            ),
                        ));
                    }
                    None => out.tensors.push(Column {
                        name,
                        dtype,
                        shape: shape[1..].to_vec(),
                        data: view.data().to_vec(),
                    }),
                }
            }
            out.len += n.unwrap_or(0);
        }
        Ok(out)
    }

    /// The tensor `name`, refused unless stored as `dtype`: a file with
    /// the right names but other element types would otherwise be misread.
    fn find(&self, name: &str, dtype: Dtype) -> Result<&Column, NetError> {
        let c = self
            .tensors
            .iter()
            .find(|c| c.name == name)
            .ok_or_else(|| NetError::Input(format!("the dataset has no tensor {name:?}")))?;
        if c.dtype != dtype {
            return Err(NetError::Input(format!(
                "the dataset's {name:?} is {:?}, expected {dtype:?}",
                c.dtype
            )));
        }
        Ok(c)
    }

    /// A U8 tensor's bytes and per-sample shape.
    pub fn u8s(&self, name: &str) -> Result<(&[u8], &[usize]), NetError> {
        let c = self.find(name, Dtype::U8)?;
        Ok((&c.data, &c.shape))
    }

    /// A U8 tensor's bytes and per-sample shape, moved out of the split
    /// (its column is left empty): a training set keeps gigabytes of
    /// images and need not hold two copies while it starts.
    pub fn take_u8s(&mut self, name: &str) -> Result<(Vec<u8>, Vec<usize>), NetError> {
        self.find(name, Dtype::U8)?;
        let c = self
            .tensors
            .iter_mut()
            .find(|c| c.name == name)
            .expect("found above");
        Ok((std::mem::take(&mut c.data), c.shape.clone()))
    }

    /// An F32 tensor's values and per-sample shape.
    pub fn f32s(&self, name: &str) -> Result<(Vec<f32>, &[usize]), NetError> {
        let c = self.find(name, Dtype::F32)?;
        Ok((
            c.data
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect(),
            &c.shape,
        ))
    }

    /// A U64 tensor's values (such as `object_id`).
    pub fn u64s(&self, name: &str) -> Result<Vec<u64>, NetError> {
        let c = self.find(name, Dtype::U64)?;
        Ok(c.data
            .chunks_exact(8)
            .map(|b| u64::from_le_bytes(b.try_into().expect("chunks of 8")))
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use safetensors::tensor::TensorView;

    use super::*;

    #[test]
    fn a_tensor_of_the_right_name_and_another_type_is_refused() {
        let dir = tempfile::Builder::new()
            .prefix("graspline-split-")
            .tempdir()
            .unwrap();
        let (labels, ids) = ([0u8; 8], [7u8; 16]);
        let views = [
            (
                "label",
                TensorView::new(Dtype::F32, vec![2], &labels).unwrap(),
            ),
            (
                "object_id",
                TensorView::new(Dtype::U64, vec![2], &ids).unwrap(),
            ),
        ];
        let bytes = safetensors::serialize(views, None).unwrap();
        std::fs::write(dir.path().join("train-00000.safetensors"), bytes).unwrap();
        let split = Split::open(dir.path(), "train").unwrap();
        assert_eq!(split.len, 2);
        let err = split.u8s("label").unwrap_err().to_string();
        assert!(err.contains("\"label\" is F32, expected U8"), "{err}");
        assert_eq!(split.f32s("label").unwrap().0, [0.0, 0.0]);
        assert_eq!(split.u64s("object_id").unwrap().len(), 2);
        assert!(split.u8s("input").is_err());
    }

    /// A shard of `n` samples with a U8 `label` and, if asked, an F32 `floats`.
    fn shard(path: &Path, n: usize, floats: bool) {
        let (labels, values) = (vec![1u8; n], vec![0u8; 4 * n]);
        let mut views = vec![(
            "label",
            TensorView::new(Dtype::U8, vec![n], &labels).unwrap(),
        )];
        if floats {
            views.push((
                "floats",
                TensorView::new(Dtype::F32, vec![n], &values).unwrap(),
            ));
        }
        std::fs::write(path, safetensors::serialize(views, None).unwrap()).unwrap();
    }

    fn tempdir() -> tempfile::TempDir {
        tempfile::Builder::new()
            .prefix("graspline-split-")
            .tempdir()
            .unwrap()
    }

    #[test]
    fn the_manifest_names_the_shards_and_a_stale_one_is_left_out() {
        let dir = tempdir();
        shard(&dir.path().join("train-00000.safetensors"), 3, false);
        // Left by an earlier, larger run in the same folder.
        shard(&dir.path().join("train-00001.safetensors"), 5, false);
        assert_eq!(Split::open(dir.path(), "train").unwrap().len, 8);
        std::fs::write(
            dir.path().join("manifest.json"),
            r#"{"train": {"shards": ["train-00000.safetensors"]}, "test": {"shards": []}}"#,
        )
        .unwrap();
        assert_eq!(Split::open(dir.path(), "train").unwrap().len, 3);
        let err = Split::open(dir.path(), "test").unwrap_err().to_string();
        assert!(err.contains("no test-*.safetensors shards"), "{err}");
        std::fs::write(dir.path().join("manifest.json"), r#"{"train": {}}"#).unwrap();
        let err = Split::open(dir.path(), "train").unwrap_err().to_string();
        assert!(
            err.contains("manifest.json") && err.contains("train.shards"),
            "{err}"
        );
    }

    #[test]
    fn shards_holding_other_tensors_are_refused() {
        let dir = tempdir();
        shard(&dir.path().join("test-00000.safetensors"), 2, true);
        shard(&dir.path().join("test-00001.safetensors"), 2, false);
        let err = Split::open(dir.path(), "test").unwrap_err().to_string();
        assert!(
            err.contains("test-00001.safetensors") && err.contains("earlier shards"),
            "{err}"
        );
    }
}
