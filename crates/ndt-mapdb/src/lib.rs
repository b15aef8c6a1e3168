//! `ndt-mapdb`: the map database on PostgreSQL + pgvector, shared by many robots: one table of
//! places (run, file, timestamp, UTM position) with their descriptors as `vector(dim)`, pushed
//! in batches by binary `COPY` (a re-push of the same places adds nothing), searched by
//! pgvector's L2 distance (`<->`), with an approximate index built after the bulk load
//! ([`PgIndex`]: HNSW by default, or IVFFlat) and an optional position prior as a SQL filter.
//!
//! Schema (created by [`MapDb::create`], versioned in `ndt_mapdb_schema`):
//!
//! ```text
//! CREATE TABLE <table> (id bigserial PRIMARY KEY, run text NOT NULL, file text NOT NULL,
//!     timestamp_us bigint NOT NULL, northing_m double precision NOT NULL,
//!     easting_m double precision NOT NULL, descriptor vector(<dim>) NOT NULL,
//!     UNIQUE (run, file, timestamp_us))
//! ```
//!
//! A place's identity is `(run, file, timestamp_us)`: pushing a place that is already there is a
//! no-op, so an interrupted push is finished by pushing again.

mod error;

use ndt_index::{Descriptors, PlaceMeta};
use ndt_places::{Position, Timestamp};
use pgvector::Vector;
use postgres::binary_copy::BinaryCopyInWriter;
use postgres::types::Type;
use postgres::{Client, NoTls};

pub use error::MapDbError;

/// The schema version this crate writes and reads.
pub const SCHEMA_VERSION: i32 = 1;

/// HNSW build parameters (pgvector's defaults).
pub const HNSW_M: u32 = 16;
/// HNSW `ef_construction` (pgvector's default).
pub const HNSW_EF_CONSTRUCTION: u32 = 64;
/// HNSW search width when none is asked for (pgvector's `hnsw.ef_search` default).
pub const DEFAULT_EF_SEARCH: u32 = 40;
/// IVFFlat lists scanned when none is asked for (at most the index's lists). pgvector's own
/// default, 1, loses neighbours that sit near a list's border; on 10^6 grown descriptors with
/// 1000 lists, 4 probes already gave recall@1 1.000 at 4.9 ms and 8 probes 7.2 ms (AMD EPYC,
/// `cargo xtask bench-approximate --pg-index ivfflat`), so 10 leaves a margin.
pub const DEFAULT_PROBES: u32 = 10;

/// The approximate index on a places table's descriptors (pgvector's two kinds, L2 distance).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PgIndex {
    /// A navigable small-world graph (`USING hnsw`): `m` links per node, `ef_construction`
    /// candidates while building. Denser graphs (m 32, ef_construction 128) keep recall on
    /// clustered descriptors (many revisits of one place) and cost build time and memory.
    Hnsw {
        /// Links per node (pgvector: 2 to 100).
        m: u32,
        /// Candidate list while building (pgvector: 4 to 1000, at least `2 m`).
        ef_construction: u32,
    },
    /// An inverted file (`USING ivfflat`): k-means lists over the rows present at build time,
    /// `probes` of them scanned per search. `lists` 0 picks pgvector's advice: rows / 1000 up
    /// to 10^6 rows, sqrt(rows) above.
    IvfFlat {
        /// Lists (0: from the row count).
        lists: u32,
    },
}

impl Default for PgIndex {
    fn default() -> Self {
        PgIndex::Hnsw {
            m: HNSW_M,
            ef_construction: HNSW_EF_CONSTRUCTION,
        }
    }
}

/// The names the approximate index of `table` may have, one per kind: `<table>_hnsw`,
/// `<table>_ivfflat` (a table has at most one of them).
fn index_names(table: &str) -> [String; 2] {
    [format!("{table}_hnsw"), format!("{table}_ivfflat")]
}

impl PgIndex {
    /// The lists an IVFFlat index over `rows` rows gets (`lists`, or pgvector's advice).
    pub fn ivf_lists_for(lists: u32, rows: u64) -> u32 {
        if lists > 0 {
            return lists;
        }
        let advised = if rows <= 1_000_000 {
            rows / 1000
        } else {
            (rows as f64).sqrt().round() as u64
        };
        u32::try_from(advised.clamp(1, 32_768)).unwrap_or(32_768)
    }

