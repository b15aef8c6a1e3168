//! `ndt recall`: scores per-run descriptor files with the official Oxford evaluation protocol.
//!
//! ```text
//! ndt recall --database-sets FILE --query-sets FILE --descriptors DIR
//!            [--json PATH] [--plot PATH] [--map PATH [--map-pair M,N]] [--name NAME]
//! ```
//!
//! - The sets are the official pickles (`oxford_evaluation_database.pickle` /
//!   `oxford_evaluation_query.pickle`, recognised by their first bytes, any protocol 0-5) or our own
//!   versioned JSON of `EvalSets` (`ndt-data/eval-sets`, e.g. `evaluation.json` of a prepared
//!   benchmark); with JSON, databases come from the first file and queries from the second
//!   (they may be the same file). Both must be in the same format.
//! - DIR holds `database_descriptors_<run>.npy` and `query_descriptors_<run>.npy` (float32 or
//!   float64, `[rows, dim]`, one row per place/query of run index `<run>`), from any model.
//! - Prints one line per (database, query) pair, the averages and the Table I rows; `--json`
//!   writes the full results, `--plot` the Recall@1..25 curve (PNG, or SVG by extension),
//!   `--map` the retrieval map of pair `--map-pair` (default: the first pair). Outputs are
//!   written atomically (existing files are replaced). Bad input (row counts, NaN, dimensions)
//!   is one error line, exit 1.
//! - Every argument is checked before the evaluation: `--map-pair` (two different runs of the
//!   sets), and each output path (not a directory, not under a file, not one of the inputs:
//!   the sets or a file of DIR, and no two outputs the same file).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use ndt_data::sets_pickle::OfficialEvalSets;
use ndt_eval::plot::{Curve, plot_recall_curves, plot_retrieval_map};
use ndt_eval::report::table_i_markdown;
use ndt_eval::{RunDescriptors, evaluate};
use ndt_places::EvalSets;

/// Arguments of `ndt recall`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Evaluation database sets: official pickle or our EvalSets JSON.
    #[arg(long, value_name = "FILE")]
    pub database_sets: PathBuf,
    /// Evaluation query sets: official pickle or our EvalSets JSON.
    #[arg(long, value_name = "FILE")]
    pub query_sets: PathBuf,
    /// Folder of `database_descriptors_<run>.npy` and `query_descriptors_<run>.npy`.
    #[arg(long, value_name = "DIR")]
    pub descriptors: PathBuf,
    /// Write the results (every pair and the averages) as JSON.
    #[arg(long, value_name = "PATH")]
    pub json: Option<PathBuf>,
    /// Draw the average Recall@1..25 curve (PNG, or SVG if PATH ends in .svg).
    #[arg(long, value_name = "PATH")]
    pub plot: Option<PathBuf>,
    /// Draw the retrieval map of one pair (PNG or SVG).
    #[arg(long, value_name = "PATH")]
    pub map: Option<PathBuf>,
    /// The pair of the retrieval map: database run, query run (default: the first pair).
    #[arg(long, value_name = "M,N", requires = "map")]
    pub map_pair: Option<String>,
    /// Name of the model in the table and the plot legend.
    #[arg(long, default_value = "ours")]
    pub name: String,
}

/// Whether `path` is a pickle (any protocol) rather than JSON, from its first bytes.
fn is_pickle(path: &Path) -> Result<bool> {
    use std::io::Read;
    let mut head = Vec::with_capacity(256);
    std::fs::File::open(path)
        .and_then(|f| f.take(256).read_to_end(&mut head))
        .with_context(|| format!("{}", path.display()))?;
    Ok(ndt_data::pickle::looks_like_pickle(&head))
}

/// Reads the sets in either format (see the module doc).
fn read_sets(database: &Path, query: &Path) -> Result<EvalSets> {
    match (is_pickle(database)?, is_pickle(query)?) {
        (true, true) => Ok(EvalSets::read_official(database, query)?),
        (false, false) => {
            let db = EvalSets::read_json(database)?;
            if database == query {
                return Ok(db);
            }
            let q = EvalSets::read_json(query)?;
            if db.databases.len() != q.queries.len() {
                bail!(
                    "{} has {} database runs but {} has {} query runs",
                    database.display(),
                    db.databases.len(),
                    query.display(),
                    q.queries.len()
                );
            }
            let run_names = if q.run_names.is_empty() {
                db.run_names
            } else {
                q.run_names
            };
            Ok(EvalSets {
                run_names,
                databases: db.databases,
                queries: q.queries,
            })
        }
        _ => bail!(
            "{} and {} must both be official pickles or both EvalSets JSON",
            database.display(),
            query.display()
        ),
    }
}

