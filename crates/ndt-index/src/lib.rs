//! `ndt-index`: a descriptor database (rows of f32 plus place metadata) and exact k-nearest
//! retrieval by batched matrix products, with a KD-tree backend as an option.
//!
//! - [`Descriptors`]: a `[rows, dim]` matrix of finite f32 (npy on disk, memory-mapped).
//! - [`DescriptorDb`]: descriptors plus [`PlaceMeta`] per row, saved as a directory that numpy
//!   can read (`descriptors.npy` + `places.json`), with incremental [`DescriptorDb::add`].
//! - Search ([`DescriptorDb::search`], [`ExactIndex`], [`search_exact`]): exact top-k Euclidean
//!   neighbours, ties broken by the lower index; [`Backend::Exact`] (an 8-bit integer screen
//!   with a rigorous error bound, then exact f64 distances of the survivors) or
//!   [`Backend::KdTree`] (kiddo) give results identical to [`brute_force`].
//!   [`DescriptorDb::search_near`] restricts to places within a radius in metres of a position.
//! - Approximate search for large databases ([`IvfIndex`]): an inverted file of k-means lists
//!   over the same 8-bit screen, exact distances within the `nprobe` lists it scans; saved as
//!   `approximate.ivf` beside the database and memory-mapped, refused when stale.
//! - SIMD: the screen's kernels (AVX-512, AVX2 + FMA, portable) are chosen by [`ndt_cpu::isa`]
//!   (`NDT_ISA` lowers it); every level gives the same results.
//!
//! Modules: `descriptors` and `npy` (the matrix and its file), `db` (the database), `exact`
//! (the distance, the reference scan, [`ExactIndex`]), `quant` (the 8-bit copy and its error
//! bound), `kernels` (integer dot products per level), `screen` (the search driver),
//! `kdtree` (the KD-tree backend), `ivf` (the approximate index, its k-means and its file).
//!
//! ```
//! use ndt_index::{Backend, DescriptorDb, Descriptors, PlaceMeta, Position, Timestamp};
//! let mut db = DescriptorDb::new(2);
//! let place = |file: &str, northing_m| PlaceMeta { run: "r".into(), file: file.into(),
//!     timestamp: Timestamp::UNKNOWN, position: Position::new(northing_m, 0.0) };
//! db.add(&Descriptors::from_vec(vec![0.0, 0.0, 1.0, 1.0], 2, "rows")?,
//!        vec![place("a", 0.0), place("b", 10.0)])?;
//! let q = Descriptors::from_vec(vec![0.9, 1.0], 2, "query")?;
//! let hits = db.search(&q, 1, Backend::Exact)?;
//! assert_eq!(hits[0][0].index, 1);
//! # Ok::<(), ndt_index::IndexError>(())
//! ```

// The README's example runs as a doc test, so it cannot rot.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
struct ReadmeDoctest;

mod db;
mod descriptors;
mod error;
mod exact;
mod gemm_search;
mod grow;
mod ivf;
mod kdtree;
mod kernels;
mod npy;
mod quant;
mod results;
mod screen;

pub use db::{APPROXIMATE_DEFAULT_MIN_ROWS, Backend, DescriptorDb, PlaceMeta};
pub use descriptors::Descriptors;
pub use error::IndexError;
pub use exact::{ExactIndex, brute_force, search as search_exact, squared_distance};
pub use grow::{
    GROW_CHUNK_ROWS, GrowConfig, GrowReport, deciles_10_50_90, grow_npy, nearest_other_distances,
};
pub use ivf::{IVF_FILE, IvfConfig, IvfIndex, IvfParams, IvfStage, fingerprint};
pub use kdtree::{KD_TREE_DIMS, KdTreeIndex};
/// The place types of [`PlaceMeta`], from `ndt-places`.
pub use ndt_places::{Position, Timestamp};
pub use quant::{MAX_DIM as MAX_SCREEN_DIM, MAX_NORM as MAX_SCREEN_NORM, QuantRows};
pub use results::SearchResults;

/// One search result: a database row and its squared Euclidean distance to the query
/// (computed by [`squared_distance`], f64).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Neighbour {
    /// Row index in the database.
    pub index: usize,
    /// Squared Euclidean distance, descriptor units squared.
    pub squared_distance: f64,
}

impl Neighbour {
    /// The Euclidean distance.
    pub fn distance(&self) -> f64 {
        self.squared_distance.sqrt()
    }
}
