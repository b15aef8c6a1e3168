//! `ndt index push`: descriptors and their places into the map database on PostgreSQL +
//! pgvector ([`ndt_mapdb::MapDb`]), shared by every robot that can reach the server.
//!
//! ```text
//! ndt index push --postgres URL --descriptors FILE.npy --places FILE.csv|FILE.json
//!                [--table ndt_places] [--batch-rows 10000] [--no-index]
//!                [--pg-index hnsw|ivfflat] [--hnsw-m 16] [--hnsw-ef-construction 64]
//!                [--ivf-lists N]
//! ```
//!
//! The table (and the `vector` extension) is created when missing; places already in it
//! (same run, file and timestamp) are skipped, so a push that was interrupted is finished by
//! running it again. The index (HNSW with pgvector's defaults unless asked otherwise;
//! [`ndt_mapdb::PgIndex`]) is built after the load unless `--no-index`; a table that has
//! another index gets the one asked for in its place. Progress and a
//! summary go to stderr.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Result;
use ndt_mapdb::MapDb;

/// Arguments of `ndt index push`.
#[derive(Debug, clap::Args)]
pub struct PushArgs {
    /// The server, e.g. `postgresql://postgres@127.0.0.1:5432/postgres`
    /// (`scripts/pgvector-server.sh start` prints one).
    #[arg(long, value_name = "URL")]
    pub postgres: String,
    /// Descriptor matrix, `[n, dim]` npy (float32 or float64).
    #[arg(long, value_name = "FILE.npy")]
    pub descriptors: PathBuf,
    /// One place per descriptor row, as for `ndt index build`.
    #[arg(long, value_name = "FILE.csv|FILE.json")]
    pub places: PathBuf,
    /// The places table.
    #[arg(long, default_value = "ndt_places", value_name = "NAME")]
    pub table: String,
    /// Places per COPY batch (each batch is one transaction).
    #[arg(long, default_value_t = 10_000, value_name = "N")]
    pub batch_rows: usize,
    /// Do not build the index after the load.
    #[arg(long, conflicts_with_all = ["pg_index", "hnsw_m", "hnsw_ef_construction", "ivf_lists"])]
    pub no_index: bool,
    #[command(flatten)]
    pub index: ndt_app::pg_args::PgIndexArgs,
}

/// Runs `ndt index push`.
pub fn push(args: PushArgs) -> Result<()> {
    let index = args.index.index()?;
    if !args.no_index {
        index.validate(&args.table)?;
    }
    let (descriptors, places) =
        super::index::read_descriptors_with_places(&args.descriptors, &args.places)?;
    let t = Instant::now();
    let mut db = MapDb::create(&args.postgres, &args.table, descriptors.dim())?;
    let total = places.len();
    let added = db.push(&descriptors, &places, args.batch_rows, &mut |done| {
        eprintln!("ndt index push: {done} / {total} places");
    })?;
    let built = if args.no_index {
        None
    } else {
        Some(db.build_index_with(index)?)
    };
    let in_all = db.len()?;
    eprintln!(
        "ndt index push: {added} new of {total} places -> table {} ({in_all} in all, dim {}) in \
         {:.1} s{}",
        db.table(),
        db.dim(),
        t.elapsed().as_secs_f64(),
        built.map_or_else(String::new, |index| format!(
            ", index {}",
            ndt_app::pg_args::index_label(index)
        ))
    );
    Ok(())
}
