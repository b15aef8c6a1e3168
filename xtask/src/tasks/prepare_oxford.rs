//! `cargo xtask prepare-oxford`: the Oxford RobotCar benchmark to a prepared directory (sets,
//! official pickles, NDT cells per submap, manifest). Glue over `ndt_data::oxford::prepare`.

use std::path::PathBuf;

use anyhow::Context;
use ndt_data::oxford::{
    BadInput, CellCountPolicy, CellsMode, EvalOptions, PrepareOptions, RunSelection,
    TrainingOptions, prepare,
};

/// Arguments of `cargo xtask prepare-oxford`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The PointNetVLAD `benchmark_datasets/` folder (the one holding `oxford/`).
    #[arg(long, required_unless_present = "raw")]
    root: Option<PathBuf>,
    /// The prepared directory to write (sets, pickles, cells, manifest.json).
    #[arg(long)]
    out: PathBuf,
    /// A raw RobotCar root (`<run>/lms_front/`, `lms_front.timestamps`, `gps/ins.csv`): dense
    /// submaps in metres are built into `<out>/dense` and their cells sampled.
    #[arg(long)]
    raw: Option<PathBuf>,
    /// Cells: `official` (NDT-Transformer's `output_files_2k*`, used as they are), `dense`
    /// (sampled from dense submaps in metres, paper config), `benchmark` (sampled from the
    /// normalised 4096-point clouds, PointNetVLAD preset). Default: dense with --raw, else
    /// benchmark.
    #[arg(long, value_parser = parse_cells)]
    cells: Option<CellsMode>,
    /// Evaluation runs: `pointnetvlad` (23, default; index list, needs the 45 official folders),
    /// `pointnetvlad-names` (the same 23 by name: works on a partial download), `ndt` (22), `all`,
    /// `idx:5,6,7` (0-based into the sorted run folders) or comma-separated folder names.
    #[arg(long, default_value = "pointnetvlad", value_parser = parse_runs)]
    runs: RunSelection,
    /// Training runs: `all` (default), `all-but-last` (PointNetVLAD's `range(len - 1)` quirk),
    /// `idx:...` or names.
    #[arg(long, default_value = "all", value_parser = parse_runs)]
    training_runs: RunSelection,
    /// Raw runs to build with --raw: `all` (default), `idx:...` or names.
    #[arg(long, default_value = "all", value_parser = parse_runs)]
    raw_runs: RunSelection,
    /// Turn bad inputs (malformed CSV rows, missing or truncated submaps, scans the INS does not
    /// cover...) into counted warnings; the items are left out of the sets.
    #[arg(long)]
    skip_bad: bool,
    /// Official cell files with N != --expected-cells: `error` (default), `skip` or `keep`.
    #[arg(long, default_value = "error", value_parser = parse_count_policy)]
    cell_count: CellCountPolicy,
    /// Cells expected per official file.
    #[arg(long, default_value_t = 2000)]
    expected_cells: usize,
    /// Sampler config: `paper`, `pointnetvlad`, inline JSON or a JSON file (fields of
    /// `ndt_sample::SamplerConfig`; missing fields take the paper defaults). Default: the paper
    /// config for dense, the PointNetVLAD preset for benchmark.
    #[arg(long, value_name = "PRESET|JSON")]
    sampler: Option<String>,
    /// Dense-submap config (JSON, fields of `ndt_data::oxford::raw::DenseSubmapConfig`).
    #[arg(long)]
    dense_config: Option<PathBuf>,
    /// Folder with `lms_front.txt` and `ins.txt` extrinsics (default: `<raw>/extrinsics/` if it
    /// exists, else the SDK values).
    #[arg(long)]
    extrinsics: Option<PathBuf>,
    /// Also write `training_queries_baseline.pickle` (large: rows x rows negatives).
    #[arg(long)]
    training_pickle: bool,
    /// Worker threads (default: all cores).
    #[arg(long)]
    jobs: Option<usize>,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

fn parse_cells(s: &str) -> Result<CellsMode, String> {
    match s {
        "official" => Ok(CellsMode::Official),
        "dense" => Ok(CellsMode::Dense),
        "benchmark" => Ok(CellsMode::Benchmark),
        _ => Err(format!("{s:?}: expected official, dense or benchmark")),
    }
}

fn parse_count_policy(s: &str) -> Result<CellCountPolicy, String> {
    match s {
        "error" => Ok(CellCountPolicy::Error),
        "skip" => Ok(CellCountPolicy::Skip),
        "keep" => Ok(CellCountPolicy::Keep),
        _ => Err(format!("{s:?}: expected error, skip or keep")),
    }
}

fn parse_runs(s: &str) -> Result<RunSelection, String> {
    Ok(match s {
        "all" => RunSelection::All,
        "all-but-last" => RunSelection::AllButLast,
        "pointnetvlad" => RunSelection::PointNetVlad23,
        "ndt" => RunSelection::Ndt22,
        "pointnetvlad-names" => RunSelection::Names(
            ndt_data::oxford::POINTNETVLAD_EVAL_RUN_NAMES
                .iter()
                .map(|s| s.to_string())
                .collect(),
        ),
        _ => match s.strip_prefix("idx:") {
            Some(list) => RunSelection::Indices(
                list.split(',')
                    .map(|i| {
                        i.trim()
                            .parse::<usize>()
                            .map_err(|_| format!("{i:?} is not an index"))
                    })
                    .collect::<Result<_, _>>()?,
            ),
            None => RunSelection::Names(s.split(',').map(|n| n.trim().to_string()).collect()),
        },
    })
}

fn read_json<T: serde::de::DeserializeOwned>(path: &PathBuf) -> anyhow::Result<T> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}: invalid config", path.display()))
}

/// Runs `cargo xtask prepare-oxford`.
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
        .map(ndt_app::parse_sampler_config)
        .transpose()?;
    if let Some(path) = &args.dense_config {
        options.dense = read_json(path)?;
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
