//! What the Closing and Lifting networks share: the simulator's dataset
//! shards as tensors, seeded weight initialisation (candle's CPU generator
//! cannot be seeded), the training loop with a validation split, early
//! stopping and a PNG loss curve, and weights files checked on load.
#![warn(missing_docs)]

pub mod confusion;
pub mod data;
pub mod encoder;
mod im2col;
pub mod interval;
pub mod mirror;
pub mod train;
pub mod weights;
pub mod whole;

pub use candle_core::{DType, Device, Tensor};
pub use candle_nn::VarMap;

/// Why a network could not be loaded, trained or run.
#[derive(Debug, thiserror::Error)]
pub enum NetError {
    /// A dataset or weights file is missing or unreadable.
    #[error("{path}: {reason}")]
    File {
        /// The file.
        path: String,
        /// Why.
        reason: String,
    },
    /// An input of the wrong shape.
    #[error("{0}")]
    Input(String),
    /// Inside candle.
    #[error("candle: {0}")]
    Candle(#[from] candle_core::Error),
    /// The training's threads could not be started (the machine's limit,
    /// not the input's fault).
    #[error("cannot start the training threads: {0}")]
    Threads(#[from] rayon::ThreadPoolBuildError),
}
