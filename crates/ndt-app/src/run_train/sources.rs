//! The datasets of a prepared benchmark (`ndt_data::oxford::Prepared`) as `ndt_net::train`
//! sources: the training set ([`PreparedTraining`]) and every evaluation cloud for validation
//! ([`EvalClouds`], scored with the official protocol of `ndt_eval`).

use std::borrow::Cow;

use ndt_data::oxford::Prepared;
use ndt_data::sets::TrainingSet;
use ndt_net::train::{CloudSource, Descriptors, TrainingSource, ValidationScore};
use ndt_places::{EvalSets, Place};

/// Converts stored cells to the network's `[n_cells, 12]` f32 rows.
fn load_rows(
    prepared: &Prepared,
    place: &Place,
    n_cells: usize,
    item: usize,
) -> ndt_net::train::Result<Vec<f32>> {
    let cells = prepared
        .load_cells(place)
        .map_err(|e| ndt_net::train::TrainError::Source {
            item,
            message: format!("{e:#}"),
        })?;
    if cells.len() != n_cells {
        return Err(ndt_net::train::TrainError::Source {
            item,
            message: format!(
                "{}: {} cells, the network expects {n_cells}",
                prepared.cells_path(place).display(),
                cells.len()
            ),
        });
    }
    Ok(ndt_core::NdtCell::rows_f32(&cells))
}

/// The training set of a prepared benchmark as a `TrainingSource`.
pub(crate) struct PreparedTraining<'a> {
    prepared: &'a Prepared,
    set: TrainingSet,
    n_cells: usize,
}

impl<'a> PreparedTraining<'a> {
    /// The training set of `prepared` for a network of `n_cells` cells. Checks that the set is
    /// not empty and that its first cell file holds `n_cells` cells, so that a mismatch is an
    /// error before anything is written.
    pub(crate) fn new(
        prepared: &'a Prepared,
        set: TrainingSet,
        n_cells: usize,
    ) -> anyhow::Result<Self> {
        let Some(first) = set.places.first() else {
            anyhow::bail!(
                "{}: the training set is empty",
                prepared
                    .dir()
                    .join(ndt_data::oxford::TRAINING_FILE)
                    .display()
            );
        };
        let found = prepared.load_cells(first)?.len();
        if found != n_cells {
            anyhow::bail!(
                "{}: {found} cells per submap, the network expects {n_cells} (set n_cells in \
                 the config's [net] table or prepare the cells with {n_cells})",
                prepared.cells_path(first).display()
            );
        }
        Ok(Self {
            prepared,
            set,
            n_cells,
        })
    }
}

impl CloudSource for PreparedTraining<'_> {
    fn len(&self) -> usize {
        self.set.len()
    }

    fn n_cells(&self) -> usize {
        self.n_cells
    }

    fn load_cells(&self, item: usize) -> ndt_net::train::Result<Vec<f32>> {
        load_rows(self.prepared, &self.set.places[item], self.n_cells, item)
    }
}

impl TrainingSource for PreparedTraining<'_> {
    fn positives(&self, item: usize) -> &[usize] {
        &self.set.positives[item]
    }

    fn negatives(&self, item: usize) -> Cow<'_, [usize]> {
        Cow::Owned(self.set.negatives(item).collect())
    }

    fn negative_count(&self, item: usize) -> usize {
        self.set.len() - self.set.near[item].len()
    }

    fn is_negative(&self, item: usize, other: usize) -> bool {
        other < self.set.len() && self.set.near[item].binary_search(&other).is_err()
    }
}

/// Every distinct evaluation cloud, each once (`ndt_eval::DistinctPlaces`: a query that is
/// also a database place is described once), in the order of its first slot in the
/// evaluation's order.
pub(crate) struct EvalClouds<'a> {
    prepared: &'a Prepared,
    sets: EvalSets,
    n_cells: usize,
    /// Cloud `i` is `places[i]`: `DistinctPlaces::of(&sets).places`.
    places: Vec<Place>,
}

impl<'a> EvalClouds<'a> {
    pub(crate) fn new(prepared: &'a Prepared, sets: EvalSets, n_cells: usize) -> Self {
        let places = ndt_eval::DistinctPlaces::of(&sets)
            .places
            .into_iter()
            .cloned()
            .collect();
        Self {
            prepared,
            sets,
            n_cells,
            places,
        }
    }

    /// Checks, before training, that there is a cloud to validate on and that the first one's
    /// cell file holds `n_cells` cells (a `--validate` benchmark prepared with another sampler
    /// is an error naming its file, not a failure at the first validation).
    pub(crate) fn check_cells(&self, n_cells: usize) -> anyhow::Result<()> {
        let Some(first) = self.places.first() else {
            anyhow::bail!(
                "{}: the evaluation sets hold no cloud to validate on",
                self.prepared.dir().display()
            );
        };
        let found = self.prepared.load_cells(first)?.len();
        if found != n_cells {
            anyhow::bail!(
                "{}: {found} cells per submap, the network expects {n_cells} (validate on a \
                 benchmark prepared with {n_cells} cells)",
                self.prepared.cells_path(first).display()
            );
        }
        Ok(())
    }

