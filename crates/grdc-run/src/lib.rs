//! Experiment infrastructure of grdc, independent of any particular algorithm.
//!
//! - [`analyse`]: role figures from telemetry, checkpoints and replays (`grdc analyse`).
//! - [`atomic`]: crash-safe file writes, atomically published checkpoint directories and
//!   their retention.
//! - [`config`]: layered TOML configuration (defaults → env family preset → env preset →
//!   algo preset → experiment file → `--set`) with strict, well-located errors; embedded presets.
//! - [`rundir`]: the run directory `runs/<experiment>/<seed>/` and its manifest `run.json`.
//! - [`metrics`]: the metrics logger (JSONL, CSV and TensorBoard) and the standard keys.
//! - [`tfevents`]: a TensorBoard event-file writer and reader.
//! - [`evalfile`]: `eval/final.json` and `eval/absolute.json`.
//! - [`progress`]: the progress bar / plain progress lines.
//! - [`stats`]: mean, std, Student-t CI, IQM, median, stratified bootstrap, P(improvement).
//! - [`report`]: `grdc report`: tables, aggregates, marl-eval JSON, learning curves.
//! - [`replay`]: episode recording and self-contained HTML replays (`grdc replay`).
//! - [`train`]: `grdc train` / `grdc eval` / `grdc bench train` on the MAPPO chassis.
//! - [`sweep`]: `grdc sweep`: seed ranges and job emission for Slurm, Ray and shell.
//!
//! The layout and every metric key are documented in `docs/run-directory.md`; report and
//! sweep usage in `docs/reporting.md`.

#![warn(missing_docs)]
// The standard streams only through `write!`, whose failure can be ignored: `print!` and
// `eprint!` panic on a closed pipe or a full disk.
#![deny(clippy::print_stdout, clippy::print_stderr)]

pub mod analyse;
pub mod atomic;
pub mod config;
pub mod evalfile;
pub mod metrics;
pub mod progress;
pub mod replay;
pub mod report;
pub mod rundir;
pub mod stats;
pub mod sweep;
pub mod tfevents;
pub mod train;
