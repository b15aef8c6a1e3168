//! The Oxford RobotCar benchmark (oxford.md): layouts, run lists, the train/test split, the
//! training tuples and evaluation sets, NDT cells for every submap, and dense submaps from raw
//! RobotCar runs.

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
mod runs;
mod tuples;

pub use cells::{CellJob, CellsReport, generate_cells};
pub use eval_sets::{EvalOptions, assign_true_neighbours, eval_sets};
pub use layout::{
    BenchmarkLayout, Location, PlaceNaming, SubmapSet, read_locations_csv, write_locations_csv,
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
