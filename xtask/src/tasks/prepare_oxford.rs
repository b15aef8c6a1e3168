//! `cargo xtask prepare-oxford`.

/// Arguments of `cargo xtask prepare-oxford`.
#[derive(Debug, clap::Args)]
pub struct Args {}

/// Runs `cargo xtask prepare-oxford`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("cargo xtask prepare-oxford is not implemented yet")
}
