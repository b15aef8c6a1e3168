//! Per-run descriptor matrices and their loading from a folder of `.npy` files:
//! `database_descriptors_<run>.npy` (`[len(databases[run]), dim]`) and
//! `query_descriptors_<run>.npy` (`[len(queries[run]), dim]`), run = index in the sets.

use std::path::Path;

use ndt_index::Descriptors;
use ndt_places::EvalSets;

use crate::EvalError;

/// One descriptor matrix per run for the databases and for the queries, in run order.
#[derive(Debug, Clone)]
pub struct RunDescriptors {
    /// `database[run]`: `[len(sets.databases[run]), dim]`.
    pub database: Vec<Descriptors>,
    /// `queries[run]`: `[len(sets.queries[run]), dim]`.
    pub queries: Vec<Descriptors>,
}

/// File name of run `run`'s database descriptors.
pub fn database_file_name(run: usize) -> String {
    format!("database_descriptors_{run}.npy")
}

/// File name of run `run`'s query descriptors.
pub fn query_file_name(run: usize) -> String {
    format!("query_descriptors_{run}.npy")
}

/// Every place of `sets` in the order the evaluation describes them: every run's database, in
/// run order, then every run's queries. [`RunDescriptors::from_flat`] splits descriptors made
/// in this order back into per-run matrices.
pub fn places_in_eval_order(sets: &EvalSets) -> Vec<&ndt_places::Place> {
    let mut places = Vec::new();
    for db in &sets.databases {
        places.extend(db.iter());
    }
    for q in &sets.queries {
        places.extend(q.iter().map(|q| &q.place));
    }
    places
}

/// The places of an evaluation, each described once: a query is usually also a database place
/// (the official sets take both from the same submaps), so describing
/// [`places_in_eval_order`] slot by slot would describe those clouds twice.
#[derive(Debug, Clone)]
pub struct DistinctPlaces<'a> {
    /// Every distinct place (by file name), in the order of their first slot.
    pub places: Vec<&'a ndt_places::Place>,
    /// `slot_to_place[slot]`: the index in `places` of slot `slot` of [`places_in_eval_order`].
    pub slot_to_place: Vec<usize>,
}

impl<'a> DistinctPlaces<'a> {
    /// The distinct places of `sets`.
    pub fn of(sets: &'a EvalSets) -> Self {
        let mut index: std::collections::BTreeMap<&str, usize> = Default::default();
        let mut places = Vec::new();
        let slot_to_place = places_in_eval_order(sets)
            .into_iter()
            .map(|p| {
                *index.entry(p.file.as_str()).or_insert_with(|| {
                    places.push(p);
                    places.len() - 1
                })
            })
            .collect();
        Self {
            places,
            slot_to_place,
        }
    }

    /// Rows `[places.len(), dim]` of the distinct places laid out per slot: `[slots, dim]` in
    /// [`places_in_eval_order`], ready for [`RunDescriptors::from_flat`].
    pub fn expand(&self, rows: &Descriptors) -> Result<Descriptors, EvalError> {
        rows.expect_rows(
            self.places.len(),
            "descriptors of the distinct evaluation places",
        )?;
        let dim = rows.dim();
        let flat: Vec<f32> = self
            .slot_to_place
            .iter()
            .flat_map(|&i| rows.as_slice()[i * dim..(i + 1) * dim].iter().copied())
            .collect();
        Ok(Descriptors::from_vec(
            flat,
            dim,
            "descriptors in evaluation order",
        )?)
    }
}

