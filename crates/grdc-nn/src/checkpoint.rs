//! `safetensors` save/load of parameters and Adam state (F32, named tensors, loadable with
//! `safetensors.torch.load_file`). Writes are atomic (temporary file + rename).
//!
//! Layout: parameters under their names (`actor.gru.weight_ih`); Adam moments under
//! `{name}.exp_avg` / `{name}.exp_avg_sq` and step counts in the metadata as
//! `step.{name}` (decimal). Values round-trip bit for bit.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use safetensors::{Dtype, SafeTensors, tensor::TensorView};

use crate::error::NnError;
use crate::optim::{Adam, AdamState};
use crate::params::ParamStore;
use crate::tensor::Tensor;

/// Rewrite the JSON header of safetensors bytes with every object's keys sorted (the
/// metadata map is a `HashMap`, serialised in hash order), padded with spaces to a multiple
/// of 8 bytes as the format asks: equal contents give equal bytes. The data offsets are
/// relative to the end of the header, so the data block is kept as it is.
fn canonical_header(raw: Vec<u8>) -> Vec<u8> {
    let n = u64::from_le_bytes(raw[..8].try_into().expect("8-byte header length")) as usize;
    let header: serde_json::Value =
        serde_json::from_slice(&raw[8..8 + n]).expect("safetensors wrote a JSON header");
    // serde_json's map is a BTreeMap (no `preserve_order`): keys come out sorted.
    let mut text = serde_json::to_vec(&header).expect("re-serialising a JSON value");
    while !text.len().is_multiple_of(8) {
        text.push(b' ');
    }
    let mut out = Vec::with_capacity(8 + text.len() + raw.len() - 8 - n);
    out.extend_from_slice(&(text.len() as u64).to_le_bytes());
    out.extend_from_slice(&text);
    out.extend_from_slice(&raw[8 + n..]);
    out
}

/// Named tensors plus string metadata, as stored in one safetensors file.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TensorFile {
    /// Tensors by name.
    pub tensors: Vec<(String, Tensor)>,
    /// The `__metadata__` map.
    pub metadata: HashMap<String, String>,
}

impl TensorFile {
    /// The tensor called `name`.
    pub fn get(&self, name: &str) -> Option<&Tensor> {
        self.tensors.iter().find(|(n, _)| n == name).map(|(_, t)| t)
    }

    /// Serialise to bytes.
    pub fn to_bytes(&self) -> Vec<u8> {
        let bytes: Vec<(String, Vec<u8>, Vec<usize>)> = self
            .tensors
            .iter()
            .map(|(n, t)| {
                (
                    n.clone(),
                    t.data().iter().flat_map(|x| x.to_le_bytes()).collect(),
                    t.dims().to_vec(),
                )
            })
            .collect();
        let views: Vec<(String, TensorView<'_>)> = bytes
            .iter()
            .map(|(n, b, s)| {
                (
                    n.clone(),
                    TensorView::new(Dtype::F32, s.clone(), b)
                        .expect("sizes computed from the tensor"),
                )
            })
            .collect();
        let meta = if self.metadata.is_empty() { None } else { Some(self.metadata.clone()) };
        let raw = safetensors::serialize(views, meta)
            .expect("serialising in-memory F32 tensors cannot fail");
        canonical_header(raw)
    }

    /// Parse bytes; `path` names the source in errors.
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Self, NnError> {
        let st = SafeTensors::deserialize(bytes)
            .map_err(|source| NnError::Format { path: path.to_path_buf(), source })?;
        let (_, meta) = SafeTensors::read_metadata(bytes)
            .map_err(|source| NnError::Format { path: path.to_path_buf(), source })?;
        let mut tensors = Vec::new();
        let mut names: Vec<String> = st.names().into_iter().map(str::to_string).collect();
        names.sort();
        for name in names {
            let view = st
                .tensor(&name)
                .map_err(|source| NnError::Format { path: path.to_path_buf(), source })?;
            if view.dtype() != Dtype::F32 {
                return Err(NnError::Dtype {
                    path: path.to_path_buf(),
                    name,
                    dtype: format!("{:?}", view.dtype()),
                });
            }
            let rank = view.shape().len();
            if rank > crate::tensor::MAX_RANK {
                let max = crate::tensor::MAX_RANK;
                return Err(NnError::Rank { path: path.to_path_buf(), name, rank, max });
            }
            let data: Vec<f32> = view
                .data()
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
            tensors.push((name, Tensor::from_vec(view.shape(), data)));
        }
        Ok(Self { tensors, metadata: meta.metadata().clone().unwrap_or_default() })
    }

    /// Write atomically to `path`.
    pub fn save(&self, path: &Path) -> Result<(), NnError> {
        write_atomic(path, &self.to_bytes())
    }

    /// Read from `path`.
    pub fn load(path: &Path) -> Result<Self, NnError> {
        let bytes = std::fs::read(path)
            .map_err(|source| NnError::Io { path: path.to_path_buf(), source })?;
        Self::from_bytes(&bytes, path)
    }
}

/// Write `bytes` to `path` via a temporary file in the same directory and a rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), NnError> {
    let io = |source| NnError::Io { path: path.to_path_buf(), source };
    let mut tmp = PathBuf::from(path);
    let fname = path.file_name().map(|f| f.to_string_lossy().into_owned()).unwrap_or_default();
    tmp.set_file_name(format!(".{fname}.tmp{}", std::process::id()));
    std::fs::write(&tmp, bytes).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(io)
}

