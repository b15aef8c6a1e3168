//! [`DescriptorDb`]: descriptors with place metadata, its on-disk format and its searches.
//!
//! On disk a database is a directory:
//! - `descriptors.npy`: `<f4` `[n, dim]` C order (`np.load` reads it; memory-mapped on load);
//! - `places.json`: `{"format": "ndt-descriptor-db", "version": 1, "dim": dim, "places": [
//!   {"run", "file", "timestamp", "northing_m", "easting_m"}, ...]}`, row `i` describing
//!   descriptor row `i`.
//!
//! Each file is written atomically (temp file + rename), the matrix first; loading checks that
//! both agree on the row count and dimension, so an interrupted save is an error, never a
//! silent mismatch.
//!
//! In memory a database also keeps the screening copy of its rows ([`QuantRows`]: 8-bit codes,
//! row norms, error-bound terms), built on the first exact search (so loading a memory-mapped
//! matrix reads nothing until it is searched) and extended by every later `add`, so no search
//! after the first recomputes them. The copy is not saved: it is a pure function of the matrix.
//!
//! A database may also hold an approximate index ([`IvfIndex`], built by
//! [`DescriptorDb::build_approximate`]), saved as `approximate.ivf` beside the matrix and opened
//! (memory-mapped, checked against the matrix's fingerprint) by `load`. Adding rows drops it, and
//! the next `save` removes the stale file, so an approximate search never runs on an index that
//! does not match the rows. [`DescriptorDb::default_backend`] picks it for databases of at least
//! [`APPROXIMATE_DEFAULT_MIN_ROWS`] rows; below that the exact search stays the default.

use std::path::Path;
use std::sync::OnceLock;

use rayon::prelude::*;

use ndt_places::{Position, Timestamp};

use crate::exact::{self, finish, squared_distance};
use crate::gemm_search::RowNorms;
use crate::quant::QuantRows;
use crate::{
    Descriptors, IndexError, IvfConfig, IvfIndex, IvfParams, IvfStage, KdTreeIndex, Neighbour,
};

/// The size from which [`DescriptorDb::default_backend`] uses the approximate index when the
/// database has one: at 10^6 rows an exact single query takes about 12 ms on a 2-core AVX2
/// machine against 0.3-0.6 ms approximate (issue #17's table, `cargo xtask bench-approximate`);
/// below it the exact search answers in about a millisecond and stays the default.
pub const APPROXIMATE_DEFAULT_MIN_ROWS: usize = 1_000_000;

/// Where a descriptor comes from. Serialized flat, as `places.json` always held it:
/// `{"run", "file", "timestamp", "northing_m", "easting_m"}`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(from = "PlaceMetaRepr", into = "PlaceMetaRepr")]
pub struct PlaceMeta {
    /// Run (folder) name.
    pub run: String,
    /// Submap path relative to the benchmark root.
    pub file: String,
    /// Timestamp of the submap (as the Oxford file names); [`Timestamp::UNKNOWN`] (0) when
    /// unknown.
    pub timestamp: Timestamp,
    /// UTM position.
    pub position: Position,
}

/// The stable serde form of [`PlaceMeta`].
#[derive(serde::Serialize, serde::Deserialize)]
struct PlaceMetaRepr {
    run: String,
    file: String,
    timestamp: Timestamp,
    northing_m: f64,
    easting_m: f64,
}

impl From<PlaceMetaRepr> for PlaceMeta {
    fn from(r: PlaceMetaRepr) -> Self {
        PlaceMeta {
            run: r.run,
            file: r.file,
            timestamp: r.timestamp,
            position: Position::new(r.northing_m, r.easting_m),
        }
    }
}

impl From<PlaceMeta> for PlaceMetaRepr {
    fn from(p: PlaceMeta) -> Self {
        PlaceMetaRepr {
            run: p.run,
            file: p.file,
            timestamp: p.timestamp,
            northing_m: p.position.northing_m,
            easting_m: p.position.easting_m,
        }
    }
}