    /// Whether pgvector takes these parameters (the error names `table`); checked again by
    /// [`MapDb::build_index_with`].
    pub fn validate(&self, table: &str) -> Result<(), MapDbError> {
        let bad = |message: String| MapDbError::Invalid {
            table: table.to_string(),
            message,
        };
        match *self {
            PgIndex::Hnsw { m, ef_construction } => {
                if !(2..=100).contains(&m) {
                    return Err(bad(format!("HNSW m = {m} (pgvector takes 2 to 100)")));
                }
                if !(4..=1000).contains(&ef_construction) || ef_construction < 2 * m {
                    return Err(bad(format!(
                        "HNSW ef_construction = {ef_construction} (pgvector takes 4 to 1000, \
                         and at least 2 m = {})",
                        2 * m
                    )));
                }
            }
            PgIndex::IvfFlat { lists } => {
                if lists > 32_768 {
                    return Err(bad(format!(
                        "IVFFlat lists = {lists} (pgvector takes 1 to 32768)"
                    )));
                }
            }
        }
        Ok(())
    }

    /// Reads an index back from PostgreSQL's `pg_indexes.indexdef` (`... USING hnsw
    /// (descriptor vector_l2_ops) WITH (m='16', ef_construction='64')`); `None` for any other.
    fn from_indexdef(def: &str) -> Option<Self> {
        let option = |key: &str| -> Option<u32> {
            let at = def.find(&format!("{key}='"))? + key.len() + 2;
            def[at..].split('\'').next()?.parse().ok()
        };
        if def.contains("USING hnsw") {
            Some(PgIndex::Hnsw {
                m: option("m").unwrap_or(HNSW_M),
                ef_construction: option("ef_construction").unwrap_or(HNSW_EF_CONSTRUCTION),
            })
        } else if def.contains("USING ivfflat") {
            Some(PgIndex::IvfFlat {
                lists: option("lists").unwrap_or(100),
            })
        } else {
            None
        }
    }
}

/// How widely [`MapDb::search`] looks through the table's index (ignored without one).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SearchWidth {
    /// HNSW candidate list (`hnsw.ef_search`; default [`DEFAULT_EF_SEARCH`], at least `k`).
    pub ef_search: Option<u32>,
    /// IVFFlat lists scanned (`ivfflat.probes`, 1 to 32768; default [`DEFAULT_PROBES`]).
    pub probes: Option<u32>,
}

impl SearchWidth {
    /// An HNSW width.
    pub fn ef_search(ef_search: u32) -> Self {
        SearchWidth {
            ef_search: Some(ef_search),
            probes: None,
        }
    }

    /// An IVFFlat width.
    pub fn probes(probes: u32) -> Self {
        SearchWidth {
            ef_search: None,
            probes: Some(probes),
        }
    }
}

/// One place found by [`MapDb::search`].
#[derive(Debug, Clone, PartialEq)]
pub struct MapMatch {
    /// The place's row id in the table.
    pub id: i64,
    /// The place.
    pub place: PlaceMeta,
    /// L2 distance between the descriptors (pgvector's `<->`, computed in f32 by the server).
    pub distance: f64,
}

/// A connection to the map database, on one places table.
pub struct MapDb {
    client: Client,
    table: String,
    dim: usize,
}

impl std::fmt::Debug for MapDb {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MapDb")
            .field("table", &self.table)
            .field("dim", &self.dim)
            .finish()
    }
}

/// The URL with any password removed, for messages.
fn redact(url: &str) -> String {
    match (url.find("://"), url.rfind('@')) {
        (Some(s), Some(at)) if at > s => {
            let creds = &url[s + 3..at];
            let user = creds.split(':').next().unwrap_or("");
            format!("{}{user}{}", &url[..s + 3], &url[at..])
        }
        _ => url.to_string(),
    }
}

/// The error of a failed statement on `table` while doing `what`.
fn sql_error(table: &str, what: &str) -> impl FnOnce(postgres::Error) -> MapDbError + use<> {
    let (table, what) = (table.to_string(), what.to_string());
    move |source| MapDbError::Sql {
        table,
        what,
        source,
    }
}

