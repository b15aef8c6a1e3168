//! `ndt prepare-oxford` / `cargo xtask prepare-oxford` (one implementation): the Oxford
//! RobotCar benchmark (or any run in its layout: the synthetic city, your own) to a prepared
//! directory (sets, official pickles, NDT cells per submap, manifest). Glue over
//! `ndt_data::oxford::prepare`; the option spellings are the `FromStr` impls of `ndt_data`.
//!
//! ```text
//! ndt prepare-oxford --root benchmark_datasets --out prepared [--cells benchmark|official|dense]
//!                    [--runs pointnetvlad|ndt|all|idx:..|NAMES] [--training-runs ...]
//! ndt prepare-oxford --raw robotcar --out prepared [--raw-runs ...] [--dense-config JSON]
//! ```

use std::path::PathBuf;

use anyhow::Context;
use ndt_data::oxford::{
    BadInput, CellCountPolicy, CellsMode, EvalOptions, PrepareOptions, RunSelection,
    TrainingOptions, prepare,
};

/// Arguments of `ndt prepare-oxford` (and `cargo xtask prepare-oxford`).
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The PointNetVLAD `benchmark_datasets/` folder (the one holding `oxford/`).
    #[arg(long, required_unless_present = "raw", conflicts_with = "raw")]
    pub root: Option<PathBuf>,
    /// The prepared directory to write (sets, pickles, cells, manifest.json).
    #[arg(long)]
    pub out: PathBuf,
    /// A raw RobotCar root (`<run>/lms_front/`, `lms_front.timestamps`, `gps/ins.csv`): dense
    /// submaps in metres are built into `<out>/dense` and their cells sampled (`--root` is not
    /// used then).
    #[arg(long)]
    pub raw: Option<PathBuf>,
    /// Cells: `official` (NDT-Transformer's `output_files_2k*`, used as they are), `dense`
    /// (sampled from dense submaps in metres, paper config), `benchmark` (sampled from the
    /// normalised 4096-point clouds, PointNetVLAD preset). Default: dense with --raw, else
    /// benchmark.
    #[arg(long)]
    pub cells: Option<CellsMode>,
    /// Evaluation runs: `pointnetvlad` (23, default; index list, needs the 45 official folders),
    /// `pointnetvlad-names` (the same 23 by name: works on a partial download), `ndt` (22), `all`
    /// (any other dataset: the synthetic city, your own runs), `idx:5,6,7` (0-based into the
    /// sorted run folders) or comma-separated folder names.
    #[arg(long, default_value = "pointnetvlad")]
    pub runs: RunSelection,
    /// Training runs: `all` (default), `all-but-last` (PointNetVLAD's `range(len - 1)` quirk),
    /// `idx:...` or names.
    #[arg(long, default_value = "all")]
    pub training_runs: RunSelection,
    /// Raw runs to build with --raw: `all` (default), `idx:...` or names.
    #[arg(long, default_value = "all")]
    pub raw_runs: RunSelection,
    /// Turn bad inputs (malformed CSV rows, missing or truncated submaps, scans the INS does not
    /// cover...) into counted warnings; the items are left out of the sets.
    #[arg(long)]
    pub skip_bad: bool,
    /// Official cell files with N != --expected-cells: `error` (default), `skip` or `keep`.
    #[arg(long, default_value = "error")]
    pub cell_count: CellCountPolicy,
    /// Cells expected per official file.
    #[arg(long, default_value_t = 2000)]
    pub expected_cells: usize,
    /// Sampler config: `paper`, `pointnetvlad`, inline JSON or a JSON file (fields of
    /// `ndt_sample::SamplerConfig`; missing fields take the paper defaults), e.g.
    /// `'{"n_cells":1000,"radius":0.1}'`. Default: the paper config for dense, the
    /// PointNetVLAD preset for benchmark.
    #[arg(long, value_name = "PRESET|JSON|FILE")]
    pub sampler: Option<String>,
    /// Dense-submap config: inline JSON or a JSON file (fields of
    /// `ndt_data::oxford::raw::DenseSubmapConfig`).
    #[arg(long, value_name = "JSON|FILE")]
    pub dense_config: Option<String>,
    /// Folder with `lms_front.txt` and `ins.txt` extrinsics (default: `<raw>/extrinsics/` if it
    /// exists, else the SDK values).
    #[arg(long)]
    pub extrinsics: Option<PathBuf>,
    /// Also write `training_queries_baseline.pickle` (large: rows x rows negatives).
    #[arg(long)]
    pub training_pickle: bool,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// A config given as inline JSON (starts with `{`) or as the path of a JSON file.
fn read_json<T: serde::de::DeserializeOwned>(flag: &str, value: &str) -> anyhow::Result<T> {
    if value.trim_start().starts_with('{') {
        return serde_json::from_str(value).with_context(|| format!("{flag}: invalid inline JSON"));
    }
    let text =
        std::fs::read_to_string(value).with_context(|| format!("{flag}: cannot read {value}"))?;
    serde_json::from_str(&text).with_context(|| format!("{flag} {value}: invalid config"))
}