/// The search backend. Both return identical results (exact top k, ties by lower index).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Backend {
    /// Batched matrix products plus partial selection (the default; fastest at 256-d).
    #[default]
    Exact,
    /// kiddo KD-tree (dimensions in [`crate::KD_TREE_DIMS`] only).
    KdTree,
    /// The database's approximate index ([`IvfIndex`]): exact distances, but only among the
    /// `nprobe` lists each query probes (an error when the database has none).
    Approximate(IvfParams),
}

#[derive(serde::Serialize, serde::Deserialize)]
struct PlacesFile {
    format: String,
    version: u32,
    dim: usize,
    places: Vec<PlaceMeta>,
}

const FORMAT: &str = "ndt-descriptor-db";

/// Descriptors (`[n, dim]`) and one [`PlaceMeta`] per row.
#[derive(Debug)]
pub struct DescriptorDb {
    descriptors: Descriptors,
    places: Vec<PlaceMeta>,
    /// The screening copy, built on first use.
    quant: OnceLock<QuantRows>,
    /// The rows' norms of the portable level's search, built on first use.
    norms: OnceLock<RowNorms>,
    kd_tree: OnceLock<Result<KdTreeIndex, String>>,
    /// The approximate index: none, ready, or why the saved one could not be used.
    approximate: Option<Result<IvfIndex, String>>,
}

fn check_query(q: &Descriptors, dim: usize) -> Result<(), IndexError> {
    if q.dim() != dim && !q.is_empty() {
        return Err(IndexError::DimensionMismatch {
            context: "query vs database".into(),
            expected: dim,
            found: q.dim(),
        });
    }
    Ok(())
}

impl DescriptorDb {
    /// An empty database of `dim`-dimensional descriptors.
    pub fn new(dim: usize) -> Self {
        DescriptorDb {
            descriptors: Descriptors::empty(dim),
            places: Vec::new(),
            quant: OnceLock::new(),
            norms: OnceLock::new(),
            kd_tree: OnceLock::new(),
            approximate: None,
        }
    }

    /// A database from descriptors and their places (one per row).
    pub fn from_parts(
        descriptors: Descriptors,
        places: Vec<PlaceMeta>,
    ) -> Result<Self, IndexError> {
        descriptors.expect_rows(places.len(), "descriptors vs places")?;
        Ok(DescriptorDb {
            descriptors,
            places,
            quant: OnceLock::new(),
            norms: OnceLock::new(),
            kd_tree: OnceLock::new(),
            approximate: None,
        })
    }

    /// Appends rows and their places (one per row).
    pub fn add(&mut self, rows: &Descriptors, places: Vec<PlaceMeta>) -> Result<(), IndexError> {
        rows.expect_rows(places.len(), "added descriptors vs places")?;
        if rows.is_empty() {
            return Ok(());
        }
        if self.descriptors.is_empty()
            && self.descriptors.dim() != rows.dim()
            && self.places.is_empty()
        {
            self.descriptors = Descriptors::empty(rows.dim());
            self.quant = OnceLock::new();
            self.norms = OnceLock::new();
        }
        if rows.dim() != self.dim() {
            return Err(IndexError::DimensionMismatch {
                context: "added descriptors vs database".into(),
                expected: self.dim(),
                found: rows.dim(),
            });
        }
        self.descriptors
            .extend(rows.as_slice(), "added descriptors")?;
        self.places.extend(places);
        if let Some(q) = self.quant.get_mut() {
            q.extend(self.descriptors.as_slice());
        }
        let dim = self.dim();
        if let Some(n) = self.norms.get_mut() {
            n.extend(self.descriptors.as_slice(), dim);
        }
        self.kd_tree = OnceLock::new();
        self.approximate = None;
        Ok(())
    }

    /// Builds the approximate index of the rows (kept in memory; [`DescriptorDb::save`] writes
    /// it), reporting progress through `progress`.
    pub fn build_approximate(
        &mut self,
        config: &IvfConfig,
        progress: &mut dyn FnMut(IvfStage),
    ) -> Result<&IvfIndex, IndexError> {
        let index = IvfIndex::build(&self.descriptors, config, progress)?;
        Ok(self
            .approximate
            .insert(Ok(index))
            .as_ref()
            .expect("just built"))
    }

