//! `grdc bench nn`.

/// Arguments of `grdc bench nn`.
#[derive(clap::Args)]
pub struct BenchNnArgs {}

/// Run the benchmark and print its figures.
pub fn run(_args: &BenchNnArgs) -> anyhow::Result<()> {
    anyhow::bail!("not built yet")
}
