//! Errors of the engine's I/O (programmer errors such as shape mismatches panic instead).

use std::path::PathBuf;

/// An error loading or saving tensors.
#[derive(Debug, thiserror::Error)]
pub enum NnError {
    /// The file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// The bytes are not a valid safetensors file.
    #[error("{path}: invalid safetensors data: {source}")]
    Format {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: safetensors::SafeTensorError,
    },
    /// A tensor has a dtype other than F32.
    #[error("{path}: tensor {name:?} has dtype {dtype}, expected F32")]
    Dtype {
        /// The file.
        path: PathBuf,
        /// The tensor.
        name: String,
        /// Its dtype.
        dtype: String,
    },
    /// A required tensor is absent.
    #[error("{path}: tensor {name:?} is missing")]
    Missing {
        /// The file.
        path: PathBuf,
        /// The tensor.
        name: String,
    },
    /// A tensor has the wrong shape.
    #[error("{path}: tensor {name:?} has shape {actual:?}, expected {expected:?}")]
    Shape {
        /// The file.
        path: PathBuf,
        /// The tensor.
        name: String,
        /// The shape the model needs.
        expected: Vec<usize>,
        /// The shape in the file.
        actual: Vec<usize>,
    },
    /// A tensor has more dimensions than a [`crate::Shape`] holds.
    #[error("{path}: tensor {name:?} has {rank} dimensions, at most {max} are supported")]
    Rank {
        /// The file.
        path: PathBuf,
        /// The tensor.
        name: String,
        /// Its number of dimensions.
        rank: usize,
        /// [`crate::tensor::MAX_RANK`].
        max: usize,
    },
    /// A metadata entry is missing or malformed.
    #[error("{path}: metadata {key:?}: {reason}")]
    Metadata {
        /// The file.
        path: PathBuf,
        /// The key.
        key: String,
        /// What is wrong.
        reason: String,
    },
}
