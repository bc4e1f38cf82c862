//! `grdc list`: algorithms, environments and presets.

use anyhow::Result;
use clap::Args;
use grdc_run::config::{PresetKind, Presets};

/// Options of `grdc list` (none).
#[derive(Args, Debug)]
pub struct ListArgs {}

/// Run `grdc list`.
pub fn run(_args: &ListArgs) -> Result<()> {
    outln!("algorithms (--algo presets set `algo`):");
    for (name, desc) in grdc_run::train::algorithms() {
        outln!("  {name:<18} {desc}");
    }
    outln!("\nenvironments (--env):");
    for e in grdc_envs::registered() {
        outln!("  {:<18} [{}] {}", e.name, e.family, e.description);
    }
    let presets = match crate::train::presets_dir() {
        Some(d) => Presets::with_dir(d),
        None => Presets::embedded(),
    };
    for (kind, title) in [
        (PresetKind::Algo, "algorithm presets (--algo)"),
        (PresetKind::Family, "env family presets (every env of the family, before its own preset)"),
        (PresetKind::Env, "env presets (--env)"),
        (
            PresetKind::Experiment,
            "experiment files (-c configs/experiment/NAME.toml, from any directory)",
        ),
    ] {
        let names = presets.names(kind);
        outln!("\n{title}:");
        if names.is_empty() {
            outln!("  (none)");
        }
        for n in names {
            outln!("  {n}");
        }
    }
    Ok(())
}
