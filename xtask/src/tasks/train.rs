//! `cargo xtask train`.

/// Arguments of `cargo xtask train`.
#[derive(Debug, clap::Args)]
pub struct Args {}

/// Runs `cargo xtask train`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("cargo xtask train is not implemented yet")
}