impl ParamStore {
    /// All parameters as named tensors.
    pub fn to_tensor_file(&self) -> TensorFile {
        TensorFile {
            tensors: self
                .ids()
                .map(|id| (self.name(id).to_string(), self.get(id).clone()))
                .collect(),
            metadata: HashMap::new(),
        }
    }

    /// Set every parameter from `file` by name; every parameter must be present with its shape
    /// (extra tensors in the file are ignored).
    pub fn load_tensor_file(&mut self, file: &TensorFile, path: &Path) -> Result<(), NnError> {
        let map: HashMap<&str, &Tensor> =
            file.tensors.iter().map(|(n, t)| (n.as_str(), t)).collect();
        let ids: Vec<_> = self.ids().collect();
        // Check everything before changing anything.
        for &id in &ids {
            let name = self.name(id);
            let t = map.get(name).ok_or_else(|| NnError::Missing {
                path: path.to_path_buf(),
                name: name.to_string(),
            })?;
            if t.shape() != self.get(id).shape() {
                return Err(NnError::Shape {
                    path: path.to_path_buf(),
                    name: name.to_string(),
                    expected: self.get(id).dims().to_vec(),
                    actual: t.dims().to_vec(),
                });
            }
        }
        for id in ids {
            let t = map[self.name(id)];
            self.get_mut(id).data_mut().copy_from_slice(t.data());
        }
        Ok(())
    }

    /// Save all parameters to a safetensors file (atomic).
    pub fn save_safetensors(&self, path: &Path) -> Result<(), NnError> {
        self.to_tensor_file().save(path)
    }

    /// Load all parameters from a safetensors file by name.
    pub fn load_safetensors(&mut self, path: &Path) -> Result<(), NnError> {
        let f = TensorFile::load(path)?;
        self.load_tensor_file(&f, path)
    }
}

impl Adam {
    /// The optimiser state as named tensors (`{name}.exp_avg`, `{name}.exp_avg_sq`) and
    /// metadata (`step.{name}`, and `lr.{group}`).
    pub fn to_tensor_file(&self, store: &ParamStore) -> TensorFile {
        let mut f = TensorFile::default();
        for id in self.param_ids() {
            if let Some(st) = self.state(id) {
                let name = store.name(id);
                f.tensors.push((format!("{name}.exp_avg"), st.exp_avg.clone()));
                f.tensors.push((format!("{name}.exp_avg_sq"), st.exp_avg_sq.clone()));
                f.metadata.insert(format!("step.{name}"), st.step.to_string());
            }
        }
        for (i, g) in self.groups().iter().enumerate() {
            f.metadata.insert(format!("lr.{i}"), format!("{:08x}", g.lr.to_bits()));
        }
        f
    }

