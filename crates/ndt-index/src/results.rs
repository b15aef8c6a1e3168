//! [`SearchResults`]: the answer of a batch search (`[queries, k]` neighbours) and its files, for
//! users who query a database with descriptors from any model (`ndt index search`).
//!
//! - `.npz`, numpy's `np.savez` layout (a zip of stored, uncompressed `.npy` members):
//!   `indices.npy`, `<i8` `[queries, k]`, database rows nearest first, and `distances.npy`,
//!   `<f8` `[queries, k]`, their Euclidean (not squared) distances, exact in f64. Rows of a
//!   database smaller than `k` are padded with index -1 and distance +inf (as faiss pads).
//!   `np.load(path)["indices"]` reads it.
//! - JSON: `{"k": K, "queries": [{"query": i, "neighbours": [{"rank": 1, "index": r,
//!   "distance": d, ...place}]}]}`, the place's `file`, `run`, `timestamp`, `northing_m`,
//!   `easting_m` beside each neighbour when places are given; no padding.
//!
//! Both are written atomically ([`ndt_fs::write`]).

use std::io::Write;
use std::path::Path;

use serde_json::{Value, json};

use crate::npy::{f64_matrix_bytes, i64_matrix_bytes};
use crate::{IndexError, Neighbour, PlaceMeta};

/// The neighbours of every query of a batch search, nearest first.
#[derive(Debug, Clone, PartialEq)]
pub struct SearchResults {
    k: usize,
    rows: Vec<Vec<Neighbour>>,
}

impl SearchResults {
    /// The results of a search for `k` neighbours (each row at most `k` long, as
    /// [`crate::DescriptorDb::search`] returns them).
    pub fn new(rows: Vec<Vec<Neighbour>>, k: usize) -> Result<Self, IndexError> {
        if let Some((i, r)) = rows.iter().enumerate().find(|(_, r)| r.len() > k) {
            return Err(IndexError::InvalidSearch(format!(
                "query {i} has {} neighbours, more than k = {k}",
                r.len()
            )));
        }
        Ok(SearchResults { k, rows })
    }

    /// Neighbours asked for per query.
    pub fn k(&self) -> usize {
        self.k
    }

    /// The neighbours of each query.
    pub fn rows(&self) -> &[Vec<Neighbour>] {
        &self.rows
    }

    /// `[queries, k]` row indices, -1 past the end of a short row.
    pub fn indices(&self) -> Vec<i64> {
        self.padded(-1, |n| i64::try_from(n.index).unwrap_or(i64::MAX))
    }

    /// `[queries, k]` Euclidean distances, +inf past the end of a short row.
    pub fn distances(&self) -> Vec<f64> {
        self.padded(f64::INFINITY, Neighbour::distance)
    }

    fn padded<T: Copy>(&self, pad: T, f: impl Fn(&Neighbour) -> T) -> Vec<T> {
        let mut out = Vec::with_capacity(self.rows.len() * self.k);
        for row in &self.rows {
            out.extend(row.iter().map(&f));
            out.extend(std::iter::repeat_n(pad, self.k - row.len()));
        }
        out
    }

    /// The `.npz` file's bytes (see the module docs).
    pub fn npz_bytes(&self) -> Result<Vec<u8>, IndexError> {
        let n = self.rows.len();
        let members = [
            ("indices.npy", i64_matrix_bytes(&self.indices(), n, self.k)),
            (
                "distances.npy",
                f64_matrix_bytes(&self.distances(), n, self.k),
            ),
        ];
        let bad = |m: String| IndexError::InvalidSearch(format!("cannot build the npz: {m}"));
        let mut zip = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
        // Stored, as np.savez writes them; large files need the zip64 extensions.
        let opts = zip::write::SimpleFileOptions::default()
            .compression_method(zip::CompressionMethod::Stored)
            .large_file(members.iter().any(|(_, b)| b.len() >= u32::MAX as usize));
        for (name, bytes) in &members {
            zip.start_file(*name, opts)
                .map_err(|e| bad(e.to_string()))?;
            zip.write_all(bytes).map_err(|e| bad(e.to_string()))?;
        }
        Ok(zip.finish().map_err(|e| bad(e.to_string()))?.into_inner())
    }

    /// Writes the `.npz` file atomically.
    pub fn write_npz(&self, path: &Path) -> Result<(), IndexError> {
        Ok(ndt_fs::write(path, &self.npz_bytes()?)?)
    }

    /// The JSON form (see the module docs); `places` (the database's, row order) adds each
    /// neighbour's place.
    pub fn to_json(&self, places: Option<&[PlaceMeta]>) -> Value {
        let queries: Vec<Value> = self
            .rows
            .iter()
            .enumerate()
            .map(|(q, row)| {
                let neighbours: Vec<Value> = row
                    .iter()
                    .enumerate()
                    .map(|(rank, n)| {
                        let mut v = json!({
                            "rank": rank + 1,
                            "index": n.index,
                            "distance": n.distance(),
                        });
                        if let (Some(p), Some(obj)) =
                            (places.and_then(|p| p.get(n.index)), v.as_object_mut())
                        {
                            // The places.json form of the place (file, run, timestamp,
                            // northing_m, easting_m).
                            if let Ok(Value::Object(fields)) = serde_json::to_value(p) {
                                obj.extend(fields);
                            }
                        }
                        v
                    })
                    .collect();
                json!({ "query": q, "neighbours": neighbours })
            })
            .collect();
        json!({ "k": self.k, "queries": queries })
    }

    /// Writes the JSON form atomically.
    pub fn write_json(&self, path: &Path, places: Option<&[PlaceMeta]>) -> Result<(), IndexError> {
        let text =
            serde_json::to_vec_pretty(&self.to_json(places)).map_err(|e| IndexError::Format {
                path: path.to_path_buf(),
                message: format!("cannot serialise the results: {e}"),
            })?;
        Ok(ndt_fs::write(path, &text)?)
    }
}
