//! `ndt export`: weights to another format, for PyTorch users or back.
//!
//! ```text
//! ndt export --weights W --format pth --output X.pth.tar [--net-config PRESET|JSON]
//! ndt export --weights X.pth.tar --net-config small --format safetensors --output W.safetensors
//! ```
//!
//! - `pth`: an official-style `torch.save` zip checkpoint `{'epoch', 'iter', 'state_dict'}` with
//!   every tensor of the official `state_dict` (BatchNorm `num_batches_tracked` included), so
//!   the official model loads it with `load_state_dict(checkpoint['state_dict'], strict=True)`.
//! - `safetensors`: our own file (official names, the config in the metadata), loadable without
//!   `--net-config`.
//!
//! The network is read like `ndt describe` reads it (every tensor checked by name and shape);
//! the output is written atomically (an existing file is replaced; the `--weights` file itself,
//! or a `--net-config` file, is refused before any work).

use std::path::PathBuf;

use anyhow::{Context, Result};
use ndt_net::{open_weights, parse_net_config};

use super::net_args::NetArgs;

/// Output format of `ndt export`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    /// Official-style PyTorch checkpoint (`.pth.tar`, zip format).
    Pth,
    /// Own safetensors file with the config in its metadata.
    Safetensors,
}

/// Arguments of `ndt export`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The network.
    #[command(flatten)]
    pub net: NetArgs,
    /// Output format.
    #[arg(long, value_enum)]
    pub format: Format,
    /// Output file.
    #[arg(short, long, value_name = "FILE")]
    pub output: PathBuf,
}

/// Runs `ndt export`.
pub fn run(args: Args) -> Result<()> {
    let weights = &args.net.weights;
    if !weights.is_file() {
        anyhow::bail!("{}: no such weight file", weights.display());
    }
    // Never write over the input: the export is a new file beside it.
    let mut guard = ndt_fs::InputGuard::default();
    args.net.guard(&mut guard);
    guard.check(ndt_fs::Output::File(&args.output))?;
    let config = args
        .net
        .net_config
        .as_deref()
        .map(parse_net_config)
        .transpose()
        .context("--net-config")?;
    let net = open_weights(weights, config, &candle_core::Device::Cpu)
        .map_err(|e| anyhow::anyhow!(ndt_app::one_line(&e.to_string())))
        .with_context(|| format!("loading weights {}", weights.display()))?;
    match args.format {
        Format::Pth => net.export_pth(&args.output),
        Format::Safetensors => net.save(&args.output),
    }
    .with_context(|| format!("writing {}", args.output.display()))?;
    println!(
        "wrote {} ({} tensors, format {:?})",
        args.output.display(),
        net.state_dict()?.len(),
        args.format
    );
    Ok(())
}
