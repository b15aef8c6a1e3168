//! The Oxford RobotCar benchmark (oxford.md): layouts, run lists, the train/test split, the
//! training tuples and evaluation sets, NDT cells for every submap, and dense submaps from raw
//! RobotCar runs. [`prepare`] does it all (driven by `cargo xtask prepare-oxford`); [`Prepared`]
//! reads the result.
//!
//! # Inputs
//! - A PointNetVLAD `benchmark_datasets/` folder ([`BenchmarkLayout`]): `oxford/<run>/` with
//!   `pointcloud_locations_20m_10overlap.csv` + `pointcloud_20m_10overlap/<ts>.bin` (training)
//!   and `pointcloud_locations_20m.csv` + `pointcloud_20m/<ts>.bin` (testing); optionally the
//!   official NDT cells `output_files_2k/cloud_<row>_ndt.bin` and `output_files_2k_20/...`. A
//!   "dense" layout is the same with clouds in metres.
//! - Or a raw RobotCar root ([`raw`]): `<run>/lms_front/<ts>.bin`, `lms_front.timestamps`,
//!   `gps/ins.csv`; dense submaps are built into `<out>/dense/` in the layout above.
//!
//! # Semantics (official scripts, see each module)
//! Runs: the sorted folder list; [`RunSelection`] picks them by name or index (PointNetVLAD's 23
//! runs are 0-based indices, NDT-Transformer's 22 are 1-based in its code: see [`runs`]).
//! Test regions: four 300 m squares, strict inequalities ([`in_test_region`]). Training rows:
//! the selected runs' training rows in sorted run order minus those in the regions; positives
//! `d <= 10 m` (self excluded), negatives `d > 50 m` ([`training_set`]). Evaluation: database =
//! every test row of a run, queries = its rows in the regions, true neighbours `d <= 25 m` in every
//! other run ([`eval_sets`]). `<=` because the official sklearn `query_radius` includes the
//! boundary; our lists are ascending (official negatives are shuffled, neighbours in tree order).
//!
//! # The prepared directory (`--out`), [`MANIFEST_VERSION`] 1
//! ```text
//! PREPARED/
//!   manifest.json       Manifest: inputs, settings (sampler config, policies), crate version,
//!                       counts, skipped items with reasons. Written LAST: its presence means done.
//!   training.json       TrainingSet (own versioned JSON: places, positives, near-lists)
//!   evaluation.json     EvalSets (own versioned JSON: run names, databases, queries)
//!   pickles/oxford_evaluation_database.pickle, pickles/oxford_evaluation_query.pickle
//!   pickles/training_queries_baseline.pickle     (only with --training-pickle)
//!   cells/oxford/<run>/<pointcloud_20m[_10overlap]>/<ts>.ndt   sampled cells (own .ndt format)
//!   dense/oxford/<run>/...                       dense layout built from raw runs (--raw)
//!   cache/training.bincode, cache/evaluation.bincode   bincode copies of the two JSON files,
//!                       written on the first load, used only while they match the JSON bytes
//! ```
//! With official cells nothing is copied: the manifest's [`CellsLocation::InPlace`] points at the
//! benchmark root and the places are named `oxford/<run>/output_files_2k/cloud_<row>_ndt.bin`.
//! [`Prepared::open`] checks the manifest; [`Prepared::training_set`], [`Prepared::eval_sets`] and
//! [`Prepared::load_cells`] (one place's `[N, 12]` cells) read the rest.
//!
//! # Invariants
//! Every file is written atomically (temp file + rename); an error leaves no sets and no
//! manifest (finished cell files stay and are reused). A cell file is reused only if it records
//! the same place and sampler config; a directory prepared with other settings is refused. Under
//! [`BadInput::Skip`] a bad item is left out of the sets and listed in `manifest.skipped`.
//! Outputs are deterministic (sorted runs and lists, seeded RANSAC, no hash-map order).

mod cache;
mod cellfiles;
mod cells;
mod eval_sets;
mod layout;
mod manifest;
mod neighbours;
mod official;
mod pipeline;
mod prepared;
pub mod raw;
mod regions;
mod report;
pub mod runs;
mod spellings;
mod tuples;

pub use cache::{CACHE_DIR, CacheOutcome, cache_path, load as load_cached};
pub use cells::{CellJob, CellsReport, generate_cells};
pub use eval_sets::{EvalOptions, assign_true_neighbours, eval_sets};
pub use layout::{
    BenchmarkLayout, LOCATIONS_CSV_HEADER, Location, PlaceNaming, SubmapSet, read_locations_csv,
    write_locations_csv,
};
pub use manifest::{
    CellsLocation, CellsMode, Counts, Inputs, MANIFEST_FORMAT, MANIFEST_VERSION, Manifest, Settings,
};
pub use official::{CellCountPolicy, OfficialCellsReport, WrongCount, check_official_cells};
pub use pipeline::{PrepareOptions, PrepareReport, is_prepared, prepare};
pub use prepared::{
    CELLS_DIR, DENSE_DIR, EVALUATION_FILE, MANIFEST_FILE, PICKLES_DIR, Prepared, TRAINING_FILE,
};
pub use regions::{TEST_REGION_CENTRES, TEST_REGION_HALF_WIDTH_M, in_test_region};
pub use report::{BadInput, Skipped, apply_policy};
pub use runs::{
    NDT_EVAL_RUNS_0BASED, OXFORD_BENCHMARK_RUNS, POINTNETVLAD_EVAL_RUN_NAMES,
    POINTNETVLAD_EVAL_RUNS_0BASED, RunSelection,
};
pub use tuples::{RunPlaces, TrainingOptions, training_set};
