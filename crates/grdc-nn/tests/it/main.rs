//! Integration tests of `grdc-nn`: PyTorch parity, finite-difference gradient checks,
//! determinism across thread counts, checkpoints and the benchmark workloads.

mod checkpoint;
mod determinism;
mod gradcheck;
mod properties;
mod torch_parity;
mod workloads;