fn check_table_name(table: &str) -> Result<(), MapDbError> {
    let ok = !table.is_empty()
        && table.len() <= 63
        && table.starts_with(|c: char| c.is_ascii_lowercase() || c == '_')
        && table
            .chars()
            .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_');
    if ok {
        Ok(())
    } else {
        Err(MapDbError::Invalid {
            table: table.to_string(),
            message: "a table name is 1-63 characters of a-z, 0-9 and _, not starting with a digit"
                .into(),
        })
    }
}

impl MapDb {
    fn sql(&self, what: &str) -> impl FnOnce(postgres::Error) -> MapDbError + use<> {
        sql_error(&self.table, what)
    }

    fn connect_client(url: &str) -> Result<Client, MapDbError> {
        Client::connect(url, NoTls).map_err(|source| MapDbError::Connect {
            target: redact(url),
            source,
        })
    }

    /// Connects and creates (if missing) the extension, the schema table and the places table
    /// for `dim`-dimensional descriptors. An existing table of another dimension or schema
    /// version is an error naming it.
    pub fn create(url: &str, table: &str, dim: usize) -> Result<Self, MapDbError> {
        check_table_name(table)?;
        if dim == 0 || dim > 16_000 {
            return Err(MapDbError::Invalid {
                table: table.into(),
                message: format!("descriptor dimension {dim} (pgvector stores 1 to 16000)"),
            });
        }
        let mut db = MapDb {
            client: Self::connect_client(url)?,
            table: table.to_string(),
            dim,
        };
        db.client
            .batch_execute("CREATE EXTENSION IF NOT EXISTS vector")
            .map_err(|source| {
                // PostgreSQL 16 says `extension "vector" is not available` (feature not
                // supported, the control file missing); older servers, undefined file.
                let missing = source.as_db_error().is_some_and(|db| {
                    db.message().contains("\"vector\"")
                        && (*db.code() == postgres::error::SqlState::FEATURE_NOT_SUPPORTED
                            || *db.code() == postgres::error::SqlState::UNDEFINED_FILE)
                });
                if missing {
                    MapDbError::NoExtension {
                        table: table.to_string(),
                    }
                } else {
                    MapDbError::Sql {
                        table: table.to_string(),
                        what: "CREATE EXTENSION vector".into(),
                        source,
                    }
                }
            })?;
        let ddl = format!(
            "CREATE TABLE IF NOT EXISTS ndt_mapdb_schema (table_name text PRIMARY KEY, \
                 version integer NOT NULL, dim integer NOT NULL);
             CREATE TABLE IF NOT EXISTS {table} (id bigserial PRIMARY KEY, run text NOT NULL, \
                 file text NOT NULL, timestamp_us bigint NOT NULL, \
                 northing_m double precision NOT NULL, easting_m double precision NOT NULL, \
                 descriptor vector({dim}) NOT NULL, UNIQUE (run, file, timestamp_us));
             INSERT INTO ndt_mapdb_schema VALUES ('{table}', {SCHEMA_VERSION}, {dim}) \
                 ON CONFLICT (table_name) DO NOTHING;"
        );
        db.client
            .batch_execute(&ddl)
            .map_err(db.sql("creating the schema"))?;
        db.check_schema()?;
        Ok(db)
    }

    /// Connects to an existing places table (made by [`MapDb::create`]).
    pub fn open(url: &str, table: &str) -> Result<Self, MapDbError> {
        check_table_name(table)?;
        let mut client = Self::connect_client(url)?;
        let row = client
            .query_opt(
                "SELECT version, dim FROM ndt_mapdb_schema WHERE table_name = $1",
                &[&table],
            )
            .map_err(|source| {
                if source.code() == Some(&postgres::error::SqlState::UNDEFINED_TABLE) {
                    return MapDbError::Schema {
                        table: table.to_string(),
                        message: "no map database here (no ndt_mapdb_schema table); create it \
                                  with `ndt index push`"
                            .into(),
                    };
                }
                MapDbError::Sql {
                    table: table.to_string(),
                    what: "reading the schema".into(),
                    source,
                }
            })?;
        let Some(row) = row else {
            return Err(MapDbError::Schema {
                table: table.to_string(),
                message: "no such map table; create it with `ndt index push`".into(),
            });
        };
        let (version, dim): (i32, i32) = (row.get(0), row.get(1));
        let mut db = MapDb {
            client,
            table: table.to_string(),
            dim: usize::try_from(dim).unwrap_or(0),
        };
        if version != SCHEMA_VERSION {
            return Err(MapDbError::Schema {
                table: db.table,
                message: format!(
                    "schema version {version}, this build reads version {SCHEMA_VERSION}"
                ),
            });
        }
        db.check_schema()?;
        Ok(db)
    }