    /// Average Recall@1 and Recall@1% of descriptors of every cloud in this source's order
    /// (laid out per evaluation slot by `DistinctPlaces::expand`).
    pub(crate) fn score(&self, d: &Descriptors) -> ndt_net::train::Result<ValidationScore> {
        let rows = index_descriptors(d)?;
        let all = ndt_eval::DistinctPlaces::of(&self.sets)
            .expand(&rows)
            .map_err(validation_error)?;
        recall_of_slots(&self.sets, &all)
    }
}

impl CloudSource for EvalClouds<'_> {
    fn len(&self) -> usize {
        self.places.len()
    }

    fn n_cells(&self) -> usize {
        self.n_cells
    }

    fn load_cells(&self, item: usize) -> ndt_net::train::Result<Vec<f32>> {
        load_rows(self.prepared, &self.places[item], self.n_cells, item)
    }
}

/// Average Recall@1 and Recall@1% (%) of descriptors in the evaluation's order
/// (`ndt_eval::places_in_eval_order`), with the official protocol of `ndt_eval`.
#[cfg(test)]
fn recall(sets: &EvalSets, d: &Descriptors) -> ndt_net::train::Result<ValidationScore> {
    recall_of_slots(sets, &index_descriptors(d)?)
}

fn validation_error(e: impl std::fmt::Display) -> ndt_net::train::TrainError {
    ndt_net::train::TrainError::Validation(format!("{e:#}"))
}

/// Training descriptors as an `ndt_index` matrix.
fn index_descriptors(d: &Descriptors) -> ndt_net::train::Result<ndt_index::Descriptors> {
    ndt_index::Descriptors::from_vec(d.rows.clone(), d.dim, "validation descriptors")
        .map_err(validation_error)
}

/// [`recall`] of a matrix already in the evaluation's slot order.
fn recall_of_slots(
    sets: &EvalSets,
    all: &ndt_index::Descriptors,
) -> ndt_net::train::Result<ValidationScore> {
    let runs = ndt_eval::RunDescriptors::from_flat(sets, all).map_err(validation_error)?;
    let results = ndt_eval::evaluate(sets, &runs).map_err(validation_error)?;
    Ok(ValidationScore {
        recall_at_1: results.average_recall_at_1(),
        recall_at_1_percent: results.average_recall_at_1_percent,
    })
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use ndt_places::EvalQuery;

    use super::*;

    fn place(i: usize) -> Place {
        Place::new(
            format!("p{i}.bin"),
            ndt_places::Position::new(i as f64, 0.0),
        )
    }

    /// Two runs of 3 places (1-d descriptors): run 1's query 0 retrieves its true neighbour,
    /// query 1 does not (rank 2), query 2 has no true neighbour and is not evaluated.
    #[test]
    fn recall_follows_the_official_protocol() {
        let sets = EvalSets {
            run_names: vec!["a".into(), "b".into()],
            databases: vec![(0..3).map(place).collect(), (0..3).map(place).collect()],
            queries: vec![
                vec![EvalQuery {
                    place: place(0),
                    true_neighbours: BTreeMap::from([(1, vec![0])]),
                }],
                vec![
                    EvalQuery {
                        place: place(0),
                        true_neighbours: BTreeMap::from([(0, vec![0])]),
                    },
                    EvalQuery {
                        place: place(1),
                        true_neighbours: BTreeMap::from([(0, vec![2])]),
                    },
                    EvalQuery {
                        place: place(2),
                        true_neighbours: BTreeMap::new(),
                    },
                ],
            ],
        };
        // databases: run 0 at 0, 10, 20; run 1 at 0, 10, 20; queries: run 0: [0.1]; run 1: [0.2, 9.0, 5.0]
        let rows = vec![0.0, 10.0, 20.0, 0.0, 10.0, 20.0, 0.1, 0.2, 9.0, 5.0];
        let d = Descriptors { dim: 1, rows };
        let s = recall(&sets, &d).expect("recall");
        // pair (db 0, queries 1): 1 of 2 -> 50 %; pair (db 1, queries 0): 1 of 1 -> 100 %.
        assert!((s.recall_at_1 - 75.0).abs() < 1e-12, "{s:?}");
        // k = max(round(3 / 100), 1) = 1: the same.
        assert!((s.recall_at_1_percent - 75.0).abs() < 1e-12, "{s:?}");
    }
}
