//! The official benchmark pickles (`oxford.md` section 3) <-> [`crate::sets`] types.
//!
//! - `oxford_evaluation_database.pickle`: list (one per run) of dict int -> `{"query", "northing",
//!   "easting"}`.
//! - `oxford_evaluation_query.pickle`: list (one per run) of dict int -> `{"query", "northing",
//!   "easting", <int run m>: [true neighbour indices in database m]}`.
//! - `training_queries_baseline.pickle`: dict int -> `{"query", "positives", "negatives"}`.
//!
//! Keys must be the row positions `0..n` (the official scripts index the lists by position);
//! they may come in any order and are sorted. Writers emit keys in ascending order, positions as
//! plain Python floats, and write atomically. numpy.float64 positions are read as f64.
//!
//! The training pickle stores no positions: [`TrainingQueries::read_official`] sets every
//! `northing`/`easting` to `0.0` (finite, so downstream geometry never meets a NaN) unless the
//! dict has `"northing"`/`"easting"` entries, and [`TrainingQueries::write_official`] writes only the
//! official three keys, so positions do not survive a round trip through that file.
//!
//! Memory: the reader builds a full value tree first (about 32 bytes per integer), so the official
//! training pickle of the whole benchmark (~21k rows of ~20k negatives) needs tens of GB; regenerate
//! it from the CSVs instead (see [`crate::oxford`]).

use std::collections::BTreeMap;
use std::path::Path;

use crate::DataError;
use crate::pickle::{self, Encoder, Value};
use crate::sets::{TrainingQueries, TrainingTuple};
use ndt_places::Position;
use ndt_places::{EvalQuery, EvalSets, Place};

fn shape_err(path: &Path, location: impl Into<String>, message: impl Into<String>) -> DataError {
    DataError::PickleShape {
        path: path.to_path_buf(),
        location: location.into(),
        message: message.into(),
    }
}

/// The dict's entries with int keys `0..n`, sorted by key. Non-int keys are an error.
fn rows<'a>(path: &Path, location: &str, value: &'a Value) -> Result<Vec<&'a Value>, DataError> {
    let entries = value.as_dict().ok_or_else(|| {
        shape_err(
            path,
            location,
            format!("expected a dict, found a {}", value.type_name()),
        )
    })?;
    let mut keyed: Vec<(usize, &Value)> = Vec::with_capacity(entries.len());
    for (k, v) in entries {
        let key = k.as_usize().ok_or_else(|| {
            shape_err(
                path,
                location,
                format!("expected int row keys, found a {}", k.type_name()),
            )
        })?;
        keyed.push((key, v));
    }
    keyed.sort_by_key(|&(k, _)| k);
    for (i, &(k, _)) in keyed.iter().enumerate() {
        if k != i {
            return Err(shape_err(
                path,
                location,
                format!(
                    "row keys must be 0..{}, but key {i} is missing",
                    keyed.len()
                ),
            ));
        }
    }
    Ok(keyed.into_iter().map(|(_, v)| v).collect())
}

fn field<'a>(
    path: &Path,
    location: &str,
    row: &'a Value,
    key: &str,
) -> Result<&'a Value, DataError> {
    row.get(key)
        .ok_or_else(|| shape_err(path, location, format!("missing key {key:?}")))
}

fn float_field(path: &Path, location: &str, row: &Value, key: &str) -> Result<f64, DataError> {
    let v = field(path, location, row, key)?;
    let x = v.as_f64().ok_or_else(|| {
        shape_err(
            path,
            location,
            format!("{key:?} is a {}, expected a float", v.type_name()),
        )
    })?;
    if !x.is_finite() {
        return Err(shape_err(
            path,
            location,
            format!("{key:?} is not finite ({x})"),
        ));
    }
    Ok(x)
}

fn str_field(path: &Path, location: &str, row: &Value, key: &str) -> Result<String, DataError> {
    let v = field(path, location, row, key)?;
    v.as_str().map(str::to_string).ok_or_else(|| {
        shape_err(
            path,
            location,
            format!("{key:?} is a {}, expected a str", v.type_name()),
        )
    })
}

fn index_list(path: &Path, location: &str, v: &Value, what: &str) -> Result<Vec<usize>, DataError> {
    let items = v.as_seq().ok_or_else(|| {
        shape_err(
            path,
            location,
            format!("{what} is a {}, expected a list", v.type_name()),
        )
    })?;
    items
        .iter()
        .map(|i| {
            i.as_usize().ok_or_else(|| {
                shape_err(
                    path,
                    location,
                    format!("{what} holds a {}, expected ints >= 0", i.type_name()),
                )
            })
        })
        .collect()
}

fn place(path: &Path, location: &str, row: &Value) -> Result<Place, DataError> {
    Ok(Place::new(
        str_field(path, location, row, "query")?,
        Position::new(
            float_field(path, location, row, "northing")?,
            float_field(path, location, row, "easting")?,
        ),
    ))
}

