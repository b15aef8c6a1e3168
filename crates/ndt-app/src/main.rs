//! `ndt`: the NDT-Transformer command-line tool. Thin glue over the library crates; every
//! subcommand lives in its own module under `cmd/`.

mod cmd;

use clap::{Parser, Subcommand};

/// NDT-Transformer: lidar place recognition from NDT cells.
#[derive(Debug, Parser)]
#[command(name = "ndt", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Convert point clouds into NDT cells with the spatially distributed sampling filter.
    Cells(cmd::cells::Args),
    /// Score per-run descriptor files with the official Oxford evaluation protocol.
    Recall(cmd::recall::Args),
    /// Describe NDT cell files with the network: a `[n, output_dim]` descriptor npy.
    Describe(cmd::describe::Args),
    /// Export weights: an official-style PyTorch `.pth.tar` (strict load) or own safetensors.
    Export(cmd::export::Args),
    /// Build or inspect a descriptor database (descriptors + positions).
    Index(cmd::index::Args),
    /// Locate point clouds: top-k places of a database with positions and distances.
    Locate(cmd::locate::Args),
    /// Loop-closure candidates over a KITTI-odometry sequence, with precision/recall and max-F1.
    LoopClosure(cmd::loop_closure::Args),
    /// Train a network on a prepared benchmark (config TOML, checkpoints, final weights).
    Train(cmd::train::Args),
    /// Generate the synthetic city benchmark (and KITTI-style lidar sequences).
    Synth(cmd::synth::Args),
}

fn main() -> std::process::ExitCode {
    // Keep candle's tensor-sized buffers in the heap (see ndt_net::tune_allocator_for_tensors).
    ndt_net::tune_allocator_for_tensors();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Cells(args) => cmd::cells::run(args),
        Command::Recall(args) => cmd::recall::run(args),
        Command::Describe(args) => cmd::describe::run(args),
        Command::Export(args) => cmd::export::run(args),
        Command::Index(args) => cmd::index::run(args),
        Command::Locate(args) => cmd::locate::run(args),
        Command::LoopClosure(args) => cmd::loop_closure::run(args),
        Command::Train(args) => cmd::train::run(args),
        Command::Synth(args) => cmd::synth::run(args),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {}", ndt_app::error_line(&err));
            std::process::ExitCode::FAILURE
        }
    }
}
