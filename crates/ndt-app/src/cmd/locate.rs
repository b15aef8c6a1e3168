//! `ndt locate`: point clouds to their nearest places in a descriptor database.
//!
//! ```text
//! ndt locate [--weights W] (--index DB | --postgres URL [--table T] [--ef-search N] [--probes N]) CLOUD...
//!            [--top-k 5] [--radius-m R --near N,E]
//!            [--preset paper|pointnetvlad] [--cell-radius R] [--input-format FORMAT]
//!            [--net-config PRESET|JSON] [--timings] [--exact | --approximate [--nprobe N]]
//!            [--drop-non-finite[=false]] [--max-range M] [--crop XMIN,YMIN,ZMIN,XMAX,YMAX,ZMAX]
//! ```
//!
//! Cloud hygiene and the units check as in `ndt cells` (notes and warnings on stderr); a cloud
//! that lost points gets `"dropped": {"non_finite", "beyond_range", "outside_crop"}` in its JSON
//! line, and cells that are all one Gaussian are an error (`Localiser::cells`).
//!
//! Per cloud (an `ndt_pipeline::Localiser`): read (any format of `ndt_data::cloud_io`), sample
//! the network's `n_cells` NDT cells (`--preset` sampler, `--cell-radius` overriding its
//! radius), one eval forward, top-k search (all places, or only those within `--radius-m` metres of `--near
//! NORTHING,EASTING`): exact, or the database's approximate index (`--approximate`, the
//! default from 10^6 places when the database has one; `--exact` forces exact). With
//! `--postgres URL` the places come from the map database on PostgreSQL + pgvector instead
//! (`ndt index push`; `ndt_mapdb::MapDb::search`: pgvector's HNSW index, the prior as a SQL
//! filter), and each match carries the table's `id` in place of the row `index`. One JSON
//! line per cloud on stdout:
//!
//! ```text
//! {"cloud":"a.pcd","matches":[{"rank":1,"index":7,"run":"r","file":"f","timestamp":0,
//!  "northing_m":1.0,"easting_m":2.0,"distance":0.12}, ...]}
//! ```
//!
//! `--timings` adds `"timings_ms": {read, cells, network, search, total}` per cloud and prints
//! the one-off start-up costs (loading weights and the index) on stderr. The weights' output
//! dimension must equal the database's. Errors in the arguments, the weights or the index are
//! one line, exit 1, before any cloud. Clouds are processed in order; as in `ndt cells`, a
//! cloud that fails (unreadable, too few points) is reported on stderr (`error: ...`), gets no
//! JSON line, and the others are still located; the run then exits 1 with a count of the
//! failures (with a single cloud: its error line alone).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use ndt_index::DescriptorDb;
use ndt_pipeline::{Localiser, Prior};
use ndt_sample::{SamplerConfig, SamplerPreset};
use serde_json::json;

use super::cloud_args::{CloudArgs, read_cloud_checked};
use super::net_args::DefaultNetArgs;

/// Arguments of `ndt locate`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The network (default: the committed model for `--preset`'s clouds).
    #[command(flatten)]
    pub net: DefaultNetArgs,
    /// The database directory (`ndt index build`).
    #[arg(
        long,
        value_name = "DB",
        required_unless_present = "postgres",
        conflicts_with = "postgres"
    )]
    pub index: Option<PathBuf>,
    /// Search the map database on PostgreSQL + pgvector instead of --index: a connection URL
    /// (`postgresql://USER@HOST:PORT/DB`, as `ndt index push` took).
    #[arg(long, value_name = "URL")]
    pub postgres: Option<String>,
    /// The places table of --postgres.
    #[arg(long, value_name = "T", default_value = "ndt_places")]
    pub table: String,
    /// HNSW search width of --postgres (pgvector's hnsw.ef_search; default 40, at least
    /// --top-k).
    #[arg(long, value_name = "N", requires = "postgres")]
    pub ef_search: Option<u32>,
    /// IVFFlat lists scanned by --postgres when the table has an IVFFlat index (pgvector's
    /// ivfflat.probes; default 10).
    #[arg(long, value_name = "N", requires = "postgres")]
    pub probes: Option<u32>,
    /// Point clouds to locate.
    #[arg(required = true, value_name = "CLOUD")]
    pub clouds: Vec<PathBuf>,
    /// Number of places returned per cloud.
    #[arg(long, default_value_t = 5, value_name = "K")]
    pub top_k: usize,
    /// Exact or approximate search.
    #[command(flatten)]
    pub backend: super::backend_args::BackendArgs,
    /// Search only places within this many metres of `--near`.
    #[arg(long, value_name = "R", requires = "near")]
    pub radius_m: Option<f64>,
    /// Prior position NORTHING,EASTING (metres) for `--radius-m`.
    #[arg(long, value_name = "N,E", requires = "radius_m")]
    pub near: Option<String>,
    /// Base sampler configuration (its cell count is replaced by the network's).
    #[arg(long, value_enum, default_value_t = SamplerPreset::Paper)]
    pub preset: SamplerPreset,
    /// Cell neighbourhood radius in cloud units (default: the preset's; `--cell-radius-m` is
    /// the old spelling).
    #[arg(long, value_name = "R", alias = "cell-radius-m")]
    pub cell_radius: Option<f64>,
    /// Point cloud format (`auto`: from the extension, `.bin` = PointNetVLAD float64).
    #[arg(long, value_enum, default_value_t = InputFormat::Auto)]
    pub input_format: InputFormat,
    /// Cloud hygiene: non-finite points, range, crop.
    #[command(flatten)]
    pub cloud: CloudArgs,
    /// Add per-stage timings to every JSON line and print start-up costs on stderr.
    #[arg(long)]
    pub timings: bool,
}

