//! `ndt index`: build and inspect a descriptor database (`DescriptorDb` directory).
//!
//! ```text
//! ndt index build --descriptors FILE.npy --places FILE.csv|FILE.json --output DB [--force]
//!                 [--approximate [--lists N] [--approximate-seed S]]
//! ndt index info DB
//! ndt index search --index DB --queries Q.npy [--top-k 25] [--output R.npz|R.json] [--json]
//!                  [--exact | --approximate [--nprobe N]]
//! ndt index push --postgres URL --descriptors FILE.npy --places FILE.csv|FILE.json [--table T]
//! ```
//!
//! `search` is in [`super::index_search`], `push` (the PostgreSQL + pgvector map database) in
//! [`super::index_push`].
//!
//! - `--places` gives one place per descriptor row, in row order:
//!   - CSV with a header naming its columns, any order: `northing` and `easting` (metres,
//!     also `northing_m` / `easting_m`) are required; `file`, `run` and `timestamp`
//!     (microseconds) are optional. The Oxford `timestamp,northing,easting` files work as they
//!     are. Read with the `csv` crate ([`ndt_places::CsvTable`]): quoted fields, a UTF-8 BOM;
//!     a column named twice, a non-finite or out-of-range number (positions beyond 1e9 m, a
//!     timestamp beyond the 64-bit range) is an error naming the file, line and column.
//!   - JSON: an array of objects with the same keys.
//! - DB is a new directory (`descriptors.npy` + `places.json`); it is written into a temporary
//!   directory beside it and renamed, so it appears complete or not at all. An existing DB is
//!   refused unless `--force` (which replaces only a descriptor database, in one atomic
//!   exchange on Linux), checked before reading the inputs; a DB path that is or holds
//!   `--descriptors` or `--places` is always refused.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use ndt_index::{DescriptorDb, Descriptors, PlaceMeta, Position, Timestamp};
use ndt_places::{Column, CsvTable};

/// Arguments of `ndt index`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// What to do.
    #[command(subcommand)]
    pub action: Action,
}

/// `ndt index` actions.
#[derive(Debug, clap::Subcommand)]
pub enum Action {
    /// Descriptors plus positions -> a database directory.
    Build(BuildArgs),
    /// The nearest places of a batch of query descriptors (npz or JSON out).
    Search(super::index_search::SearchArgs),
    /// Descriptors and places into the map database on PostgreSQL + pgvector.
    Push(super::index_push::PushArgs),
    /// Print the size, dimension, runs and extent of a database.
    Info {
        /// The database directory.
        db: PathBuf,
    },
}

/// Arguments of `ndt index build`.
#[derive(Debug, clap::Args)]
pub struct BuildArgs {
    /// Descriptor matrix, `[n, dim]` npy (float32 or float64).
    #[arg(long, value_name = "FILE.npy")]
    pub descriptors: PathBuf,
    /// One place per descriptor row, in row order. CSV: a header naming the columns (any order),
    /// `northing,easting` required (metres; also `northing_m`, `easting_m`), `file`, `run` and
    /// `timestamp` (integer microseconds) optional, e.g. `file,run,timestamp,northing,easting`
    /// then `a.pcd,day1,1415984726474530,5735678.25,620139.5`; the Oxford
    /// `timestamp,northing,easting` files work as they are. `.json`: an array of objects with
    /// the same keys.
    #[arg(long, value_name = "FILE.csv|FILE.json")]
    pub places: PathBuf,
    /// The database directory to create.
    #[arg(short, long, value_name = "DB")]
    pub output: PathBuf,
    /// Replace an existing DB: only a descriptor database (`ndt index info` reads it), never
    /// any other directory; the new one takes its place in one atomic step (Linux) and the old
    /// one is removed.
    #[arg(long)]
    pub force: bool,
    /// The approximate index.
    #[command(flatten)]
    pub approximate: super::backend_args::ApproximateBuildArgs,
}

