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

/// The training set in compact form: per row its positives and the rows within the negative
/// radius (`near`, itself included); the negatives are every other row. Same content as
/// [`TrainingQueries`] without its `rows x rows` negative lists (21,711 rows of Oxford would need
/// about 3.7 GB of `usize` negatives).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrainingSet {
    /// `places[row]`.
    pub places: Vec<Place>,
    /// `positives[row]`: rows within the positive radius, itself excluded, ascending.
    pub positives: Vec<Vec<usize>>,
    /// `near[row]`: rows within the negative radius (never negatives), itself included, ascending.
    pub near: Vec<Vec<usize>>,
}

impl TrainingSet {
    /// Number of rows.
    pub fn len(&self) -> usize {
        self.places.len()
    }

    /// True if there is no row.
    pub fn is_empty(&self) -> bool {
        self.places.is_empty()
    }

    /// The negatives of `row`, ascending: every row not in `near[row]`.
    pub fn negatives(&self, row: usize) -> impl Iterator<Item = usize> + '_ {
        let near = self.near.get(row).map(Vec::as_slice).unwrap_or(&[]);
        (0..self.len()).filter(move |r| near.binary_search(r).is_err())
    }

    /// The expanded form (`rows x rows` memory in the worst case).
    pub fn to_queries(&self) -> TrainingQueries {
        let tuples = (0..self.len())
            .map(|row| TrainingTuple {
                place: self.places[row].clone(),
                positives: self.positives[row].clone(),
                negatives: self.negatives(row).collect(),
            })
            .collect();
        TrainingQueries { tuples }
    }

    /// The compact form of an expanded set (e.g. read from the official pickle, whose negatives
    /// are shuffled): positives sorted, `near` = the complement of the negatives.
    pub fn from_queries(queries: &TrainingQueries) -> Self {
        let n = queries.tuples.len();
        let mut set = Self::default();
        for t in &queries.tuples {
            let mut positives = t.positives.clone();
            positives.sort_unstable();
            let mut is_negative = vec![false; n];
            for &r in &t.negatives {
                if let Some(slot) = is_negative.get_mut(r) {
                    *slot = true;
                }
            }
            set.places.push(t.place.clone());
            set.positives.push(positives);
            set.near.push((0..n).filter(|&r| !is_negative[r]).collect());
        }
        set
    }
}

impl TrainingQueries {
    /// The same set with every positive and negative list sorted, for comparing with a set whose
    /// lists are in another order (the official negatives are shuffled).
    pub fn sorted(&self) -> Self {
        let mut out = self.clone();
        for t in &mut out.tuples {
            t.positives.sort_unstable();
            t.negatives.sort_unstable();
        }
        out
    }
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
}

/// Version of the own set files ([`TrainingSet::write_json`], [`EvalSets::write_json`]).
pub const SETS_FORMAT_VERSION: u32 = 1;

#[derive(serde::Serialize, serde::Deserialize)]
struct Versioned<T> {
    format: String,
    version: u32,
    data: T,
}

fn write_versioned<T: serde::Serialize>(
    path: &std::path::Path,
    format: &str,
    data: &T,
) -> Result<(), crate::DataError> {
    let doc = Versioned {
        format: format.to_string(),
        version: SETS_FORMAT_VERSION,
        data,
    };
    crate::atomic::write_atomic_with(path, |w| {
        serde_json::to_writer(&mut *w, &doc).map_err(std::io::Error::other)
    })
}

fn read_versioned<T: serde::de::DeserializeOwned>(
    path: &std::path::Path,
    format: &str,
) -> Result<T, crate::DataError> {
    let fmt_err = |message: String| crate::DataError::Format {
        path: path.to_path_buf(),
        message,
    };
    let file = std::fs::File::open(path).map_err(|source| crate::DataError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let doc: Versioned<T> = serde_json::from_reader(std::io::BufReader::new(file))
        .map_err(|e| fmt_err(format!("not a {format} file: {e}")))?;
    if doc.format != format {
        return Err(fmt_err(format!(
            "holds {:?}, expected {format:?}",
            doc.format
        )));
    }
    if doc.version != SETS_FORMAT_VERSION {
        return Err(fmt_err(format!(
            "format version {} is not supported (this build reads {SETS_FORMAT_VERSION})",
            doc.version
        )));
    }
    Ok(doc.data)
}

impl TrainingSet {
    /// Writes the own versioned JSON file (`{"format": "ndt-data/training-set", "version": 1,
    /// "data": ...}`), atomically.
    pub fn write_json(&self, path: &std::path::Path) -> Result<(), crate::DataError> {
        write_versioned(path, "ndt-data/training-set", self)
    }

    /// Reads a file of [`TrainingSet::write_json`], checking its format name and version.
    pub fn read_json(path: &std::path::Path) -> Result<Self, crate::DataError> {
        read_versioned(path, "ndt-data/training-set")
    }
}

impl EvalSets {
    /// Writes the own versioned JSON file (`{"format": "ndt-data/eval-sets", "version": 1,
    /// "data": ...}`), atomically.
    pub fn write_json(&self, path: &std::path::Path) -> Result<(), crate::DataError> {
        write_versioned(path, "ndt-data/eval-sets", self)
    }

    /// Reads a file of [`EvalSets::write_json`], checking its format name and version.
    pub fn read_json(path: &std::path::Path) -> Result<Self, crate::DataError> {
        read_versioned(path, "ndt-data/eval-sets")
    }
}