    /// The approximate index, when the database has a usable one.
    pub fn approximate(&self) -> Option<&IvfIndex> {
        self.approximate.as_ref().and_then(|a| a.as_ref().ok())
    }

    /// The approximate index, or [`IndexError::NoApproximateIndex`] saying why there is none
    /// (not built, or the saved one damaged or stale).
    pub fn require_approximate(&self) -> Result<&IvfIndex, IndexError> {
        match &self.approximate {
            Some(Ok(index)) => Ok(index),
            Some(Err(why)) => Err(IndexError::NoApproximateIndex(why.clone())),
            None => Err(IndexError::NoApproximateIndex(
                "the database has no approximate index: build one (ndt index build \
                 --approximate)"
                    .into(),
            )),
        }
    }

    /// Why the saved approximate index could not be used (damaged or stale), if it could not.
    pub fn approximate_error(&self) -> Option<&str> {
        self.approximate
            .as_ref()
            .and_then(|a| a.as_ref().err())
            .map(String::as_str)
    }

    /// The backend a search should use when the caller does not choose: the approximate
    /// index (default parameters) when there is one and the database has at least
    /// [`APPROXIMATE_DEFAULT_MIN_ROWS`] rows, else the exact search.
    pub fn default_backend(&self) -> Backend {
        match self.approximate() {
            Some(_) if self.len() >= APPROXIMATE_DEFAULT_MIN_ROWS => {
                Backend::Approximate(IvfParams::default())
            }
            _ => Backend::Exact,
        }
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.places.len()
    }

    /// Whether the database is empty.
    pub fn is_empty(&self) -> bool {
        self.places.is_empty()
    }

    /// Descriptor dimension.
    pub fn dim(&self) -> usize {
        self.descriptors.dim()
    }

    /// The descriptors.
    pub fn descriptors(&self) -> &Descriptors {
        &self.descriptors
    }

    /// The screening copy of the rows (norms, 8-bit codes), built on first use and kept up to
    /// date by every change.
    pub fn quantised(&self) -> &QuantRows {
        self.quant
            .get_or_init(|| QuantRows::build(self.descriptors.as_slice(), self.dim()))
    }

    /// The places, one per row.
    pub fn places(&self) -> &[PlaceMeta] {
        &self.places
    }

    /// Saves to directory `dir` (created if needed): `descriptors.npy` then `places.json`,
    /// each atomically, then the approximate index (`approximate.ivf`) when the database holds
    /// one; otherwise an `approximate.ivf` left in `dir` (now stale) is removed.
    pub fn save(&self, dir: &Path) -> Result<(), IndexError> {
        let ivf = dir.join(crate::IVF_FILE);
        if self.approximate().is_none() && ivf.exists() {
            std::fs::remove_file(&ivf).map_err(|source| IndexError::Io {
                path: ivf.clone(),
                source,
            })?;
        }
        self.descriptors.write_npy(&dir.join("descriptors.npy"))?;
        let file = PlacesFile {
            format: FORMAT.into(),
            version: 1,
            dim: self.dim(),
            places: self.places.clone(),
        };
        let json = serde_json::to_vec_pretty(&file).map_err(|e| IndexError::Format {
            path: dir.join("places.json"),
            message: e.to_string(),
        })?;
        ndt_fs::write(&dir.join("places.json"), &json)?;
        if let Some(index) = self.approximate() {
            index.save(&ivf)?;
        }
        Ok(())
    }