/// One place as given in a places file (JSON form).
#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct PlaceRow {
    #[serde(default)]
    run: String,
    #[serde(default)]
    file: String,
    #[serde(default)]
    timestamp: i64,
    #[serde(alias = "northing")]
    northing_m: f64,
    #[serde(alias = "easting")]
    easting_m: f64,
}

impl From<PlaceRow> for PlaceMeta {
    fn from(r: PlaceRow) -> Self {
        PlaceMeta {
            run: r.run,
            file: r.file,
            timestamp: Timestamp::from_micros(r.timestamp),
            position: Position::new(r.northing_m, r.easting_m),
        }
    }
}

/// Reads a places CSV (see the module doc) through [`ndt_places::CsvTable`]: quoting, a UTF-8
/// BOM, repeated columns refused, numbers range-checked; errors name the file, line and column.
pub fn read_places_csv(path: &Path) -> Result<Vec<PlaceMeta>> {
    let table = CsvTable::read(path)?;
    let northing = table.require(&["northing", "northing_m"])?;
    let easting = table.require(&["easting", "easting_m"])?;
    let (file, run, timestamp) = (
        table.column(&["file"])?,
        table.column(&["run"])?,
        table.column(&["timestamp"])?,
    );
    let mut places = Vec::with_capacity(table.rows().len());
    for row in table.rows() {
        table.check_width(row)?;
        let text_of = |c: &Option<Column>| -> Result<String> {
            Ok(match c {
                Some(c) => table.text(row, c)?.to_string(),
                None => String::new(),
            })
        };
        let timestamp = match &timestamp {
            Some(c) => table.timestamp(row, c)?,
            None => Timestamp::from_micros(0),
        };
        places.push(PlaceMeta {
            run: text_of(&run)?,
            file: text_of(&file)?,
            timestamp,
            position: Position::new(table.number(row, &northing)?, table.number(row, &easting)?),
        });
    }
    Ok(places)
}

/// Reads a descriptor npy and its places file (one place per row, checked).
pub fn read_descriptors_with_places(
    descriptors: &Path,
    places: &Path,
) -> Result<(Descriptors, Vec<PlaceMeta>)> {
    if !descriptors.is_file() {
        bail!("{}: no such file", descriptors.display());
    }
    let rows = Descriptors::read_npy(descriptors)?;
    let list = read_places(places)?;
    if list.len() != rows.rows() {
        bail!(
            "{} has {} rows but {} lists {} places",
            descriptors.display(),
            rows.rows(),
            places.display(),
            list.len()
        );
    }
    Ok((rows, list))
}

/// Reads a places file, CSV or JSON by extension.
pub fn read_places(path: &Path) -> Result<Vec<PlaceMeta>> {
    if !path.is_file() {
        bail!("{}: no such file", path.display());
    }
    let json = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("json"));
    if !json {
        return read_places_csv(path);
    }
    let bytes = std::fs::read(path).with_context(|| format!("{}", path.display()))?;
    let rows: Vec<PlaceRow> = serde_json::from_slice(&bytes).with_context(|| {
        format!(
            "{}: expected a JSON array of {{northing, easting, file?, run?, timestamp?}}",
            path.display()
        )
    })?;
    for (i, r) in rows.iter().enumerate() {
        if !(r.northing_m.is_finite() && r.easting_m.is_finite()) {
            bail!("{}: place {i} has a non-finite position", path.display());
        }
    }
    Ok(rows.into_iter().map(PlaceMeta::from).collect())
}

/// Saves `db` as the new directory `dir`: into a temporary sibling, then renamed
/// ([`ndt_fs::create_dir_via`]).
pub fn save_new_db(db: &DescriptorDb, dir: &Path) -> Result<()> {
    if dir.exists() {
        bail!(
            "{}: already exists; remove it, choose another --output or pass --force",
            dir.display()
        );
    }
    ndt_fs::create_dir_via(dir, |tmp| db.save(tmp).map_err(anyhow::Error::from))
}

