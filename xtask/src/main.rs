//! `cargo xtask`: project automation. Glue only: the work is done by the library crates.

mod tasks;

/// Counts live allocation, so `cargo xtask fuzz` can hold each input to its memory cap; over
/// `ndt_net::TensorAllocator` (mimalloc, tuned in `main`) like the `ndt` binary.
#[global_allocator]
static ALLOC: ndt_fuzz::CountingAlloc = ndt_fuzz::CountingAlloc;

use clap::{Parser, Subcommand};

/// Project tasks: data preparation, training, evaluation, benchmarks and the demo.
#[derive(Debug, Parser)]
#[command(name = "xtask")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Prepare the Oxford RobotCar benchmark (sets and NDT cells).
    PrepareOxford(tasks::prepare_oxford::Args),
    /// Generate the synthetic city benchmark in the Oxford layout.
    PrepareSynthetic(tasks::prepare_synthetic::Args),
    /// Train a model.
    Train(tasks::train::Args),
    /// Evaluate a model: Table I.
    Eval(tasks::eval::Args),
    /// End-to-end benchmark (cells, network, search, locate).
    Bench(tasks::bench::Args),
    /// The README's main command: synthetic benchmark, cells, evaluation of the committed model.
    Demo(tasks::demo::Args),
    /// Check that every publishable crate packages and builds alone (`cargo package`).
    PublishCheck(tasks::publish_check::Args),
    /// Fuzz every reader of user files (seeded mutation, memory and time caps).
    Fuzz(tasks::fuzz::Args),
    /// Grow real descriptors into a benchmark-sized set (10^6-10^7 rows) with their distances.
    GrowDescriptors(tasks::grow_descriptors::Args),
    /// Recall / latency / memory / build time of the exact and approximate indexes over a set.
    BenchApproximate(tasks::bench_approximate::Args),
}

fn main() -> std::process::ExitCode {
    // Reuse candle's tensor-sized buffers without page faults (ndt_net::tune_allocator_for_tensors).
    ndt_net::tune_allocator_for_tensors();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::PrepareOxford(a) => tasks::prepare_oxford::run(a),
        Command::PrepareSynthetic(a) => tasks::prepare_synthetic::run(a),
        Command::Train(a) => tasks::train::run(a),
        Command::Eval(a) => tasks::eval::run(a),
        Command::Bench(a) => tasks::bench::run(a),
        Command::Demo(a) => tasks::demo::run(a),
        Command::PublishCheck(a) => tasks::publish_check::run(a),
        Command::Fuzz(a) => tasks::fuzz::run(a),
        Command::GrowDescriptors(a) => tasks::grow_descriptors::run(a),
        Command::BenchApproximate(a) => tasks::bench_approximate::run(a),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {}", ndt_app::error_line(&err));
            std::process::ExitCode::FAILURE
        }
    }
}

/// The READMEs' `cargo xtask` commands, checked against this parser so that they cannot drift.
#[cfg(test)]
mod readme_commands {
    use clap::Parser;

    use super::Cli;

    /// The documents a newcomer follows, by path from the repository root.
    const DOCS: [(&str, &str); 2] = [
        ("README.md", include_str!("../../README.md")),
        (
            "data/models/README.md",
            include_str!("../../data/models/README.md"),
        ),
    ];

    #[test]
    fn every_xtask_command_of_the_readmes_parses() -> Result<(), String> {
        // `cargo xtask demo` runs this binary as `xtask demo`.
        let checked = ndt_app::doc_commands::check_commands(&DOCS, &["cargo", "xtask"], |args| {
            let argv = std::iter::once("xtask").chain(args.iter().map(String::as_str));
            Cli::try_parse_from(argv)
                .map(drop)
                .map_err(|e| e.to_string())
        })?;
        assert!(checked >= 5, "only {checked} cargo xtask commands found");
        Ok(())
    }
}