    /// Restore the state written by [`Adam::to_tensor_file`] (parameters absent from the file
    /// get no state, as before their first step). Everything is read and checked first (the
    /// moments' shapes, a step count below `i32::MAX`, the steps' bias corrections take it
    /// as an `i32`, and finite, non-negative learning rates), so a refused file leaves the
    /// optimiser as it was.
    pub fn load_tensor_file(
        &mut self,
        store: &ParamStore,
        file: &TensorFile,
        path: &Path,
    ) -> Result<(), NnError> {
        let ids: Vec<_> = self.param_ids().collect();
        let mut states = Vec::with_capacity(ids.len());
        for id in ids {
            let name = store.name(id);
            let key = format!("step.{name}");
            let Some(step) = file.metadata.get(&key) else {
                states.push((id, None));
                continue;
            };
            let step: u64 =
                step.parse().ok().filter(|&s: &u64| s < i32::MAX as u64).ok_or_else(|| {
                    NnError::Metadata {
                        path: path.to_path_buf(),
                        key: key.clone(),
                        reason: format!("{step:?} is not a step count below {}", i32::MAX),
                    }
                })?;
            let get = |suffix: &str| -> Result<Tensor, NnError> {
                let n = format!("{name}.{suffix}");
                let t = file.get(&n).ok_or_else(|| NnError::Missing {
                    path: path.to_path_buf(),
                    name: n.clone(),
                })?;
                if t.shape() != store.get(id).shape() {
                    return Err(NnError::Shape {
                        path: path.to_path_buf(),
                        name: n,
                        expected: store.get(id).dims().to_vec(),
                        actual: t.dims().to_vec(),
                    });
                }
                Ok(t.clone())
            };
            let st = AdamState { exp_avg: get("exp_avg")?, exp_avg_sq: get("exp_avg_sq")?, step };
            states.push((id, Some(st)));
        }
        let mut lrs = Vec::new();
        for i in 0..self.groups().len() {
            let key = format!("lr.{i}");
            if let Some(v) = file.metadata.get(&key) {
                let bad = |reason: String| NnError::Metadata {
                    path: path.to_path_buf(),
                    key: key.clone(),
                    reason,
                };
                let bits = u32::from_str_radix(v, 16)
                    .map_err(|_| bad(format!("{v:?} is not an f32 bit pattern")))?;
                let lr = f32::from_bits(bits);
                if !lr.is_finite() || lr < 0.0 {
                    return Err(bad(format!("learning rate {lr} is not finite and non-negative")));
                }
                lrs.push((i, lr));
            }
        }
        for (id, st) in states {
            match st {
                Some(st) => self.set_state(id, st),
                None => self.reset(id),
            }
        }
        for (i, lr) in lrs {
            self.set_group_lr(i, lr);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn equal_contents_give_equal_bytes_whatever_the_metadata_order() {
        let tensors = vec![
            ("b".to_string(), Tensor::from_vec([2], vec![1.0, 2.0])),
            ("a".to_string(), Tensor::from_vec([1, 3], vec![3.0, 4.0, 5.0])),
        ];
        let file = |keys: &[usize]| {
            let mut metadata = HashMap::new();
            for &k in keys {
                metadata.insert(format!("step.param{k}"), (k * 7).to_string());
            }
            TensorFile { tensors: tensors.clone(), metadata }
        };
        let one = file(&(0..40).collect::<Vec<_>>()).to_bytes();
        let other = file(&(0..40).rev().collect::<Vec<_>>()).to_bytes();
        assert_eq!(one, other);
        let n = u64::from_le_bytes(one[..8].try_into().unwrap()) as usize;
        assert_eq!(n % 8, 0, "header padded to 8 bytes");
        let back = TensorFile::from_bytes(&one, Path::new("mem")).unwrap();
        assert_eq!(back.metadata.get("step.param39").map(String::as_str), Some("273"));
        assert_eq!(back.get("a").unwrap().data(), &[3.0, 4.0, 5.0]);
        assert_eq!(back.get("b").unwrap().data(), &[1.0, 2.0]);
    }
}
