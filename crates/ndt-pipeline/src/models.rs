//! The committed default models (`data/models/`) and where a program finds them: the model
//! for normalised benchmark clouds (`small.safetensors`, PointNetVLAD layout, what the demo
//! evaluates) and the metric-lidar model (`small_metric.safetensors`, the paper's 0.8 m cells of
//! clouds in metres). `ndt locate` and `ndt loop-closure` take the one that fits their input
//! when no `--weights` is given.
//!
//! Search order ([`DefaultModel::search_dirs`]): `$NDT_MODELS_DIR` alone when it is set (an
//! explicit choice, so a missing file there is an error rather than a silent fallback); else
//! `models/` beside the executable, `../share/ndt-transformer/models/` from the executable's
//! folder (an installed layout), and the source tree's `data/models/` this crate was built
//! from (a `cargo` build or `cargo install --path`).

use std::path::{Path, PathBuf};

use ndt_sample::SamplerPreset;

use crate::{PipelineError, Result};

/// The environment variable naming the one folder to take default models from.
pub const MODELS_DIR_ENV: &str = "NDT_MODELS_DIR";

/// Which committed model.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DefaultModel {
    /// `small.safetensors`: normalised benchmark clouds (PointNetVLAD layout, `[-1, 1]`, 4096
    /// points), cells from the PointNetVLAD sampler preset.
    Benchmark,
    /// `small_metric.safetensors`: clouds in metres (dense submaps, lidar scans), the paper's
    /// 0.8 m cells.
    Metric,
}

impl DefaultModel {
    /// The model's file name under `data/models/`.
    pub fn file_name(self) -> &'static str {
        match self {
            DefaultModel::Benchmark => "small.safetensors",
            DefaultModel::Metric => "small_metric.safetensors",
        }
    }

    /// What the model is for, in words (for messages).
    pub fn describe(self) -> &'static str {
        match self {
            DefaultModel::Benchmark => "the model for normalised benchmark clouds",
            DefaultModel::Metric => "the metric-lidar model",
        }
    }

    /// The model for clouds that the sampler `preset` is made for: the metric model for the
    /// paper's (clouds in metres), the benchmark model for PointNetVLAD's (normalised clouds).
    pub fn for_preset(preset: SamplerPreset) -> Self {
        match preset {
            SamplerPreset::Paper => DefaultModel::Metric,
            SamplerPreset::Pointnetvlad => DefaultModel::Benchmark,
        }
    }

    /// The folders searched, in order (see the module docs).
    pub fn search_dirs() -> Vec<PathBuf> {
        if let Some(dir) = std::env::var_os(MODELS_DIR_ENV) {
            return vec![PathBuf::from(dir)];
        }
        let mut dirs = Vec::new();
        if let Some(exe_dir) = std::env::current_exe()
            .ok()
            .and_then(|p| p.parent().map(Path::to_path_buf))
        {
            dirs.push(exe_dir.join("models"));
            dirs.push(exe_dir.join("../share/ndt-transformer/models"));
        }
        dirs.push(Path::new(env!("CARGO_MANIFEST_DIR")).join("../../data/models"));
        dirs
    }

    /// The first existing file of this model in [`search_dirs`](Self::search_dirs), or an
    /// error naming every place looked at.
    pub fn find(self) -> Result<PathBuf> {
        let dirs = Self::search_dirs();
        find_in(self, &dirs)
    }
}

fn find_in(model: DefaultModel, dirs: &[PathBuf]) -> Result<PathBuf> {
    if let Some(path) = dirs
        .iter()
        .map(|d| d.join(model.file_name()))
        .find(|p| p.is_file())
    {
        return Ok(path);
    }
    let looked: Vec<String> = dirs.iter().map(|d| d.display().to_string()).collect();
    Err(PipelineError::Invalid(format!(
        "no --weights given and {} ({}) is not in {}{}: give --weights FILE, or set \
         {MODELS_DIR_ENV} to the folder that holds it",
        model.describe(),
        model.file_name(),
        looked.join(", "),
        if std::env::var_os(MODELS_DIR_ENV).is_some() {
            format!(" (from {MODELS_DIR_ENV})")
        } else {
            String::new()
        }
    )))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_source_tree_holds_both_models_and_presets_pick_them() -> Result<()> {
        let source = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../data/models");
        for model in [DefaultModel::Benchmark, DefaultModel::Metric] {
            let found = find_in(model, std::slice::from_ref(&source))?;
            assert_eq!(found, source.join(model.file_name()));
        }
        assert_eq!(
            DefaultModel::for_preset(SamplerPreset::Paper),
            DefaultModel::Metric
        );
        assert_eq!(
            DefaultModel::for_preset(SamplerPreset::Pointnetvlad),
            DefaultModel::Benchmark
        );
        Ok(())
    }

    #[test]
    fn the_first_folder_holding_the_file_wins_and_a_miss_names_every_folder() -> Result<()> {
        let a = tempfile::tempdir().map_err(|e| PipelineError::Invalid(e.to_string()))?;
        let b = tempfile::tempdir().map_err(|e| PipelineError::Invalid(e.to_string()))?;
        let dirs = vec![a.path().to_path_buf(), b.path().to_path_buf()];
        std::fs::write(b.path().join("small_metric.safetensors"), b"x")
            .map_err(|e| PipelineError::Invalid(e.to_string()))?;
        assert_eq!(
            find_in(DefaultModel::Metric, &dirs)?,
            b.path().join("small_metric.safetensors")
        );
        let err = find_in(DefaultModel::Benchmark, &dirs)
            .expect_err("no small.safetensors")
            .to_string();
        for needle in [
            "small.safetensors",
            "--weights",
            MODELS_DIR_ENV,
            &a.path().display().to_string(),
            &b.path().display().to_string(),
        ] {
            assert!(err.contains(needle), "{needle:?} missing: {err}");
        }
        Ok(())
    }
}
