//! `manifest.json` of a prepared benchmark: inputs, settings, versions, counts, what was skipped.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use ndt_sample::SamplerConfig;

use crate::DataError;
use crate::oxford::eval_sets::EvalOptions;
use crate::oxford::layout::PlaceNaming;
use crate::oxford::official::{CellCountPolicy, WrongCount};
use crate::oxford::raw::{DenseSubmapConfig, Extrinsics};
use crate::oxford::report::{BadInput, Skipped};
use crate::oxford::tuples::TrainingOptions;

/// Format name in `manifest.json`.
pub const MANIFEST_FORMAT: &str = "ndt-data/oxford-prepared";
/// Version of the prepared layout and its manifest.
pub const MANIFEST_VERSION: u32 = 1;

/// Where the cells come from.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CellsMode {
    /// Official NDT-Transformer files in the benchmark root, used as they are.
    Official,
    /// Sampled with `ndt-sample` (paper config) from dense submaps in metres (a dense layout, or
    /// one built from raw runs).
    #[default]
    Dense,
    /// Sampled with `ndt-sample` (PointNetVLAD preset) from the normalised benchmark clouds.
    Benchmark,
}

/// Where a place's cell file lives.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum CellsLocation {
    /// `root / place.file` (the official files, not copied).
    InPlace {
        /// The benchmark root.
        root: PathBuf,
    },
    /// `<prepared dir> / dir / place.file` with `.bin` replaced by `.ndt` (own cell format).
    Prepared {
        /// Folder relative to the prepared directory (`cells`).
        dir: String,
    },
}

/// Inputs of a preparation.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Inputs {
    /// The benchmark layout the sets and clouds were read from (the dense layout built from raw
    /// runs when `raw_root` is set).
    pub benchmark_root: PathBuf,
    /// The raw RobotCar root, when dense submaps were built from it.
    pub raw_root: Option<PathBuf>,
    /// Runs of the training set, in row order.
    pub training_runs: Vec<String>,
    /// Evaluation runs, in set order.
    pub eval_runs: Vec<String>,
}

/// Every setting that shaped the output.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Settings {
    /// Cells source.
    pub cells: CellsMode,
    /// How places are named in the sets.
    pub naming: PlaceNaming,
    /// Training tuple options.
    pub training: TrainingOptions,
    /// Evaluation set options.
    pub eval: EvalOptions,
    /// The sampler config (sampled modes).
    pub sampler: Option<SamplerConfig>,
    /// Dense submap config and extrinsics (raw input).
    pub dense: Option<(DenseSubmapConfig, Extrinsics)>,
    /// Bad-input policy.
    pub bad_input: BadInput,
    /// Policy for official files with N != `expected_cells`.
    pub cell_count: CellCountPolicy,
    /// Expected cells per file (2000).
    pub expected_cells: usize,
}

/// The counts the paper reports, and the work done.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Counts {
    /// Training rows (submaps outside the test regions of the training runs).
    pub training_submaps: usize,
    /// Database submaps over all evaluation runs.
    pub test_submaps: usize,
    /// Queries over all evaluation runs.
    pub queries: usize,
    /// Queries per evaluation run.
    pub queries_per_run: BTreeMap<String, usize>,
    /// Database submaps per evaluation run.
    pub database_per_run: BTreeMap<String, usize>,
    /// Dense submaps built from raw runs.
    pub dense_submaps: usize,
    /// Cell files written by the last run.
    pub cells_written: usize,
    /// Cell files found complete and reused by the last run.
    pub cells_reused: usize,
    /// Official cell files accepted.
    pub cells_official: usize,
    /// Official cell files with an unexpected N.
    pub cells_wrong_count: Vec<WrongCount>,
    /// Items skipped.
    pub skipped: usize,
}

/// `manifest.json`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Manifest {
    /// [`MANIFEST_FORMAT`].
    pub format: String,
    /// [`MANIFEST_VERSION`].
    pub version: u32,
    /// `ndt-data` version that wrote it.
    pub crate_version: String,
    /// Inputs.
    pub inputs: Inputs,
    /// Settings.
    pub settings: Settings,
    /// Where the cells are.
    pub cells: CellsLocation,
    /// Counts.
    pub counts: Counts,
    /// Everything left out, with reasons, in processing order.
    pub skipped: Vec<Skipped>,
}

impl Manifest {
    /// Writes it atomically as pretty JSON.
    pub fn write(&self, path: &Path) -> Result<(), DataError> {
        crate::atomic::write_atomic_with(path, |w| {
            serde_json::to_writer_pretty(&mut *w, self).map_err(std::io::Error::other)?;
            w.write_all(b"\n")
        })
    }

    /// Reads and checks format and version.
    pub fn read(path: &Path) -> Result<Self, DataError> {
        let fmt = |message: String| DataError::Format {
            path: path.to_path_buf(),
            message,
        };
        let file = std::fs::File::open(path).map_err(|source| DataError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let m: Self = serde_json::from_reader(std::io::BufReader::new(file))
            .map_err(|e| fmt(format!("not a prepared-benchmark manifest: {e}")))?;
        if m.format != MANIFEST_FORMAT || m.version != MANIFEST_VERSION {
            return Err(fmt(format!(
                "format {:?} version {} is not {MANIFEST_FORMAT:?} version {MANIFEST_VERSION}",
                m.format, m.version
            )));
        }
        Ok(m)
    }
}
