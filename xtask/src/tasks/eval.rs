//! `cargo xtask eval`.

/// Arguments of `cargo xtask eval`.
#[derive(Debug, clap::Args)]
pub struct Args {}

/// Runs `cargo xtask eval`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("cargo xtask eval is not implemented yet")
}