    /// The recorded version and dimension must be this crate's and `self.dim`.
    fn check_schema(&mut self) -> Result<(), MapDbError> {
        let row = self
            .client
            .query_one(
                "SELECT version, dim FROM ndt_mapdb_schema WHERE table_name = $1",
                &[&self.table],
            )
            .map_err(self.sql("reading the schema"))?;
        let (version, dim): (i32, i32) = (row.get(0), row.get(1));
        if version != SCHEMA_VERSION || usize::try_from(dim).ok() != Some(self.dim) {
            return Err(MapDbError::Schema {
                table: self.table.clone(),
                message: format!(
                    "holds schema version {version} of dimension {dim}; asked for version \
                     {SCHEMA_VERSION} of dimension {}",
                    self.dim
                ),
            });
        }
        Ok(())
    }

    /// The places table.
    pub fn table(&self) -> &str {
        &self.table
    }

    /// The descriptor dimension.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Places in the table.
    pub fn len(&mut self) -> Result<u64, MapDbError> {
        let q = format!("SELECT count(*) FROM {}", self.table);
        let row = self
            .client
            .query_one(&q, &[])
            .map_err(self.sql("counting"))?;
        Ok(u64::try_from(row.get::<_, i64>(0)).unwrap_or(0))
    }

    /// Bytes on disk of the places table (with its TOAST and unique index) and of its
    /// approximate index (0 without one): PostgreSQL's `pg_total_relation_size` /
    /// `pg_relation_size`.
    pub fn disk_bytes(&mut self) -> Result<(u64, u64), MapDbError> {
        let [hnsw, ivf] = index_names(&self.table);
        let row = self
            .client
            .query_one(
                "SELECT pg_total_relation_size($1::text::regclass)::bigint, \
                 (COALESCE(pg_relation_size(to_regclass($2::text)), 0) \
                  + COALESCE(pg_relation_size(to_regclass($3::text)), 0))::bigint",
                &[&self.table, &hnsw, &ivf],
            )
            .map_err(self.sql("measuring the table"))?;
        let (total, index): (i64, i64) = (row.get(0), row.get(1));
        Ok(((total - index).max(0) as u64, index.max(0) as u64))
    }

    /// Whether the table holds no place.
    pub fn is_empty(&mut self) -> Result<bool, MapDbError> {
        Ok(self.len()? == 0)
    }

    /// Pushes `places` (row order of `descriptors`) in batches of `batch_rows`: each batch is
    /// copied (binary `COPY`) into a temporary staging table and inserted in one transaction,
    /// skipping places already present. Returns how many places were new.
    pub fn push(
        &mut self,
        descriptors: &Descriptors,
        places: &[PlaceMeta],
        batch_rows: usize,
        progress: &mut dyn FnMut(usize),
    ) -> Result<u64, MapDbError> {
        if descriptors.rows() != places.len() {
            return Err(MapDbError::Invalid {
                table: self.table.clone(),
                message: format!(
                    "{} descriptors for {} places",
                    descriptors.rows(),
                    places.len()
                ),
            });
        }
        if descriptors.dim() != self.dim && !descriptors.is_empty() {
            return Err(MapDbError::Invalid {
                table: self.table.clone(),
                message: format!(
                    "descriptors of dimension {}, the table holds vector({})",
                    descriptors.dim(),
                    self.dim
                ),
            });
        }
        let batch_rows = batch_rows.max(1);
        let vector_type = self.vector_type()?;
        let mut added = 0u64;
        for start in (0..places.len()).step_by(batch_rows) {
            let end = (start + batch_rows).min(places.len());
            added += self.push_batch(descriptors, places, start..end, &vector_type)?;
            progress(end);
        }
        Ok(added)
    }

