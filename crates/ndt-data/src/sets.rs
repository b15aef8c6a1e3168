//! The benchmark sets: training tuples and evaluation database/query sets, with the official
//! semantics of `oxford.md` sections 2 and 3. Indices are row positions, as in the official pickles.

use std::collections::BTreeMap;

/// One submap and where it is.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Place {
    /// Path of the submap relative to the benchmark root, as the pickles' `"query"` field.
    pub file: String,
    /// UTM northing of the submap centroid, metres.
    pub northing: f64,
    /// UTM easting of the submap centroid, metres.
    pub easting: f64,
}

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

/// A training query with its positives (within 10 m) and negatives (beyond 50 m).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrainingTuple {
    /// The query submap.
    pub place: Place,
    /// Row indices of the positives (itself excluded).
    pub positives: Vec<usize>,
    /// Row indices of the negatives.
    pub negatives: Vec<usize>,
}

/// The training set: row index -> tuple, rows in the official order.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrainingQueries {
    /// `tuples[row]`.
    pub tuples: Vec<TrainingTuple>,
}
