//! [`Prepared`]: the typed loader of a prepared benchmark directory (layout in the module doc
//! of [`crate::oxford`]).

use std::path::{Path, PathBuf};

use ndt_core::NdtCell;

use super::cache::{self, CacheOutcome};
use super::cellfiles::read_cells;
use crate::DataError;
use crate::oxford::manifest::{CellsLocation, Manifest};
use crate::sets::TrainingSet;
use ndt_places::{EvalSets, Place};

/// `manifest.json`.
pub const MANIFEST_FILE: &str = "manifest.json";
/// The own training set file.
pub const TRAINING_FILE: &str = "training.json";
/// The own evaluation sets file.
pub const EVALUATION_FILE: &str = "evaluation.json";
/// Folder of the official pickles.
pub const PICKLES_DIR: &str = "pickles";
/// Folder of the sampled cells.
pub const CELLS_DIR: &str = "cells";
/// Folder of the dense layout built from raw runs.
pub const DENSE_DIR: &str = "dense";

/// A prepared benchmark directory.
#[derive(Debug, Clone, PartialEq)]
pub struct Prepared {
    dir: PathBuf,
    manifest: Manifest,
}

impl Prepared {
    /// Opens `dir` by reading and checking its manifest (written last, so its presence means the
    /// preparation finished).
    pub fn open(dir: impl Into<PathBuf>) -> Result<Self, DataError> {
        let dir = dir.into();
        let manifest = Manifest::read(&dir.join(MANIFEST_FILE))?;
        Ok(Self { dir, manifest })
    }

    /// The directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The manifest.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// The training set (compact; [`TrainingSet::to_queries`] expands it), through the bincode
    /// cache of `training.json` (`cache/training.bincode`, checked against the JSON's bytes).
    pub fn training_set(&self) -> Result<TrainingSet, DataError> {
        Ok(self.training_set_cached()?.0)
    }

    /// [`Self::training_set`] and whether the cache answered.
    pub fn training_set_cached(&self) -> Result<(TrainingSet, CacheOutcome), DataError> {
        let path = self.dir.join(TRAINING_FILE);
        cache::load(&path, |_| TrainingSet::read_json(&path))
    }

    /// The evaluation sets, through the bincode cache of `evaluation.json` (as
    /// [`Self::training_set`]).
    pub fn eval_sets(&self) -> Result<EvalSets, DataError> {
        Ok(self.eval_sets_cached()?.0)
    }

    /// [`Self::eval_sets`] and whether the cache answered.
    pub fn eval_sets_cached(&self) -> Result<(EvalSets, CacheOutcome), DataError> {
        let path = self.dir.join(EVALUATION_FILE);
        cache::load(&path, |_| Ok(EvalSets::read_json(&path)?))
    }

    /// The cell file of a place of the sets.
    pub fn cells_path(&self, place: &Place) -> PathBuf {
        cells_path(&self.dir, &self.manifest.cells, &place.file)
    }

    /// The cells of a place, `[N, 12]` as stored: raw covariances in the cloud's units (metres for
    /// dense submaps; benchmark units for the normalised clouds and the official files, whose
    /// loader multiplies the covariance by 1000 before the network). N is the sampler's `n_cells`
    /// (2000), or for official files possibly another N under `CellCountPolicy::Keep`.
    pub fn load_cells(&self, place: &Place) -> Result<Vec<NdtCell>, DataError> {
        read_cells(&self.cells_path(place))
    }
}

/// `<dir>/cells/oxford/<run>/<set>/<stem>.ndt` for sampled cells, `<root>/<place>` in place.
pub(crate) fn cells_path(dir: &Path, location: &CellsLocation, place_file: &str) -> PathBuf {
    let join = |base: PathBuf, rel: &str| rel.split('/').fold(base, |p, part| p.join(part));
    match location {
        CellsLocation::InPlace { root } => join(root.clone(), place_file),
        CellsLocation::Prepared { dir: cells } => {
            let stem = place_file.strip_suffix(".bin").unwrap_or(place_file);
            join(dir.join(cells), &format!("{stem}.ndt"))
        }
    }
}
