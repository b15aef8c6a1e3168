//! `ndt index search`: the nearest database places of a batch of descriptors from any model
//! (ours, or PyTorch's saved with `np.save`), through the same search as `ndt locate`
//! (`DescriptorDb::search`): exact, or the database's approximate index with `--approximate`
//! (the default for databases of 10^6 places and more that have one).
//!
//! ```text
//! ndt index search --index DB --queries Q.npy [--top-k 25] [--output R.npz|R.json] [--json] [--force]
//! ```
//!
//! - `Q.npy`: `[queries, dim]` float32 or float64, `dim` the database's.
//! - `--output R.npz`: `indices` (`<i8`, `[queries, k]`, database rows nearest first) and
//!   `distances` (`<f8`, Euclidean), padded with -1 / +inf where the database has fewer than
//!   `k` rows (`np.load(R)["indices"]`); `--output R.json` and `--json` (stdout): the same
//!   neighbours with their places ([`ndt_index::SearchResults`]).
//! - An existing output is refused unless `--force`; an output that is one of the inputs is
//!   always refused, before any work. A summary goes to stderr.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use ndt_index::{Backend, DescriptorDb, Descriptors, SearchResults};

/// Arguments of `ndt index search`.
#[derive(Debug, clap::Args)]
pub struct SearchArgs {
    /// The database directory (`ndt index build`).
    #[arg(long, value_name = "DB")]
    pub index: PathBuf,
    /// Query descriptors, `[queries, dim]` npy (float32 or float64).
    #[arg(long, value_name = "Q.npy")]
    pub queries: PathBuf,
    /// Neighbours per query (the benchmark's 25 by default).
    #[arg(long, default_value_t = 25, value_name = "K")]
    pub top_k: usize,
    /// Results file: `.npz` (indices and distances) or `.json` (with the places).
    #[arg(short, long, value_name = "R.npz|R.json")]
    pub output: Option<PathBuf>,
    /// Print the results as JSON on stdout.
    #[arg(long)]
    pub json: bool,
    /// Replace an existing --output file.
    #[arg(long)]
    pub force: bool,
    /// Exact or approximate search.
    #[command(flatten)]
    pub backend: super::backend_args::BackendArgs,
}

/// What `--output` holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum OutputKind {
    Npz,
    Json,
}

/// Runs `ndt index search`.
pub fn search(args: SearchArgs) -> Result<()> {
    if args.top_k == 0 {
        bail!("--top-k must be at least 1");
    }
    let output = match &args.output {
        None if !args.json => bail!("nothing to write: give --output R.npz|R.json or --json"),
        None => None,
        Some(path) => {
            let kind = match path.extension().and_then(|e| e.to_str()) {
                Some(e) if e.eq_ignore_ascii_case("npz") => OutputKind::Npz,
                Some(e) if e.eq_ignore_ascii_case("json") => OutputKind::Json,
                _ => bail!("{}: --output must end in .npz or .json", path.display()),
            };
            // The database's own files too: the directory alone only guards against
            // replacing the directory.
            let (db_npy, db_places) = (
                args.index.join("descriptors.npy"),
                args.index.join("places.json"),
            );
            ndt_fs::refuse_overwrite(
                &[ndt_fs::Output::File(path)],
                &[
                    ("--index", &args.index),
                    ("--index descriptors", &db_npy),
                    ("--index places", &db_places),
                    ("--queries", &args.queries),
                ],
            )?;
            if path.exists() && !args.force {
                bail!(
                    "{}: already exists; choose another --output or pass --force",
                    path.display()
                );
            }
            Some((path, kind))
        }
    };
    if !args.index.is_dir() {
        bail!("{}: no such database directory", args.index.display());
    }
    if !args.queries.is_file() {
        bail!("{}: no such file", args.queries.display());
    }
    let db = DescriptorDb::load(&args.index)?;
    let queries = Descriptors::read_npy(&args.queries)?;
    if queries.dim() != db.dim() && !queries.is_empty() {
        bail!(
            "{}: descriptors of dimension {}, but the database {} holds dimension {}",
            args.queries.display(),
            queries.dim(),
            args.index.display(),
            db.dim()
        );
    }
    let backend = args.backend.backend(&db)?;
    let t = Instant::now();
    let rows = db.search(&queries, args.top_k, backend)?;
    let search_ms = t.elapsed().as_secs_f64() * 1e3;
    let results = SearchResults::new(rows, args.top_k)?;
    match output {
        Some((path, OutputKind::Npz)) => results.write_npz(path)?,
        Some((path, OutputKind::Json)) => results.write_json(path, Some(db.places()))?,
        None => {}
    }
    if args.json {
        println!(
            "{}",
            serde_json::to_string(&results.to_json(Some(db.places())))
                .context("serialising the results")?
        );
    }
    eprintln!(
        "ndt index search: {} queries x top {} over {} places (dim {}, {}) in {search_ms:.1} ms{}",
        queries.rows(),
        args.top_k,
        db.len(),
        db.dim(),
        match backend {
            Backend::Approximate(p) => format!("approximate, nprobe {}", p.nprobe),
            _ => "exact".to_string(),
        },
        args.output
            .as_ref()
            .map_or(String::new(), |p| format!(" -> {}", p.display()))
    );
    Ok(())
}