    fn vector_type(&mut self) -> Result<Type, MapDbError> {
        let stmt = self
            .client
            .prepare("SELECT $1::vector")
            .map_err(self.sql("looking up the vector type"))?;
        Ok(stmt.params()[0].clone())
    }

    fn push_batch(
        &mut self,
        descriptors: &Descriptors,
        places: &[PlaceMeta],
        rows: std::ops::Range<usize>,
        vector_type: &Type,
    ) -> Result<u64, MapDbError> {
        let table = self.table.clone();
        let dim = self.dim;
        let sql = |what: &str| sql_error(&table, what);
        let mut tx = self.client.transaction().map_err(sql("starting a push"))?;
        tx.batch_execute(&format!(
            "CREATE TEMPORARY TABLE ndt_mapdb_stage (run text, file text, timestamp_us bigint, \
                 northing_m double precision, easting_m double precision, \
                 descriptor vector({dim})) ON COMMIT DROP"
        ))
        .map_err(sql("creating the staging table"))?;
        {
            let sink = tx
                .copy_in(
                    "COPY ndt_mapdb_stage (run, file, timestamp_us, northing_m, easting_m, \
                     descriptor) FROM STDIN (FORMAT BINARY)",
                )
                .map_err(sql("COPY"))?;
            let types = [
                Type::TEXT,
                Type::TEXT,
                Type::INT8,
                Type::FLOAT8,
                Type::FLOAT8,
                vector_type.clone(),
            ];
            let mut writer = BinaryCopyInWriter::new(sink, &types);
            for i in rows {
                let p = &places[i];
                let v = Vector::from(descriptors.row(i).to_vec());
                writer
                    .write(&[
                        &p.run,
                        &p.file,
                        &p.timestamp.as_micros(),
                        &p.position.northing_m,
                        &p.position.easting_m,
                        &v,
                    ])
                    .map_err(sql("COPY"))?;
            }
            writer.finish().map_err(sql("COPY"))?;
        }
        let added = tx
            .execute(
                &format!(
                    "INSERT INTO {table} (run, file, timestamp_us, northing_m, easting_m, \
                     descriptor) SELECT run, file, timestamp_us, northing_m, easting_m, \
                     descriptor FROM ndt_mapdb_stage ON CONFLICT (run, file, timestamp_us) \
                     DO NOTHING"
                ),
                &[],
            )
            .map_err(sql("inserting the batch"))?;
        tx.commit().map_err(sql("committing the batch"))?;
        Ok(added)
    }

    /// The table's approximate index, as the server has it now (`None` without one).
    pub fn read_index(&mut self) -> Result<Option<PgIndex>, MapDbError> {
        let names = index_names(&self.table);
        let rows = self
            .client
            .query(
                "SELECT indexdef FROM pg_indexes WHERE schemaname = current_schema() \
                 AND tablename = $1 AND indexname = ANY($2) ORDER BY indexname",
                &[&self.table, &names.as_slice()],
            )
            .map_err(self.sql("reading the index"))?;
        Ok(rows
            .iter()
            .find_map(|r| PgIndex::from_indexdef(&r.get::<_, String>(0))))
    }

    /// Builds pgvector's default index (HNSW, m 16, ef_construction 64) after a bulk load;
    /// see [`MapDb::build_index_with`].
    pub fn build_index(&mut self) -> Result<(), MapDbError> {
        self.build_index_with(PgIndex::default()).map(|_| ())
    }

