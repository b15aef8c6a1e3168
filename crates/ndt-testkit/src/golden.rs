//! Paths of the shared golden files (`crates/ndt-testkit/data/`, copies of
//! `../shared/golden`) and of the repository's committed model, plus a loader for the official
//! cell files. The script or source that made each file is named beside it (`data/README.md`).

use std::path::{Path, PathBuf};

/// `crates/ndt-testkit/data/`: every shared golden file.
pub fn data_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("data")
}

/// A file of [`data_dir`] by name.
pub fn golden(name: &str) -> PathBuf {
    data_dir().join(name)
}

/// The official small PyTorch checkpoint (`official_small.pth.tar`, 64 cells, 8 clusters,
/// 32-d output).
pub fn official_small_checkpoint() -> PathBuf {
    golden("official_small.pth.tar")
}

/// The official small model's config as its script wrote it (`official_small_config.json`).
pub fn official_small_config() -> PathBuf {
    golden("official_small_config.json")
}

/// The tensors the official small model produced (`official_small_reference.safetensors`:
/// `input_raw` [3, 64, 12], intermediates, eval and train descriptors, loss values).
pub fn official_small_reference() -> PathBuf {
    golden("official_small_reference.safetensors")
}

/// Official cell file `i` (0, 1 or 2) of the reference input: `cells_{i}_ndt.bin`, raw
/// float64 64 x 12 (mean, covariance row-major, unscaled).
pub fn official_cells(i: usize) -> PathBuf {
    golden(&format!("cells_{i}_ndt.bin"))
}

/// The official full-size model's `state_dict` names, shapes and dtypes, one per line
/// (`official_full_state_dict_shapes.txt`, tab-separated).
pub fn official_full_state_dict_shapes() -> PathBuf {
    golden("official_full_state_dict_shapes.txt")
}

/// The recall golden folder (`recall/`): official-shape evaluation pickles, per-run
/// descriptors and the official `evaluate.py` output (`expected_recall.json`).
pub fn recall_dir() -> PathBuf {
    golden("recall")
}

/// The truncated Smooth-AP golden values (`smoothap_reference.safetensors`, float64): cases
/// `euclid`, `cosine`, `euclid_margin`, `few_pos`, each with `<case>.{embeddings, positives,
/// negatives, loss, grad}`.
pub fn smoothap_reference() -> PathBuf {
    golden("smoothap_reference.safetensors")
}

/// The repository root.
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The committed model, `data/models/small.safetensors` (`NetConfig::small()`, 1000 cells).
pub fn committed_model() -> PathBuf {
    repo_root().join("data/models/small.safetensors")
}

/// The committed metric-lidar model, `data/models/small_metric.safetensors`.
pub fn committed_metric_model() -> PathBuf {
    repo_root().join("data/models/small_metric.safetensors")
}

/// Reads an official cell file (raw little-endian float64, 12 per cell) into its values;
/// an error names the file and the problem. Independent of `ndt-data`'s reader, so tests of
/// that reader and of the network can both use it.
pub fn read_official_cells(path: &Path) -> Result<Vec<f64>, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    if bytes.len() % (12 * 8) != 0 {
        return Err(format!(
            "{}: {} bytes is not a whole number of 12 float64 cells",
            path.display(),
            bytes.len()
        ));
    }
    Ok(bytes
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
        .collect())
}
