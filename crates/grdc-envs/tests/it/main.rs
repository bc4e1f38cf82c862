//! Integration tests of `grdc-envs`: conformance over every registered env, MPE2 golden
//! parity, and the combat simulator.

mod conformance;
mod mpe;
mod smac;
