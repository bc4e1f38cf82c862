//! The op set. Every op is a method of [`crate::Tape`] implemented in one of these modules
//! together with its hand-written backward.

pub mod attention;
pub mod elementwise;
pub mod grdc_ops;
pub mod linalg;
pub mod loss;
pub mod nn;
pub mod pairs;
pub mod recurrent;
pub mod replicated;
pub mod shape;

#[cfg(test)]
mod level_tests;

pub use elementwise::{Binary, Unary};
pub use linalg::Activation;
pub use loss::{PpoStats, ValueLossConfig};
pub use nn::{Categorical, MASKED_LOGP, argmax};
pub use replicated::AgentRows;