/// Runs `ndt prepare-oxford`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let cells = args.cells.unwrap_or(if args.raw.is_some() {
        CellsMode::Dense
    } else {
        CellsMode::Benchmark
    });
    let mut options = PrepareOptions::new(PathBuf::new(), &args.out);
    options.root = args.root;
    options.raw = args.raw;
    options.raw_runs = args.raw_runs;
    options.cells = cells;
    options.training = TrainingOptions {
        runs: args.training_runs,
        ..TrainingOptions::default()
    };
    options.eval = EvalOptions {
        runs: args.runs,
        ..EvalOptions::default()
    };
    options.sampler = args
        .sampler
        .as_deref()
        .map(crate::parse_sampler_config)
        .transpose()?;
    if let Some(v) = &args.dense_config {
        options.dense = read_json("--dense-config", v)?;
    }
    options.extrinsics_dir = args.extrinsics;
    options.bad_input = if args.skip_bad {
        BadInput::Skip
    } else {
        BadInput::Error
    };
    options.cell_count = args.cell_count;
    options.expected_cells = args.expected_cells;
    options.jobs = args.jobs;
    options.progress = !args.quiet;
    options.training_pickle = args.training_pickle;

    let report = prepare(&options).context("prepare-oxford failed")?;
    let m = &report.manifest;
    let c = &m.counts;
    println!(
        "prepared {} ({:?} cells) in {:.1} s",
        args.out.display(),
        cells,
        report.elapsed_s
    );
    println!("  benchmark root    {}", m.inputs.benchmark_root.display());
    if c.dense_submaps > 0 {
        println!(
            "  dense submaps     {} (built from raw runs)",
            c.dense_submaps
        );
    }
    println!(
        "  training submaps  {} from {} runs",
        c.training_submaps,
        m.inputs.training_runs.len()
    );
    println!(
        "  test submaps      {} in {} evaluation runs, {} queries",
        c.test_submaps,
        m.inputs.eval_runs.len(),
        c.queries
    );
    println!("  (PointNetVLAD and NDT-Transformer report 21,711 training and 3,030 test submaps)");
    for (run, q) in &c.queries_per_run {
        println!(
            "    {run}: {q} queries, {} database",
            c.database_per_run[run]
        );
    }
    match cells {
        CellsMode::Official => {
            println!(
                "  cells             {} official files accepted",
                c.cells_official
            );
            for w in &c.cells_wrong_count {
                println!(
                    "    {} has {} cells ({:?})",
                    w.file.display(),
                    w.n_cells,
                    args.cell_count
                );
            }
        }
        _ => {
            let rate = report.cells.written as f64 / report.cells.elapsed_s.max(1e-9);
            println!(
                "  cells             {} written, {} reused ({rate:.1} clouds/s)",
                c.cells_written, c.cells_reused
            );
        }
    }
    println!("  skipped           {}", m.skipped.len());
    for s in m.skipped.iter().take(20) {
        println!("    {s}");
    }
    if m.skipped.len() > 20 {
        println!(
            "    ... and {} more (see manifest.json)",
            m.skipped.len() - 20
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;

    #[derive(Debug, Parser)]
    struct Cli {
        #[command(flatten)]
        args: Args,
    }

    fn parse(flags: &[&str]) -> Result<Args, String> {
        Cli::try_parse_from(std::iter::once("ndt").chain(flags.iter().copied()))
            .map(|c| c.args)
            .map_err(|e| e.to_string())
    }

    #[test]
    fn the_flags_parse_into_the_library_options() -> Result<(), String> {
        let a = parse(&["--root", "b", "--out", "p"])?;
        assert_eq!(a.root.as_deref(), Some(std::path::Path::new("b")));
        assert_eq!(a.runs, RunSelection::PointNetVlad23);
        assert_eq!(a.training_runs, RunSelection::All);
        assert_eq!(a.cell_count, CellCountPolicy::Error);
        assert_eq!(a.cells, None);
        let a = parse(&[
            "--root",
            "b",
            "--out",
            "p",
            "--cells",
            "official",
            "--runs",
            "idx:1,2",
            "--training-runs",
            "all-but-last",
            "--cell-count",
            "keep",
            "--sampler",
            r#"{"n_cells": 1000, "radius": 0.1}"#,
        ])?;
        assert_eq!(a.cells, Some(CellsMode::Official));
        assert_eq!(a.runs, RunSelection::Indices(vec![1, 2]));
        assert_eq!(a.training_runs, RunSelection::AllButLast);
        assert_eq!(a.cell_count, CellCountPolicy::Keep);
        let sampler = crate::parse_sampler_config(a.sampler.as_deref().unwrap_or_default())
            .map_err(|e| e.to_string())?;
        assert_eq!((sampler.n_cells, sampler.radius), (1000, 0.1));
        Ok(())
    }

    #[test]
    fn bad_flags_are_errors_that_say_why() {
        let err = parse(&["--root", "b", "--out", "p", "--cells", "dense2"]).unwrap_err();
        assert!(
            err.contains("expected official, dense or benchmark"),
            "{err}"
        );
        let err = parse(&["--root", "b", "--out", "p", "--runs", "idx:1,x"]).unwrap_err();
        assert!(err.contains("is not a run index"), "{err}");
        // --root is not used with --raw: giving both is an error, not a silent choice.
        let err = parse(&["--root", "b", "--raw", "r", "--out", "p"]).unwrap_err();
        assert!(err.contains("cannot be used with"), "{err}");
        assert!(parse(&["--out", "p"]).is_err());
        let err =
            read_json::<ndt_data::oxford::raw::DenseSubmapConfig>("--dense-config", "{\"x\": }")
                .unwrap_err()
                .to_string();
        assert!(err.contains("--dense-config: invalid inline JSON"), "{err}");
    }
}
