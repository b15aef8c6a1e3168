//! Evaluation database and query sets with the semantics of PointNetVLAD `generate_test_sets.py`.
//!
//! Per evaluation run: database = every test-set (`pointcloud_20m`) place of the run; queries =
//! its places strictly inside the test regions. A database place `i` of run `m` is a true
//! neighbour of a query of run `n != m` if `d <= 25 m` (sklearn `query_radius(r=25)` includes the
//! boundary). Every query has an entry (possibly empty) for every other run and none for its own.
//! The official lists are in KD-tree order; ours are ascending.

use std::collections::BTreeMap;

use crate::oxford::neighbours::RadiusIndex;
use crate::oxford::regions::in_test_region;
use crate::oxford::runs::RunSelection;
use crate::oxford::tuples::RunPlaces;
use ndt_places::{EvalQuery, EvalSets};

/// Options of the evaluation sets.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EvalOptions {
    /// True-neighbour radius, metres (25).
    pub true_neighbour_radius_m: f64,
    /// Evaluation runs. Default [`RunSelection::PointNetVlad23`] (the paper compares with the
    /// PointNetVLAD protocol); [`RunSelection::Ndt22`] is the NDT-Transformer script's list.
    pub runs: RunSelection,
}

impl Default for EvalOptions {
    fn default() -> Self {
        Self {
            true_neighbour_radius_m: 25.0,
            runs: RunSelection::PointNetVlad23,
        }
    }
}

/// Builds the evaluation sets from the evaluation runs' test places (in run order).
pub fn eval_sets(runs: &[RunPlaces], options: &EvalOptions) -> EvalSets {
    let mut sets = EvalSets {
        run_names: runs.iter().map(|r| r.run.clone()).collect(),
        databases: runs.iter().map(|r| r.places.clone()).collect(),
        queries: runs
            .iter()
            .map(|r| {
                r.places
                    .iter()
                    .filter(|p| in_test_region(p.position.northing_m, p.position.easting_m))
                    .map(|p| EvalQuery {
                        place: p.clone(),
                        true_neighbours: BTreeMap::new(),
                    })
                    .collect()
            })
            .collect(),
    };
    assign_true_neighbours(&mut sets, options.true_neighbour_radius_m);
    sets
}

/// (Re)computes every query's true neighbours from the positions: for query run `n` and every
/// database run `m != n`, the database indices within `radius_m` (boundary included), ascending.
pub fn assign_true_neighbours(sets: &mut EvalSets, radius_m: f64) {
    let indices: Vec<RadiusIndex> = sets
        .databases
        .iter()
        .map(|db| {
            let pos = db.iter().map(|p| p.position.to_array()).collect();
            RadiusIndex::new(pos, radius_m.max(1e-9))
        })
        .collect();
    for (n, queries) in sets.queries.iter_mut().enumerate() {
        for q in queries {
            let at = q.place.position.to_array();
            q.true_neighbours = (0..indices.len())
                .filter(|&m| m != n)
                .map(|m| (m, indices[m].within(at, radius_m)))
                .collect();
        }
    }
}