    /// Builds `index` on the descriptors: nothing when the table already has exactly that
    /// index; otherwise the table's other index (another kind or other parameters) is
    /// dropped and `index` built. An IVFFlat index learns its lists from the rows present, so
    /// build it after the bulk load. Returns the index the table has now (IVFFlat lists 0
    /// resolved to the count used).
    pub fn build_index_with(&mut self, index: PgIndex) -> Result<PgIndex, MapDbError> {
        index.validate(&self.table)?;
        let rows = self.len()?;
        let index = match index {
            PgIndex::IvfFlat { lists } => PgIndex::IvfFlat {
                lists: PgIndex::ivf_lists_for(lists, rows),
            },
            hnsw => hnsw,
        };
        if self.read_index()? == Some(index) {
            return Ok(index);
        }
        // pgvector builds much faster while what it builds fits in `maintenance_work_mem`
        // (it warns and slows down once it does not): give this transaction the table's
        // vectors plus the graph's links with some headroom, between the server's 64 MB
        // default and 8 GB.
        let links = match index {
            PgIndex::Hnsw { m, .. } => u64::from(m) * 2 * 8,
            PgIndex::IvfFlat { .. } => 0,
        };
        let per_row = (self.dim as u64) * 4 + links + 96;
        let mb = (rows * per_row * 5 / 4 / (1 << 20)).clamp(64, 8192);
        let t = &self.table;
        let [hnsw_name, ivf_name] = index_names(t);
        let create = match index {
            PgIndex::Hnsw { m, ef_construction } => format!(
                "CREATE INDEX {hnsw_name} ON {t} USING hnsw (descriptor vector_l2_ops) \
                 WITH (m = {m}, ef_construction = {ef_construction})"
            ),
            PgIndex::IvfFlat { lists } => format!(
                "CREATE INDEX {ivf_name} ON {t} USING ivfflat (descriptor vector_l2_ops) \
                 WITH (lists = {lists})"
            ),
        };
        let q = format!(
            "SET LOCAL maintenance_work_mem = '{mb}MB'; \
             DROP INDEX IF EXISTS {hnsw_name}; DROP INDEX IF EXISTS {ivf_name}; {create}"
        );
        let what = match index {
            PgIndex::Hnsw { .. } => "building the HNSW index",
            PgIndex::IvfFlat { .. } => "building the IVFFlat index",
        };
        let mut tx = self
            .client
            .transaction()
            .map_err(sql_error(&self.table, "starting the index build"))?;
        tx.batch_execute(&q).map_err(sql_error(&self.table, what))?;
        tx.commit()
            .map_err(sql_error(&self.table, "committing the index"))?;
        Ok(index)
    }

    /// The `k` places nearest to `query` by L2 distance, nearest first (ties among them by id),
    /// among all places or those within `prior.1` metres of `prior.0`: through the table's
    /// index when it has one (approximate, as wide as `width` says), by a sequential scan
    /// (exact) without.
    pub fn search(
        &mut self,
        query: &[f32],
        k: usize,
        prior: Option<(Position, f64)>,
        width: SearchWidth,
    ) -> Result<Vec<MapMatch>, MapDbError> {
        if query.len() != self.dim {
            return Err(MapDbError::Invalid {
                table: self.table.clone(),
                message: format!(
                    "query of dimension {}, the table holds vector({})",
                    query.len(),
                    self.dim
                ),
            });
        }
        if k == 0 || k > 10_000 {
            return Err(MapDbError::Invalid {
                table: self.table.clone(),
                message: format!("k = {k}: ask for 1 to 10000 places"),
            });
        }
        let ef = width
            .ef_search
            .unwrap_or(DEFAULT_EF_SEARCH)
            .max(u32::try_from(k).unwrap_or(u32::MAX))
            .min(1000);
        // pgvector scans at most the index's lists, whatever `probes` says.
        let probes = width.probes.unwrap_or(DEFAULT_PROBES).clamp(1, 32_768);
        let v = Vector::from(query.to_vec());
        let limit = i64::try_from(k).unwrap_or(i64::MAX);
        let table = self.table.clone();
        let sql = |what: &str| sql_error(&table, what);
        let mut tx = self
            .client
            .transaction()
            .map_err(sql("starting a search"))?;
        tx.batch_execute(&format!(
            "SET LOCAL hnsw.ef_search = {ef}; SET LOCAL ivfflat.probes = {probes}"
        ))
        .map_err(sql("setting the search width"))?;
        let (query_sql, prior) = Self::search_sql(&table, prior);
        let rows = match prior {
            None => tx.query(&query_sql, &[&v, &limit]),
            Some((at, radius_m)) => tx.query(
                &query_sql,
                &[&v, &limit, &at.northing_m, &at.easting_m, &radius_m],
            ),
        }
        .map_err(sql("searching"))?;
        tx.commit().map_err(sql("ending a search"))?;
        Ok(rows
            .iter()
            .map(|r| MapMatch {
                id: r.get(6),
                place: PlaceMeta {
                    run: r.get(0),
                    file: r.get(1),
                    timestamp: Timestamp::from_micros(r.get(2)),
                    position: Position::new(r.get(3), r.get(4)),
                },
                distance: r.get(5),
            })
            .collect())
    }