    /// Loads a database saved by [`DescriptorDb::save`]; the matrix is memory-mapped.
    pub fn load(dir: &Path) -> Result<Self, IndexError> {
        let npy = dir.join("descriptors.npy");
        let json_path = dir.join("places.json");
        let descriptors = Descriptors::read_npy(&npy)?;
        let bytes = std::fs::read(&json_path).map_err(|source| IndexError::Io {
            path: json_path.clone(),
            source,
        })?;
        let file: PlacesFile = serde_json::from_slice(&bytes).map_err(|e| IndexError::Format {
            path: json_path.clone(),
            message: e.to_string(),
        })?;
        if file.format != FORMAT || file.version != 1 {
            return Err(IndexError::Format {
                path: json_path,
                message: format!(
                    "format {:?} version {}, expected {FORMAT:?} version 1",
                    file.format, file.version
                ),
            });
        }
        if file.dim != descriptors.dim() && !descriptors.is_empty() {
            return Err(IndexError::DimensionMismatch {
                context: format!("{} vs {}", npy.display(), json_path.display()),
                expected: file.dim,
                found: descriptors.dim(),
            });
        }
        descriptors.expect_rows(
            file.places.len(),
            &format!("{} vs {}", npy.display(), json_path.display()),
        )?;
        let descriptors = if descriptors.is_empty() {
            Descriptors::empty(file.dim)
        } else {
            descriptors
        };
        let ivf = dir.join(crate::IVF_FILE);
        let approximate = ivf
            .exists()
            .then(|| IvfIndex::open(&ivf, &descriptors).map_err(|e| e.to_string()));
        Ok(DescriptorDb {
            descriptors,
            places: file.places,
            quant: OnceLock::new(),
            norms: OnceLock::new(),
            kd_tree: OnceLock::new(),
            approximate,
        })
    }

    /// The `k` nearest rows of every query row (`queries`: `[m, dim]`), each list sorted by
    /// (distance, index) and `min(k, len)` long. The exact backend screens with the kept copy;
    /// a single query row is split across the cores.
    pub fn search(
        &self,
        queries: &Descriptors,
        k: usize,
        backend: Backend,
    ) -> Result<Vec<Vec<Neighbour>>, IndexError> {
        check_query(queries, self.dim())?;
        let db = self.descriptors.as_slice();
        match backend {
            Backend::Exact => Ok(exact::search_with(
                || self.quantised(),
                || {
                    self.norms
                        .get_or_init(|| RowNorms::build(db, self.dim().max(1)))
                },
                db,
                self.dim(),
                queries.as_slice(),
                k,
            )),
            Backend::KdTree => {
                let tree = self
                    .kd_tree
                    .get_or_init(|| KdTreeIndex::build(db, self.dim()).map_err(|e| e.to_string()));
                let tree = match tree {
                    Ok(t) => t,
                    Err(_) => {
                        return Err(IndexError::UnsupportedKdTreeDim {
                            dim: self.dim(),
                            supported: crate::KD_TREE_DIMS,
                        });
                    }
                };
                Ok(queries
                    .as_slice()
                    .par_chunks_exact(self.dim().max(1))
                    .map(|q| tree.search(db, q, k))
                    .collect())
            }
            Backend::Approximate(params) => {
                self.require_approximate()?
                    .search(&self.descriptors, queries, k, params)
            }
        }
    }

    /// "Where could I be": the `k` nearest rows to `query` (`[dim]`) among the places within
    /// `radius_m` metres (inclusive) of `at`, sorted by (distance, index).
    pub fn search_near(
        &self,
        query: &[f32],
        k: usize,
        at: Position,
        radius_m: f64,
    ) -> Result<Vec<Neighbour>, IndexError> {
        let Position {
            northing_m,
            easting_m,
        } = at;
        if !(radius_m >= 0.0
            && radius_m.is_finite()
            && northing_m.is_finite()
            && easting_m.is_finite())
        {
            return Err(IndexError::InvalidSearch(format!(
                "radius {radius_m} m around ({northing_m}, {easting_m}) must be finite and >= 0"
            )));
        }
        let q = Descriptors::from_vec(query.to_vec(), query.len().max(1), "query")?;
        check_query(&q, self.dim())?;
        let r2 = radius_m * radius_m;
        let cands = self
            .places
            .iter()
            .enumerate()
            .filter(|(_, p)| {
                let (dn, de) = (
                    p.position.northing_m - northing_m,
                    p.position.easting_m - easting_m,
                );
                dn * dn + de * de <= r2
            })
            .map(|(index, _)| Neighbour {
                index,
                squared_distance: squared_distance(query, self.descriptors.row(index)),
            })
            .collect();
        Ok(finish(cands, k))
    }
}
