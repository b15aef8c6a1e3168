//! The map-database index options shared by `ndt index push` and
//! `cargo xtask bench-approximate --pgvector`: which pgvector index the places table gets
//! ([`ndt_mapdb::PgIndex`]) and its build parameters.

use anyhow::{Result, bail};
use ndt_mapdb::{HNSW_EF_CONSTRUCTION, HNSW_M, PgIndex};

/// pgvector's two index kinds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum PgIndexKind {
    /// A navigable small-world graph (pgvector's `hnsw`).
    #[default]
    Hnsw,
    /// An inverted file of k-means lists (pgvector's `ivfflat`), learnt from the rows present.
    Ivfflat,
}

/// Build options of the places table's index.
#[derive(Debug, Clone, clap::Args)]
pub struct PgIndexArgs {
    /// Index kind on the descriptors.
    #[arg(long, value_enum, default_value_t = PgIndexKind::Hnsw, value_name = "KIND")]
    pub pg_index: PgIndexKind,
    /// HNSW links per node (pgvector's `m`, 2-100). Denser graphs keep recall on clustered
    /// descriptors (many revisits of one place); they take longer to build.
    #[arg(long, default_value_t = HNSW_M, value_name = "M")]
    pub hnsw_m: u32,
    /// HNSW candidate list while building (pgvector's `ef_construction`, 4-1000, at least
    /// 2 M).
    #[arg(long, default_value_t = HNSW_EF_CONSTRUCTION, value_name = "N")]
    pub hnsw_ef_construction: u32,
    /// IVFFlat lists (default: places / 1000 up to 10^6 places, sqrt(places) above).
    #[arg(long, value_name = "N")]
    pub ivf_lists: Option<u32>,
}

impl PgIndexArgs {
    /// The index these options ask for; options of the other kind are an error.
    pub fn index(&self) -> Result<PgIndex> {
        match self.pg_index {
            PgIndexKind::Hnsw => {
                if self.ivf_lists.is_some() {
                    bail!("--ivf-lists is for --pg-index ivfflat");
                }
                Ok(PgIndex::Hnsw {
                    m: self.hnsw_m,
                    ef_construction: self.hnsw_ef_construction,
                })
            }
            PgIndexKind::Ivfflat => {
                if self.hnsw_m != HNSW_M || self.hnsw_ef_construction != HNSW_EF_CONSTRUCTION {
                    bail!("--hnsw-m and --hnsw-ef-construction are for --pg-index hnsw");
                }
                if self.ivf_lists == Some(0) {
                    bail!("--ivf-lists must be at least 1");
                }
                Ok(PgIndex::IvfFlat {
                    lists: self.ivf_lists.unwrap_or(0),
                })
            }
        }
    }
}

/// A short label of `index` for reports: `HNSW m16 efc64`, `IVFFlat 1000`.
pub fn index_label(index: PgIndex) -> String {
    match index {
        PgIndex::Hnsw { m, ef_construction } => format!("HNSW m{m} efc{ef_construction}"),
        PgIndex::IvfFlat { lists } => format!("IVFFlat {lists}"),
    }
}
