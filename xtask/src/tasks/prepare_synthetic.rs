//! `cargo xtask prepare-synthetic`.

/// Arguments of `cargo xtask prepare-synthetic`.
#[derive(Debug, clap::Args)]
pub struct Args {}

/// Runs `cargo xtask prepare-synthetic`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("cargo xtask prepare-synthetic is not implemented yet")
}
