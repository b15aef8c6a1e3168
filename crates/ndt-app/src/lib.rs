//! The library part of `ndt-app`: the run glue shared by the `ndt` binary and `cargo xtask`, so
//! both tools have one implementation of each command they share.
//!
//! - [`prepare_oxford`]: `ndt prepare-oxford` / `cargo xtask prepare-oxford`: a benchmark layout
//!   (or raw RobotCar runs) to a prepared directory, `ndt_data::oxford::prepare`.
//! - [`eval`]: `ndt eval` / `cargo xtask eval`: Table I (and II) of a network on a prepared
//!   benchmark, `ndt_pipeline::benchmark`.
//! - [`run_train`]: `ndt train` / `cargo xtask train`: a training run of `ndt_net::train` on a
//!   prepared benchmark (`ndt_data::oxford::Prepared`), validated with `ndt_eval`.
//! - [`synth`]: `ndt synth` / `cargo xtask prepare-synthetic`: the synthetic city benchmark of
//!   `ndt_synth`, optionally with its figure and the non-learned baselines.
//! - [`pg_args`]: the map database's index options (`ndt index push`, the pgvector bench).
//! - [`doc_commands`]: the shell commands of a Markdown document (the tests that run the
//!   READMEs' commands).
//! - [`parse_sampler_config`]: a `--sampler` value (preset, inline JSON or JSON file).
//! - [`one_line`], [`error_line`]: errors as the one line the tools print (a weight mismatch
//!   lists every tensor; an IO cause is printed once).
//!
//! Glue only: no maths and no file formats of its own; the work is done by the library crates.
//! Each module's `Args` is a `clap::Args`, so a binary flattens it into its own subcommand:
//!
//! ```no_run
//! use clap::Parser;
//!
//! #[derive(Parser)]
//! struct Cli {
//!     #[command(flatten)]
//!     args: ndt_app::run_train::Args,
//! }
//!
//! fn main() -> anyhow::Result<()> {
//!     ndt_app::run_train::run(Cli::parse().args)
//! }
//! ```

pub mod doc_commands;
pub mod eval;
mod one_line;
pub mod pg_args;
pub mod prepare_oxford;
pub mod progress;
pub mod run_train;
mod sampler_spec;
pub mod synth;
mod usage;

pub use one_line::{error_line, one_line};
pub use sampler_spec::parse_sampler_config;
pub use usage::usage_error_line;