impl RunDescriptors {
    /// Splits `all` (`[places, dim]`, rows in [`places_in_eval_order`]) into per-run matrices.
    pub fn from_flat(sets: &EvalSets, all: &Descriptors) -> Result<Self, EvalError> {
        let (n_db, n_q): (usize, usize) = (
            sets.databases.iter().map(Vec::len).sum(),
            sets.queries.iter().map(Vec::len).sum(),
        );
        all.expect_rows(n_db + n_q, "descriptors of every database and query place")?;
        let dim = all.dim();
        let mut offset = 0;
        let mut take = |len: usize, what: &str| -> Result<Descriptors, EvalError> {
            let rows = all.as_slice()[offset * dim..(offset + len) * dim].to_vec();
            offset += len;
            Ok(Descriptors::from_vec(rows, dim, what)?)
        };
        let database = sets
            .databases
            .iter()
            .map(|db| take(db.len(), "database descriptors"))
            .collect::<Result<Vec<_>, _>>()?;
        let queries = sets
            .queries
            .iter()
            .map(|q| take(q.len(), "query descriptors"))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self { database, queries })
    }

    /// Loads `dir/database_descriptors_<run>.npy` and `dir/query_descriptors_<run>.npy` for every
    /// run of `sets` and checks them against the sets ([`RunDescriptors::check`]).
    pub fn load_dir(dir: &Path, sets: &EvalSets) -> Result<Self, EvalError> {
        let read = |name: String| Descriptors::read_npy(&dir.join(name));
        let database = (0..sets.databases.len())
            .map(|r| read(database_file_name(r)))
            .collect::<Result<Vec<_>, _>>()?;
        let queries = (0..sets.queries.len())
            .map(|r| read(query_file_name(r)))
            .collect::<Result<Vec<_>, _>>()?;
        let d = RunDescriptors { database, queries };
        d.check(sets, &dir.display().to_string())?;
        Ok(d)
    }

    /// Writes the matrices to `dir` with the file names [`RunDescriptors::load_dir`] reads.
    pub fn save_dir(&self, dir: &Path) -> Result<(), EvalError> {
        for (r, d) in self.database.iter().enumerate() {
            d.write_npy(&dir.join(database_file_name(r)))?;
        }
        for (r, d) in self.queries.iter().enumerate() {
            d.write_npy(&dir.join(query_file_name(r)))?;
        }
        Ok(())
    }

    /// The descriptor dimension (of the first non-empty matrix; 0 if all are empty).
    pub fn dim(&self) -> usize {
        self.database
            .iter()
            .chain(&self.queries)
            .find(|d| !d.is_empty())
            .map_or(0, Descriptors::dim)
    }

    /// Checks run counts, row counts (one row per place) and that every non-empty matrix has
    /// the same dimension. `origin` names where the matrices come from in errors (a folder).
    pub fn check(&self, sets: &EvalSets, origin: &str) -> Result<(), EvalError> {
        let runs = sets.databases.len();
        if sets.queries.len() != runs || self.database.len() != runs || self.queries.len() != runs {
            return Err(EvalError::Mismatch(format!(
                "{origin}: {} database and {} query descriptor matrices for {} database and {} query runs",
                self.database.len(),
                self.queries.len(),
                runs,
                sets.queries.len()
            )));
        }
        for r in 0..runs {
            let db = &self.database[r];
            db.expect_rows(
                sets.databases[r].len(),
                &format!(
                    "{origin}/{}: rows vs places in database run {r}",
                    database_file_name(r)
                ),
            )?;
            self.queries[r].expect_rows(
                sets.queries[r].len(),
                &format!(
                    "{origin}/{}: rows vs queries of run {r}",
                    query_file_name(r)
                ),
            )?;
        }
        let dim = self.dim();
        let named: Vec<_> = self
            .database
            .iter()
            .enumerate()
            .map(|(r, d)| (database_file_name(r), d))
            .chain(
                self.queries
                    .iter()
                    .enumerate()
                    .map(|(r, d)| (query_file_name(r), d)),
            )
            .collect();
        let first = named
            .iter()
            .find(|(_, d)| !d.is_empty())
            .map(|(n, _)| n.clone())
            .unwrap_or_default();
        for (name, d) in named {
            if !d.is_empty() && d.dim() != dim {
                return Err(EvalError::Index(ndt_index::IndexError::DimensionMismatch {
                    context: format!("{origin}/{name} vs {origin}/{first}"),
                    expected: dim,
                    found: d.dim(),
                }));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use ndt_places::{EvalQuery, Place, Position};

    use super::*;

    fn place(name: &str) -> Place {
        Place::new(name.to_string(), Position::new(0.0, 0.0))
    }

    /// Queries that are database places share their row; a query that is not gets its own; the
    /// expansion reproduces the slot-by-slot layout.
    #[test]
    fn distinct_places_describe_each_file_once() -> Result<(), EvalError> {
        let query = |name: &str| EvalQuery {
            place: place(name),
            true_neighbours: BTreeMap::new(),
        };
        let sets = EvalSets {
            run_names: vec!["a".into(), "b".into()],
            databases: vec![vec![place("a0"), place("a1")], vec![place("b0")]],
            queries: vec![vec![query("a1")], vec![query("b0"), query("extra")]],
        };
        let d = DistinctPlaces::of(&sets);
        let names: Vec<&str> = d.places.iter().map(|p| p.file.as_str()).collect();
        assert_eq!(names, ["a0", "a1", "b0", "extra"]);
        assert_eq!(d.slot_to_place, [0, 1, 2, 1, 2, 3]);
        let rows = Descriptors::from_vec(vec![0.0, 1.0, 2.0, 3.0], 1, "t")?;
        assert_eq!(d.expand(&rows)?.as_slice(), [0.0, 1.0, 2.0, 1.0, 2.0, 3.0]);
        assert!(
            d.expand(&Descriptors::from_vec(vec![0.0; 3], 1, "t")?)
                .is_err()
        );
        Ok(())
    }
}