fn parse_pair(s: &str) -> Result<(usize, usize)> {
    let parsed = s
        .split_once(',')
        .and_then(|(a, b)| Some((a.trim().parse().ok()?, b.trim().parse().ok()?)));
    parsed.with_context(|| format!("--map-pair {s:?}: expected two run indices M,N"))
}

/// The output files of `args`, with their flags.
fn outputs(args: &Args) -> Vec<(&'static str, &Path)> {
    [
        ("--json", &args.json),
        ("--plot", &args.plot),
        ("--map", &args.map),
    ]
    .into_iter()
    .filter_map(|(flag, p)| p.as_deref().map(|p| (flag, p)))
    .collect()
}

/// Refuses, before any work, output paths that cannot be written or would overwrite an input.
fn check_outputs(args: &Args) -> Result<()> {
    let mut guard = ndt_fs::InputGuard::default();
    guard.add_as("--database-sets", &args.database_sets);
    guard.add_as("--query-sets", &args.query_sets);
    guard.add_as("--descriptors", &args.descriptors);
    if let Ok(entries) = std::fs::read_dir(&args.descriptors) {
        for entry in entries.flatten() {
            guard.add_as("--descriptors", &entry.path());
        }
    }
    let outputs = outputs(args);
    for (flag, path) in &outputs {
        if path.is_dir() {
            bail!(
                "{flag} {}: is a directory, expected a file path",
                path.display()
            );
        }
        if let Some(file) = path.ancestors().skip(1).find(|a| a.is_file()) {
            bail!(
                "{flag} {}: {} is a file, not a directory",
                path.display(),
                file.display()
            );
        }
    }
    guard.check_all(outputs.iter().map(|(_, p)| ndt_fs::Output::File(p)))?;
    Ok(())
}

/// The pair `--map` draws (`--map-pair`, else the first), checked against the sets' runs.
fn map_pair(args: &Args, runs: usize) -> Result<Option<(usize, usize)>> {
    if args.map.is_none() {
        return Ok(None);
    }
    let (m, n) = match &args.map_pair {
        Some(s) => parse_pair(s)?,
        None if runs >= 2 => (0, 1),
        None => bail!("--map: there is no pair of runs ({runs} run in the sets)"),
    };
    if m == n || m >= runs || n >= runs {
        bail!(
            "--map-pair {m},{n}: no such pair of different runs (the sets have runs 0..{})",
            runs.saturating_sub(1)
        );
    }
    Ok(Some((m, n)))
}

/// Runs `ndt recall`.
pub fn run(args: Args) -> Result<()> {
    if let Some(s) = &args.map_pair {
        parse_pair(s)?;
    }
    check_outputs(&args)?;
    let sets = read_sets(&args.database_sets, &args.query_sets)?;
    let pair = map_pair(&args, sets.databases.len())?;
    let descriptors = RunDescriptors::load_dir(&args.descriptors, &sets)?;
    let results = evaluate(&sets, &descriptors)?;
    print!("{}", results.summary());
    println!();
    print!("{}", table_i_markdown(&[(&args.name, &results)]));
    if let Some(path) = &args.json {
        results.write_json(path)?;
        println!("results: {}", path.display());
    }
    if let Some(path) = &args.plot {
        let curve = Curve {
            name: &args.name,
            recall_at_n: &results.average_recall_at_n,
        };
        plot_recall_curves(&[curve], path)?;
        println!("recall curve: {}", path.display());
    }
    if let (Some(path), Some((m, n))) = (&args.map, pair) {
        let pair = results
            .pairs
            .iter()
            .find(|p| p.database_run == m && p.query_run == n)
            .with_context(|| format!("--map-pair {m},{n}: no such pair of different runs"))?;
        plot_retrieval_map(&sets, pair, path)?;
        println!("retrieval map: {}", path.display());
    }
    Ok(())
}
