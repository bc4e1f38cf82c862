//! Integration tests of grdc-run: whole-run flows through the public API.

mod algorithms;
mod analyse_flow;
mod config_props;
mod documented_defaults;
mod documented_params;
mod replay_page;
mod report_flow;
mod resume;
mod sweep_file;
mod synth;
mod tfevents_file;
