//! [`EvalSets`]: the evaluation database and query sets of the benchmark, with the official
//! semantics (`oxford.md` section 3). Indices are row positions, as in the official pickles.

use std::collections::BTreeMap;
use std::path::Path;

use crate::json::{read_versioned, write_versioned};
use crate::{Place, PlacesError};

/// The format name of [`EvalSets::write_json`] files (kept from before the move out of
/// `ndt-data`, so older prepared directories read unchanged).
const FORMAT: &str = "ndt-data/eval-sets";

/// A query of the evaluation: a place and its true neighbours in every other run's database.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EvalQuery {
    /// The query submap.
    pub place: Place,
    /// database run index -> indices of the database places within 25 m (no entry for its own run).
    pub true_neighbours: BTreeMap<usize, Vec<usize>>,
}

/// The evaluation sets: one database and one query list per evaluation run, in run order.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EvalSets {
    /// Run names (folder names), one per database/query list, when known.
    pub run_names: Vec<String>,
    /// `databases[run][i]`: every submap of the run.
    pub databases: Vec<Vec<Place>>,
    /// `queries[run][j]`: the run's submaps inside the test regions.
    pub queries: Vec<Vec<EvalQuery>>,
}

impl EvalSets {
    /// The same sets with every true-neighbour list sorted (the official lists are in KD-tree order).
    pub fn sorted(&self) -> Self {
        let mut out = self.clone();
        for q in out.queries.iter_mut().flatten() {
            for list in q.true_neighbours.values_mut() {
                list.sort_unstable();
            }
        }
        out
    }

    /// Number of queries over all runs.
    pub fn n_queries(&self) -> usize {
        self.queries.iter().map(Vec::len).sum()
    }

    /// Number of database submaps over all runs.
    pub fn n_database(&self) -> usize {
        self.databases.iter().map(Vec::len).sum()
    }

    /// Writes the own versioned JSON file (`{"format": "ndt-data/eval-sets", "version": 1,
    /// "data": ...}`), atomically.
    pub fn write_json(&self, path: &Path) -> Result<(), PlacesError> {
        write_versioned(path, FORMAT, self)
    }

    /// Reads a file of [`EvalSets::write_json`], checking its format name and version.
    pub fn read_json(path: &Path) -> Result<Self, PlacesError> {
        read_versioned(path, FORMAT)
    }
}
