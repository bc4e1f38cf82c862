//! Integration tests of grdc-run: whole-run flows through the public API.

mod config_props;
mod report_flow;
mod resume;
mod sweep_file;
mod synth;
mod tfevents_file;
