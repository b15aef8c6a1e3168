//! `ndt cells`.

/// Arguments of `ndt cells`.
#[derive(Debug, clap::Args)]
pub struct Args {}

/// Runs `ndt cells`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("ndt cells is not implemented yet")
}