/// Refuses `--force` over anything but a descriptor database.
fn check_replaceable(dir: &Path) -> Result<()> {
    if dir.exists() {
        DescriptorDb::load(dir).map_err(|e| {
            anyhow::anyhow!(
                "{}: not a descriptor database ({}), so --force will not replace it",
                dir.display(),
                ndt_app::one_line(&e.to_string())
            )
        })?;
    }
    Ok(())
}

/// Runs `ndt index`.
pub fn run(args: Args) -> Result<()> {
    match args.action {
        Action::Build(b) => build(b),
        Action::Search(s) => super::index_search::search(s),
        Action::Push(p) => super::index_push::push(p),
        Action::Info { db } => info(&db),
    }
}

fn build(args: BuildArgs) -> Result<()> {
    if !args.descriptors.is_file() {
        bail!("{}: no such file", args.descriptors.display());
    }
    ndt_fs::refuse_overwrite(
        &[ndt_fs::Output::Dir(&args.output)],
        &[
            ("--descriptors", &args.descriptors),
            ("--places", &args.places),
        ],
    )?;
    if args.force {
        check_replaceable(&args.output)?;
    } else if args.output.exists() {
        bail!(
            "{}: already exists; remove it, choose another --output or pass --force",
            args.output.display()
        );
    }
    let (descriptors, places) = read_descriptors_with_places(&args.descriptors, &args.places)?;
    let mut db = DescriptorDb::from_parts(descriptors, places)?;
    args.approximate.build_into(&mut db)?;
    if args.force {
        ndt_fs::replace_dir_via(&args.output, |tmp| {
            db.save(tmp).map_err(anyhow::Error::from)
        })?;
    } else {
        save_new_db(&db, &args.output)?;
    }
    println!(
        "ndt index build: {} places of dim {} -> {}",
        db.len(),
        db.dim(),
        args.output.display()
    );
    Ok(())
}

fn info(dir: &Path) -> Result<()> {
    if !dir.is_dir() {
        bail!("{}: no such database directory", dir.display());
    }
    let db = DescriptorDb::load(dir)?;
    println!("{}: {} places, dim {}", dir.display(), db.len(), db.dim());
    let mut runs: BTreeMap<&str, usize> = BTreeMap::new();
    for p in db.places() {
        *runs.entry(p.run.as_str()).or_default() += 1;
    }
    for (run, n) in &runs {
        let run = if run.is_empty() { "(no run)" } else { run };
        println!("  run {run}: {n} places");
    }
    if let Some(first) = db.places().first() {
        let Position {
            northing_m: mut n0,
            easting_m: mut e0,
        } = first.position;
        let (mut n1, mut e1) = (n0, e0);
        for p in db.places() {
            n0 = n0.min(p.position.northing_m);
            n1 = n1.max(p.position.northing_m);
            e0 = e0.min(p.position.easting_m);
            e1 = e1.max(p.position.easting_m);
        }
        println!("  northing {n0:.1} .. {n1:.1} m, easting {e0:.1} .. {e1:.1} m");
    }
    match (db.approximate(), db.approximate_error()) {
        (Some(a), _) => {
            let sizes = a.list_sizes();
            println!(
                "  approximate index: {} lists ({} .. {} places each), {:.1} MB; default search: {}",
                a.lists(),
                sizes.iter().min().unwrap_or(&0),
                sizes.iter().max().unwrap_or(&0),
                a.bytes() as f64 / 1e6,
                match db.default_backend() {
                    ndt_index::Backend::Approximate(p) =>
                        format!("approximate, nprobe {}", p.nprobe),
                    _ => format!(
                        "exact (below {} places)",
                        ndt_index::APPROXIMATE_DEFAULT_MIN_ROWS
                    ),
                }
            );
        }
        (None, Some(why)) => println!("  approximate index not usable: {}", ndt_app::one_line(why)),
        (None, None) => println!("  no approximate index (exact search)"),
    }
    Ok(())
}
