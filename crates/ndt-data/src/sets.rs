//! The training sets (tuples) with the official semantics of `oxford.md` section 3; the
//! evaluation database/query sets and the places are `ndt_places`' (`ndt_data::ndt_places`).
//! Indices are row positions, as in the official pickles.

use ndt_places::Place;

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

pub use ndt_places::json::SETS_FORMAT_VERSION;

impl TrainingSet {
    /// Writes the own versioned JSON file (`{"format": "ndt-data/training-set", "version": 1,
    /// "data": ...}`), atomically.
    pub fn write_json(&self, path: &std::path::Path) -> Result<(), crate::DataError> {
        Ok(ndt_places::json::write_versioned(
            path,
            "ndt-data/training-set",
            self,
        )?)
    }

    /// Reads a file of [`TrainingSet::write_json`], checking its format name and version.
    pub fn read_json(path: &std::path::Path) -> Result<Self, crate::DataError> {
        Ok(ndt_places::json::read_versioned(
            path,
            "ndt-data/training-set",
        )?)
    }
}
