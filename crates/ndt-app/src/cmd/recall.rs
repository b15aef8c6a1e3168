//! `ndt recall`.

/// Arguments of `ndt recall`.
#[derive(Debug, clap::Args)]
pub struct Args {}

/// Runs `ndt recall`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("ndt recall is not implemented yet")
}