/// `--input-format`: the same choices as `ndt cells`.
pub use super::cells::InputFormat;

fn parse_near(s: &str) -> Result<(f64, f64)> {
    let parsed = s
        .split_once(',')
        .and_then(|(a, b)| Some((a.trim().parse().ok()?, b.trim().parse().ok()?)));
    parsed.with_context(|| format!("--near {s:?}: expected NORTHING,EASTING in metres"))
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// Runs `ndt locate`.
pub fn run(args: Args) -> Result<()> {
    let hygiene = args.cloud.hygiene()?;
    if args.top_k == 0 {
        bail!("--top-k must be at least 1");
    }
    let near = match (&args.near, args.radius_m) {
        (Some(s), Some(r)) => {
            let (n, e) = parse_near(s)?;
            if !(r.is_finite() && r >= 0.0) {
                bail!("--radius-m {r}: must be finite and >= 0");
            }
            Some(Prior {
                at: ndt_pipeline::Position::new(n, e),
                radius_m: r,
            })
        }
        _ => None,
    };
    for cloud in &args.clouds {
        if !cloud.is_file() {
            bail!("{}: no such file", cloud.display());
        }
    }
    let t = Instant::now();
    let places = open_places(&args)?;
    let index_ms = ms(t);
    let t = Instant::now();
    let net_args = args
        .net
        .resolve(ndt_pipeline::DefaultModel::for_preset(args.preset))?;
    let net = net_args.load()?;
    let weights_ms = ms(t);
    let base = args.preset.config();
    let base = match args.cell_radius {
        Some(r) => SamplerConfig { radius: r, ..base },
        None => base,
    };
    let localiser = Localiser::with_base_sampler(net, base).context("invalid --cell-radius")?;
    let places_name = places.name(&args);
    match &places {
        Places::Local { db, .. } => localiser.check_database(db).with_context(|| {
            format!(
                "weights {} and index {places_name}",
                net_args.weights.display()
            )
        })?,
        Places::Postgres(map) => {
            let dim = map.borrow().dim();
            if dim != localiser.dim() {
                bail!(
                    "weights {} and {places_name}: the network gives {}-d descriptors, the \
                     table holds vector({dim})",
                    net_args.weights.display(),
                    localiser.dim()
                );
            }
        }
    }
    if args.timings {
        let count = match &places {
            Places::Local { db, .. } => db.len().to_string(),
            Places::Postgres(map) => map
                .borrow_mut()
                .len()
                .map_or_else(|_| "?".into(), |n| n.to_string()),
        };
        eprintln!(
            "ndt locate: {places_name}: {count} places opened in {index_ms:.1} ms, weights in \
             {weights_ms:.1} ms"
        );
    }
    let locate_one = |path: &PathBuf| -> Result<serde_json::Value> {
        let t_total = Instant::now();
        let t = Instant::now();
        let read = read_cloud_checked(path, args.input_format, &hygiene, localiser.sampler())?;
        for note in &read.notes {
            eprintln!("{note}");
        }
        let cloud = read.cloud;
        let read_ms = ms(t);
        let t = Instant::now();
        let cells = localiser
            .cells(&cloud)
            .with_context(|| format!("{}", path.display()))?;
        let cells_ms = ms(t);
        let t = Instant::now();
        let descriptor = localiser.describe_one(&cells).with_context(|| {
            format!(
                "{}: network with weights {}",
                path.display(),
                net_args.weights.display()
            )
        })?;
        let network_ms = ms(t);
        let t = Instant::now();
        let matches = places.search(&localiser, &descriptor, args.top_k, near, &args)?;
        let search_ms = ms(t);
        let total_ms = ms(t_total);
        let mut line = json!({
            "cloud": path.display().to_string(),
            "points": cloud.len(),
            "matches": matches,
        });
        if read.report.dropped() > 0 {
            line["dropped"] = json!({
                "non_finite": read.report.non_finite,
                "beyond_range": read.report.beyond_range,
                "outside_crop": read.report.outside_crop,
            });
        }
        if args.timings {
            line["timings_ms"] = json!({
                "read": read_ms,
                "cells": cells_ms,
                "network": network_ms,
                "search": search_ms,
                "total": total_ms,
            });
            eprintln!(
                "{}: read {read_ms:.1} ms, cells {cells_ms:.1} ms, network {network_ms:.1} ms, \
                 search {search_ms:.2} ms, total {total_ms:.1} ms",
                path.display()
            );
        }
        Ok(line)
    };
    let n = args.clouds.len();
    let mut failed = 0usize;
    for path in &args.clouds {
        match locate_one(path) {
            Ok(line) => println!("{line}"),
            Err(err) if n == 1 => return Err(err),
            Err(err) => {
                eprintln!("error: {}", ndt_app::error_line(&err));
                failed += 1;
            }
        }
    }
    if failed > 0 {
        bail!("{failed} of {n} clouds failed (listed above)");
    }
    Ok(())
}

/// Where the places come from: a descriptor database directory (with its search backend) or
/// the map database on PostgreSQL + pgvector.
enum Places {
    Local {
        db: Box<DescriptorDb>,
        backend: ndt_index::Backend,
    },
    Postgres(Box<std::cell::RefCell<ndt_mapdb::MapDb>>),
}

/// Opens `--index` or `--postgres`.
fn open_places(args: &Args) -> Result<Places> {
    if let Some(url) = &args.postgres {
        let b = &args.backend;
        if b.exact || b.approximate || b.nprobe.is_some() {
            bail!(
                "--exact, --approximate and --nprobe choose the search of --index; --postgres \
                 searches with pgvector (--ef-search, --probes)"
            );
        }
        let map = ndt_mapdb::MapDb::open(url, &args.table)?;
        return Ok(Places::Postgres(Box::new(std::cell::RefCell::new(map))));
    }
    let Some(dir) = &args.index else {
        bail!("give --index DB or --postgres URL");
    };
    if !dir.is_dir() {
        bail!("{}: no such database directory", dir.display());
    }
    let db =
        DescriptorDb::load(dir).with_context(|| format!("loading the index {}", dir.display()))?;
    let backend = args
        .backend
        .backend(&db)
        .with_context(|| format!("index {}", dir.display()))?;
    Ok(Places::Local {
        db: Box::new(db),
        backend,
    })
}

impl Places {
    /// The places' name in messages.
    fn name(&self, args: &Args) -> String {
        match self {
            Places::Local { .. } => args
                .index
                .as_ref()
                .map_or_else(String::new, |d| d.display().to_string()),
            Places::Postgres(map) => format!("table {}", map.borrow().table()),
        }
    }

    /// The `k` nearest places of `descriptor` as JSON matches, nearest first.
    fn search(
        &self,
        localiser: &Localiser,
        descriptor: &[f32],
        k: usize,
        near: Option<Prior>,
        args: &Args,
    ) -> Result<Vec<serde_json::Value>> {
        // One match: rank, the row key (`index` or the table's `id`), the place, the distance.
        let matched =
            |rank: usize, key: &str, id: serde_json::Value, p: &ndt_index::PlaceMeta, d: f64| {
                let mut m = json!({
                    "rank": rank,
                    "run": p.run,
                    "file": p.file,
                    "timestamp": p.timestamp,
                    "northing_m": p.position.northing_m,
                    "easting_m": p.position.easting_m,
                    "distance": d,
                });
                m[key] = id;
                m
            };
        match self {
            Places::Local { db, backend } => Ok(localiser
                .search_with(db, descriptor, k, near, *backend)?
                .iter()
                .map(|h| matched(h.rank, "index", json!(h.index), &h.place, h.distance))
                .collect()),
            Places::Postgres(map) => {
                let prior = near.map(|p| (p.at, p.radius_m));
                let found = map.borrow_mut().search(
                    descriptor,
                    k,
                    prior,
                    ndt_mapdb::SearchWidth {
                        ef_search: args.ef_search,
                        probes: args.probes,
                    },
                )?;
                Ok(found
                    .iter()
                    .enumerate()
                    .map(|(i, m)| matched(i + 1, "id", json!(m.id), &m.place, m.distance))
                    .collect())
            }
        }
    }
}
