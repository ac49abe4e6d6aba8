//! A split of a simulator dataset (`graspline sim dataset`) in memory.

use std::path::Path;

use safetensors::SafeTensors;

use crate::NetError;

/// The named tensors of every shard of one split, concatenated.
#[derive(Debug, Clone, Default)]
pub struct Split {
    /// Samples.
    pub len: usize,
    /// Per tensor: (name, per-sample shape, bytes of all samples).
    pub tensors: Vec<(String, Vec<usize>, Vec<u8>)>,
}

impl Split {
    /// Reads `dir/{split}-*.safetensors` (split = "train" or "test").
    pub fn open(dir: &Path, split: &str) -> Result<Self, NetError> {
        let err = |path: &Path, reason: String| NetError::File {
            path: path.display().to_string(),
            reason,
        };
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
                match out.tensors.iter_mut().find(|(t, _, _)| *t == name) {
                    Some((_, s, data)) if *s == shape[1..] => data.extend_from_slice(view.data()),
                    Some((_, s, _)) => {
                        return Err(err(
                            file,
                            format!(
                                "{name} is {:?} per sample, earlier shards {s:?}",
                                &shape[1..]
                            ),
                        ));
                    }
                    None => out
                        .tensors
                        .push((name, shape[1..].to_vec(), view.data().to_vec())),
                }
            }
            out.len += n.unwrap_or(0);
        }
        Ok(out)
    }

    fn find(&self, name: &str) -> Result<&(String, Vec<usize>, Vec<u8>), NetError> {
        self.tensors
            .iter()
            .find(|(n, _, _)| n == name)
            .ok_or_else(|| NetError::Input(format!("the dataset has no tensor {name:?}")))
    }

    /// A U8 tensor's bytes and per-sample shape.
    pub fn u8s(&self, name: &str) -> Result<(&[u8], &[usize]), NetError> {
        let (_, shape, data) = self.find(name)?;
        Ok((data, shape))
    }

    /// An F32 tensor's values and per-sample shape.
    pub fn f32s(&self, name: &str) -> Result<(Vec<f32>, &[usize]), NetError> {
        let (_, shape, data) = self.find(name)?;
        Ok((
            data.chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect(),
            shape,
        ))
    }

    /// A U64 tensor's values (such as `object_id`).
    pub fn u64s(&self, name: &str) -> Result<Vec<u64>, NetError> {
        let (_, _, data) = self.find(name)?;
        Ok(data
            .chunks_exact(8)
            .map(|b| u64::from_le_bytes(b.try_into().expect("chunks of 8")))
            .collect())
    }
}
