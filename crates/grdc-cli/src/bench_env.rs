//! `grdc bench env`.

/// Arguments of `grdc bench env`.
#[derive(clap::Args)]
pub struct BenchEnvArgs {}

/// Run the benchmark and print its figures.
pub fn run(_args: &BenchEnvArgs) -> anyhow::Result<()> {
    anyhow::bail!("not built yet")
}