fn run_list<'a>(path: &Path, value: &'a Value) -> Result<&'a [Value], DataError> {
    value.as_seq().ok_or_else(|| {
        shape_err(
            path,
            "top level",
            format!("expected a list of runs, found a {}", value.type_name()),
        )
    })
}

/// The run folder of a benchmark path `<dataset>/<run>/<pointcloud dir>/<file>`, if it has one.
fn run_folder(file: &str) -> Option<&str> {
    let parts: Vec<&str> = file.split(['/', '\\']).filter(|p| !p.is_empty()).collect();
    (parts.len() >= 3).then(|| parts[parts.len() - 3])
}

/// Run names from the database paths: every run's places must agree on one folder, else none.
fn infer_run_names(databases: &[Vec<Place>]) -> Vec<String> {
    let mut names = Vec::with_capacity(databases.len());
    for db in databases {
        let mut folders = db.iter().map(|p| run_folder(&p.file));
        let Some(Some(first)) = folders.next() else {
            return Vec::new();
        };
        if !folders.all(|f| f == Some(first)) {
            return Vec::new();
        }
        names.push(first.to_string());
    }
    names
}

/// The official evaluation pickles of [`EvalSets`] (which lives in `ndt-places`, so these are
/// an extension trait: `use ndt_data::sets_pickle::OfficialEvalSets`).
pub trait OfficialEvalSets: Sized {
    /// Reads the official evaluation database and query pickles. Checks that both have the same
    /// number of runs and that every true-neighbour index points into its database. `run_names`
    /// are taken from the paths (`<dataset>/<run>/<dir>/<file>`) when every run agrees on one
    /// folder, else left empty.
    fn read_official(database_pickle: &Path, query_pickle: &Path) -> Result<Self, DataError>;

    /// [`OfficialEvalSets::read_official`] on already parsed pickles (paths only name them in
    /// errors).
    fn from_official_values(
        database_path: &Path,
        database: &Value,
        query_path: &Path,
        query: &Value,
    ) -> Result<Self, DataError>;

    /// The database pickle's bytes (list of dicts, keys ascending).
    fn official_database_bytes(&self) -> Vec<u8>;

    /// The query pickle's bytes (list of dicts, keys ascending, neighbour runs ascending).
    fn official_query_bytes(&self) -> Vec<u8>;

    /// Writes the official database and query pickles, each atomically.
    fn write_official(&self, database_pickle: &Path, query_pickle: &Path) -> Result<(), DataError>;
}

impl OfficialEvalSets for EvalSets {
    fn read_official(database_pickle: &Path, query_pickle: &Path) -> Result<EvalSets, DataError> {
        let db_value = pickle::read(database_pickle)?;
        let q_value = pickle::read(query_pickle)?;
        Self::from_official_values(database_pickle, &db_value, query_pickle, &q_value)
    }

    fn from_official_values(
        database_path: &Path,
        database: &Value,
        query_path: &Path,
        query: &Value,
    ) -> Result<EvalSets, DataError> {
        let mut databases = Vec::new();
        for (run, runv) in run_list(database_path, database)?.iter().enumerate() {
            let loc = format!("run {run}");
            let mut places = Vec::new();
            for (i, row) in rows(database_path, &loc, runv)?.into_iter().enumerate() {
                places.push(place(database_path, &format!("run {run}, key {i}"), row)?);
            }
            databases.push(places);
        }
        let query_runs = run_list(query_path, query)?;
        if query_runs.len() != databases.len() {
            return Err(shape_err(
                query_path,
                "top level",
                format!(
                    "{} query runs but {} database runs in {}",
                    query_runs.len(),
                    databases.len(),
                    database_path.display()
                ),
            ));
        }
        let mut queries = Vec::new();
        for (run, runv) in query_runs.iter().enumerate() {
            let mut list = Vec::new();
            for (i, row) in rows(query_path, &format!("run {run}"), runv)?
                .into_iter()
                .enumerate()
            {
                let loc = format!("run {run}, key {i}");
                let place = place(query_path, &loc, row)?;
                let mut true_neighbours = BTreeMap::new();
                for (k, v) in row.as_dict().unwrap_or_default() {
                    let Some(m) = k.as_i64() else { continue };
                    let m = usize::try_from(m)
                        .ok()
                        .filter(|&m| m < databases.len())
                        .ok_or_else(|| {
                            shape_err(
                                query_path,
                                &loc,
                                format!("neighbour key {m} is not a run index"),
                            )
                        })?;
                    let what = format!("neighbours in run {m}");
                    let idx = index_list(query_path, &loc, v, &what)?;
                    if let Some(&bad) = idx.iter().find(|&&j| j >= databases[m].len()) {
                        return Err(shape_err(
                            query_path,
                            &loc,
                            format!(
                                "{what}: index {bad} but database run {m} has {} places",
                                databases[m].len()
                            ),
                        ));
                    }
                    true_neighbours.insert(m, idx);
                }
                list.push(EvalQuery {
                    place,
                    true_neighbours,
                });
            }
            queries.push(list);
        }
        let run_names = infer_run_names(&databases);
        Ok(EvalSets {
            run_names,
            databases,
            queries,
        })
    }

