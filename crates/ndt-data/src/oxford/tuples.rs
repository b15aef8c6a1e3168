//! Training tuples with the semantics of PointNetVLAD `generate_training_tuples_baseline.py`.
//!
//! Rows: the training CSV rows of the selected runs, concatenated in sorted run order, AFTER the
//! rows inside the test regions are removed; row `i` is key `i` of the official pickle.
//! Positives: rows with `d <= 10 m` (sklearn `query_radius` includes the boundary), the row
//! itself excluded. Negatives: every row NOT within `d <= 50 m`, so `d > 50 m` exactly
//! (`np.setdiff1d(all, query_radius(r=50))`); 10-50 m is neither. `d` is the 2-D distance on
//! (northing, easting). The official negatives are shuffled; ours are ascending.

use crate::oxford::neighbours::RadiusIndex;
use crate::oxford::regions::in_test_region;
use crate::oxford::runs::RunSelection;
use crate::sets::TrainingSet;
use ndt_places::Place;

/// The places of one run's set, in CSV row order.
#[derive(Debug, Clone, PartialEq)]
pub struct RunPlaces {
    /// The run folder name.
    pub run: String,
    /// Its places.
    pub places: Vec<Place>,
}

/// Options of the training tuples (paper and PointNetVLAD defaults).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrainingOptions {
    /// Positive radius, metres (10).
    pub positive_radius_m: f64,
    /// Rows within this radius are never negatives, metres (50).
    pub negative_radius_m: f64,
    /// Runs used for training. Default [`RunSelection::All`] (NDT-Transformer's script);
    /// [`RunSelection::AllButLast`] reproduces PointNetVLAD's `range(len(all_folders) - 1)`, which
    /// leaves the last sorted run out although its comment says all runs are used.
    pub runs: RunSelection,
}

impl Default for TrainingOptions {
    fn default() -> Self {
        Self {
            positive_radius_m: 10.0,
            negative_radius_m: 50.0,
            runs: RunSelection::All,
        }
    }
}

/// Builds the training set from the selected runs' training places (in sorted run order).
pub fn training_set(runs: &[RunPlaces], options: &TrainingOptions) -> TrainingSet {
    let places: Vec<Place> = runs
        .iter()
        .flat_map(|r| r.places.iter())
        .filter(|p| !in_test_region(p.position.northing_m, p.position.easting_m))
        .cloned()
        .collect();
    let positions: Vec<[f64; 2]> = places.iter().map(|p| p.position.to_array()).collect();
    let cell_m = options
        .positive_radius_m
        .max(options.negative_radius_m)
        .max(1e-9);
    let index = RadiusIndex::new(positions.clone(), cell_m);
    let mut set = TrainingSet {
        places,
        ..TrainingSet::default()
    };
    for (row, &q) in positions.iter().enumerate() {
        let mut positives = index.within(q, options.positive_radius_m);
        positives.retain(|&r| r != row);
        set.positives.push(positives);
        set.near.push(index.within(q, options.negative_radius_m));
    }
    set
}
