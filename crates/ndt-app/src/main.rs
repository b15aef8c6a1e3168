//! `ndt`: the NDT-Transformer command-line tool. Thin glue over the library crates; every
//! subcommand lives in its own module under `cmd/`.

mod cmd;

/// mimalloc, tuned in `main`: tensor-sized blocks are reused without page faults.
#[global_allocator]
static GLOBAL: ndt_net::TensorAllocator = ndt_net::TensorAllocator;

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
    /// Prepare a benchmark (Oxford RobotCar layout, raw runs, the synthetic city): sets and cells.
    PrepareOxford(ndt_app::prepare_oxford::Args),
    /// Evaluate weights on a prepared benchmark: Table I (and Table II), plots, descriptors.
    Eval(ndt_app::eval::Args),
    /// Train a network on a prepared benchmark (config TOML, checkpoints, final weights).
    Train(cmd::train::Args),
    /// Generate the synthetic city benchmark (and KITTI-style lidar sequences).
    Synth(cmd::synth::Args),
}

fn main() -> std::process::ExitCode {
    // Reuse candle's tensor-sized buffers without page faults (ndt_net::tune_allocator_for_tensors).
    ndt_net::tune_allocator_for_tensors();
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        // Help and version go to stdout as clap prints them.
        Err(err) if !err.use_stderr() => {
            let _ = err.print();
            return std::process::ExitCode::SUCCESS;
        }
        // No subcommand: the help, as clap prints it.
        Err(err)
            if err.kind() == clap::error::ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand =>
        {
            let _ = err.print();
            return std::process::ExitCode::from(2);
        }
        Err(err) => {
            eprintln!("error: {}", ndt_app::usage_error_line(&err));
            return std::process::ExitCode::from(2);
        }
    };
    let result = match cli.command {
        Command::Cells(args) => cmd::cells::run(args),
        Command::Recall(args) => cmd::recall::run(args),
        Command::Describe(args) => cmd::describe::run(args),
        Command::Export(args) => cmd::export::run(args),
        Command::Index(args) => cmd::index::run(args),
        Command::Locate(args) => cmd::locate::run(args),
        Command::LoopClosure(args) => cmd::loop_closure::run(args),
        Command::PrepareOxford(args) => ndt_app::prepare_oxford::run(args),
        Command::Eval(args) => ndt_app::eval::run(args),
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

/// The READMEs' `ndt` commands, checked against this binary's parser so that they cannot drift
/// (`tests/readme.rs` also runs the "Your own lidar" chain end to end).
#[cfg(test)]
mod readme_commands {
    use clap::Parser;

    use super::Cli;

    /// The documents a newcomer follows, by path from the repository root.
    const DOCS: [(&str, &str); 2] = [
        ("README.md", include_str!("../../../README.md")),
        (
            "data/models/README.md",
            include_str!("../../../data/models/README.md"),
        ),
    ];

    #[test]
    fn every_ndt_command_of_the_readmes_parses() -> Result<(), String> {
        let checked = ndt_app::doc_commands::check_commands(&DOCS, &["ndt"], |args| {
            let argv = std::iter::once("ndt").chain(args.iter().map(String::as_str));
            Cli::try_parse_from(argv)
                .map(drop)
                .map_err(|e| e.to_string())
        })?;
        // Not vacuous: the README shows every subcommand.
        assert!(checked >= 10, "only {checked} ndt commands found");
        Ok(())
    }

    #[test]
    fn the_readmes_places_csv_example_is_read_as_described()
    -> Result<(), Box<dyn std::error::Error>> {
        let readme = DOCS[0].1;
        let start = readme
            .find("```text\nfile,run,timestamp,northing,easting\n")
            .ok_or("README.md: no places.csv example")?;
        let block = &readme[start + "```text\n".len()..];
        let block = &block[..block.find("```").ok_or("unclosed block")?];
        let dir = tempfile::tempdir()?;
        let path = dir.path().join("places.csv");
        std::fs::write(&path, block)?;
        let places = crate::cmd::index::read_places_csv(&path)?;
        assert_eq!(places.len(), 2);
        let p = &places[0];
        assert_eq!((p.file.as_str(), p.run.as_str()), ("scan_000.pcd", "day1"));
        assert_eq!(p.timestamp.as_micros(), 1_415_984_726_474_530);
        assert_eq!(
            (p.position.northing_m, p.position.easting_m),
            (5_735_678.25, 620_139.5)
        );
        Ok(())
    }
}