    /// The search statement of `table`. The inner query orders by the distance alone, the form
    /// pgvector's indexes serve (an `ORDER BY` with a second key, such as the id, is not
    /// served by it and becomes a sequential scan and sort); the outer query orders the k rows
    /// found by (distance, id), so ties among them come out in a fixed order.
    fn search_sql(
        table: &str,
        prior: Option<(Position, f64)>,
    ) -> (String, Option<(Position, f64)>) {
        let filter = if prior.is_some() {
            "WHERE (northing_m - $3::float8) ^ 2 + (easting_m - $4::float8) ^ 2 <= $5::float8 ^ 2"
        } else {
            ""
        };
        (
            format!(
                "SELECT run, file, timestamp_us, northing_m, easting_m, d, id FROM (\
                 SELECT run, file, timestamp_us, northing_m, easting_m, \
                 (descriptor <-> $1)::double precision AS d, id FROM {table} {filter} \
                 ORDER BY descriptor <-> $1 LIMIT $2) AS nearest ORDER BY d, id"
            ),
            prior,
        )
    }

    /// PostgreSQL's plan of [`MapDb::search`] without a prior (`EXPLAIN`, one line per plan
    /// node), e.g. to check that the index serves it (`Index Scan using TABLE_hnsw`).
    pub fn search_plan(&mut self, query: &[f32], k: usize) -> Result<String, MapDbError> {
        let (sql, _) = Self::search_sql(&self.table, None);
        let v = Vector::from(query.to_vec());
        let limit = i64::try_from(k).unwrap_or(i64::MAX);
        let rows = self
            .client
            .query(&format!("EXPLAIN {sql}"), &[&v, &limit])
            .map_err(self.sql("explaining the search"))?;
        Ok(rows
            .iter()
            .map(|r| r.get::<_, String>(0))
            .collect::<Vec<_>>()
            .join("\n"))
    }

    /// Removes the places table and its schema row (tests, re-creation).
    pub fn drop_table(mut self) -> Result<(), MapDbError> {
        let q = format!(
            "DROP TABLE IF EXISTS {t}; DELETE FROM ndt_mapdb_schema WHERE table_name = '{t}';",
            t = self.table
        );
        self.client
            .batch_execute(&q)
            .map_err(self.sql("dropping the table"))
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn urls_lose_their_password_in_messages() {
        assert_eq!(
            super::redact("postgresql://robot:s3cret@db.example:5432/map"),
            "postgresql://robot@db.example:5432/map"
        );
        assert_eq!(
            super::redact("postgresql://postgres@127.0.0.1:5/postgres"),
            "postgresql://postgres@127.0.0.1:5/postgres"
        );
    }

    #[test]
    fn indexes_read_back_from_their_definitions() {
        use super::PgIndex;
        let hnsw = "CREATE INDEX t_hnsw ON public.t USING hnsw (descriptor vector_l2_ops) \
                    WITH (m='32', ef_construction='128')";
        assert_eq!(
            PgIndex::from_indexdef(hnsw),
            Some(PgIndex::Hnsw {
                m: 32,
                ef_construction: 128
            })
        );
        // Options left out are pgvector's defaults.
        let bare = "CREATE INDEX t_hnsw ON public.t USING hnsw (descriptor vector_l2_ops)";
        assert_eq!(PgIndex::from_indexdef(bare), Some(PgIndex::default()));
        let ivf = "CREATE INDEX t_ivfflat ON public.t USING ivfflat (descriptor vector_l2_ops) \
                   WITH (lists='1000')";
        assert_eq!(
            PgIndex::from_indexdef(ivf),
            Some(PgIndex::IvfFlat { lists: 1000 })
        );
        let btree = "CREATE UNIQUE INDEX t_pkey ON public.t USING btree (id)";
        assert_eq!(PgIndex::from_indexdef(btree), None);
    }

    #[test]
    fn table_names_are_plain_identifiers() {
        assert!(super::check_table_name("ndt_places").is_ok());
        for bad in ["", "1x", "Places", "a;drop table x", "a-b"] {
            assert!(super::check_table_name(bad).is_err(), "{bad}");
        }
    }
}