    fn official_database_bytes(&self) -> Vec<u8> {
        let mut enc = Encoder::new(Vec::new());
        enc.list(self.databases.len(), |e, run| {
            let db = &self.databases[run];
            e.dict(db.len(), |e, i| {
                e.int(i as i64);
                write_place(e, &db[i], 0, |_| {});
            });
        });
        enc.finish()
    }

    fn official_query_bytes(&self) -> Vec<u8> {
        let mut enc = Encoder::new(Vec::new());
        enc.list(self.queries.len(), |e, run| {
            let qs = &self.queries[run];
            e.dict(qs.len(), |e, i| {
                e.int(i as i64);
                let q = &qs[i];
                write_place(e, &q.place, q.true_neighbours.len(), |e| {
                    for (&m, idx) in &q.true_neighbours {
                        e.int(m as i64);
                        e.int_list(idx);
                    }
                });
            });
        });
        enc.finish()
    }

    fn write_official(&self, database_pickle: &Path, query_pickle: &Path) -> Result<(), DataError> {
        crate::atomic::write_atomic(database_pickle, &self.official_database_bytes())?;
        crate::atomic::write_atomic(query_pickle, &self.official_query_bytes())
    }
}

/// Writes `{"query", "northing", "easting", ...extra}` where `extra` writes `n_extra` entries.
fn write_place(e: &mut Encoder, p: &Place, n_extra: usize, mut extra: impl FnMut(&mut Encoder)) {
    let mut extra = Some(&mut extra);
    e.dict(3 + usize::from(n_extra > 0), |e, k| match k {
        0 => {
            e.str("query");
            e.str(&p.file);
        }
        1 => {
            e.str("northing");
            e.float(p.position.northing_m);
        }
        2 => {
            e.str("easting");
            e.float(p.position.easting_m);
        }
        _ => {
            if let Some(f) = extra.take() {
                f(e)
            }
        }
    });
}

impl TrainingQueries {
    /// Reads the official training pickle (dict int -> `{"query", "positives", "negatives"}`).
    /// Positions are `0.0` unless the rows carry `"northing"`/`"easting"` (see the module doc).
    /// Every positive/negative index must be a row of the table.
    pub fn read_official(path: &Path) -> Result<TrainingQueries, DataError> {
        let value = pickle::read(path)?;
        Self::from_official_value(path, &value)
    }

    /// [`TrainingQueries::read_official`] on an already parsed pickle.
    pub fn from_official_value(path: &Path, value: &Value) -> Result<TrainingQueries, DataError> {
        let rows = rows(path, "top level", value)?;
        let n = rows.len();
        let mut tuples = Vec::with_capacity(n);
        for (i, row) in rows.into_iter().enumerate() {
            let loc = format!("key {i}");
            let position = |key: &str| -> Result<f64, DataError> {
                match row.get(key) {
                    Some(_) => float_field(path, &loc, row, key),
                    None => Ok(0.0),
                }
            };
            let place = Place::new(
                str_field(path, &loc, row, "query")?,
                Position::new(position("northing")?, position("easting")?),
            );
            let positives = index_list(
                path,
                &loc,
                field(path, &loc, row, "positives")?,
                "\"positives\"",
            )?;
            let negatives = index_list(
                path,
                &loc,
                field(path, &loc, row, "negatives")?,
                "\"negatives\"",
            )?;
            if let Some(&bad) = positives.iter().chain(&negatives).find(|&&j| j >= n) {
                return Err(shape_err(
                    path,
                    &loc,
                    format!("index {bad} but the table has {n} rows"),
                ));
            }
            tuples.push(TrainingTuple {
                place,
                positives,
                negatives,
            });
        }
        Ok(TrainingQueries { tuples })
    }

    /// The training pickle's bytes (keys ascending, the three official keys per row).
    pub fn official_bytes(&self) -> Vec<u8> {
        let mut enc = Encoder::new(Vec::new());
        enc.dict(self.tuples.len(), |e, i| {
            let t = &self.tuples[i];
            e.int(i as i64);
            e.dict(3, |e, k| match k {
                0 => {
                    e.str("query");
                    e.str(&t.place.file);
                }
                1 => {
                    e.str("positives");
                    e.int_list(&t.positives);
                }
                _ => {
                    e.str("negatives");
                    e.int_list(&t.negatives);
                }
            });
        });
        enc.finish()
    }

    /// Writes the official training pickle atomically.
    pub fn write_official(&self, path: &Path) -> Result<(), DataError> {
        crate::atomic::write_atomic(path, &self.official_bytes())
    }
}
