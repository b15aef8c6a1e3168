//! `cargo xtask publish-check`: every publishable crate of the workspace packages and builds
//! from its package alone, as `cargo publish` would upload it.
//!
//! ```text
//! cargo xtask publish-check [--no-verify]
//! ```
//!
//! Runs `cargo package --workspace --allow-dirty` without the `publish = false` crates (cargo
//! 1.95 packages those too and fails on their unversioned path dependencies). Cargo resolves
//! the unpublished workspace dependencies of each package against the other packages just
//! made, so dependents verify without a registry upload. Verification builds each package in
//! `target/package`: several minutes, which is why this is a chore and not part of `.ci/run`.
//! `--no-verify` only
//! checks the manifests and the file lists (seconds).

use std::process::Command;

use anyhow::{Context, Result, bail};

/// Arguments of `cargo xtask publish-check`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Package without building the packages (manifest and file checks only).
    #[arg(long)]
    pub no_verify: bool,
}

/// Runs `cargo xtask publish-check`.
pub fn run(args: Args) -> Result<()> {
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let mut cmd = Command::new(cargo);
    // `publish = false` crates (this one, the bench fixtures) are not packages.
    cmd.args([
        "package",
        "--workspace",
        "--exclude",
        "xtask",
        "--exclude",
        "ndt-benches",
        "--allow-dirty",
    ]);
    if args.no_verify {
        cmd.arg("--no-verify");
    }
    let status = cmd.status().context("running cargo package")?;
    if !status.success() {
        bail!("cargo package --workspace failed ({status})");
    }
    println!(
        "every publishable crate packages{}",
        if args.no_verify { "" } else { " and builds" }
    );
    Ok(())
}
