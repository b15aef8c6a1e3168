//! The one error type of `ndt-net`: configuration, input shape, weight files and candle errors.

use std::path::PathBuf;

/// A tensor whose shape in a weight file differs from the one the [`crate::NetConfig`] needs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MisShaped {
    /// Tensor name (official `state_dict` name, without a `module.` prefix).
    pub name: String,
    /// Shape the model expects.
    pub expected: Vec<usize>,
    /// Shape found in the file.
    pub found: Vec<usize>,
}

/// Every error `ndt-net` returns.
#[derive(Debug, thiserror::Error)]
pub enum NetError {
    /// A [`crate::NetConfig`] that cannot describe a network.
    #[error("invalid network config: {0}")]
    InvalidConfig(String),
    /// Input of the wrong length or shape.
    #[error("invalid network input: {0}")]
    InvalidInput(String),
    /// A cloud whose cell count is not the network's (or the batch's) `n_cells`.
    #[error(
        "cloud {cloud}: {found} cells, but the network expects {expected} (cells sampled for \
         another network, or weights of another cell count?)"
    )]
    CellCount {
        /// Index of the cloud in its batch.
        cloud: usize,
        /// Cells the cloud holds.
        found: usize,
        /// Cells the network (or batch) takes.
        expected: usize,
    },
    /// A weight file does not match the model: lists every missing, unexpected and mis-shaped
    /// tensor by name.
    #[error("{}", fmt_mismatch(path, missing, unexpected, mis_shaped))]
    WeightMismatch {
        /// The weight file.
        path: PathBuf,
        /// Tensors the model needs that the file lacks.
        missing: Vec<String>,
        /// Tensors in the file that the model does not know.
        unexpected: Vec<String>,
        /// Tensors present with the wrong shape.
        mis_shaped: Vec<MisShaped>,
    },
    /// A weight file that stores no network config and does not fit the config tried in its
    /// place (the paper's): the caller must say which config the weights are for.
    #[error(
        "{path}: the file stores no network config, so the {tried} config was tried and the \
         weights do not fit it; pass the network config (--net-config paper|small|official-small \
         or a NetConfig JSON on the command line); {mismatch}"
    )]
    NoStoredConfig {
        /// The weight file.
        path: PathBuf,
        /// The config tried (a preset name).
        tried: String,
        /// Why the weights do not fit that config: a [`NetError::WeightMismatch`], or a
        /// [`NetError::TooSmallForConfig`] when the file is too small to be checked tensor by
        /// tensor.
        mismatch: Box<NetError>,
    },
    /// A weight file too small to hold the parameters of the config it is loaded with (at 2
    /// bytes each at the least): refused before the network is built, so a small file never
    /// costs the allocation of a large network.
    #[error(
        "{path}: the weights do not match the network config ({config}): it has at least \
         {min_parameters} parameters, more than the file's {bytes} bytes hold"
    )]
    TooSmallForConfig {
        /// The weight file.
        path: PathBuf,
        /// The config's sizes, e.g. `d_model 256, feed_forward 1024, ...`.
        config: String,
        /// [`crate::NetConfig::min_parameters`] of that config.
        min_parameters: u128,
        /// The file's length.
        bytes: u64,
    },
    /// A PyTorch file in the legacy (pre-1.6, non-zip) serialisation, which candle cannot read.
    #[error(
        "{path}: legacy (non-zip) PyTorch serialisation is not supported; re-save it with a \
         current torch, e.g. `torch.save(torch.load(p), p2)` (torch >= 1.6 writes the zip format)"
    )]
    LegacyTorchFormat {
        /// The file.
        path: PathBuf,
    },
    /// A weight file that is neither a PyTorch zip archive nor safetensors, or whose metadata is
    /// unusable.
    #[error("{path}: {reason}")]
    BadWeightFile {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// An IO error on a file.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// An error reading or writing a weight file through candle (pickle or safetensors).
    #[error("{path}: {source}")]
    WeightFile {
        /// The file.
        path: PathBuf,
        /// The underlying candle error.
        source: candle_core::Error,
    },
    /// A tensor-level error inside the network (device, shape or kernel failure).
    #[error("tensor error: {0}")]
    Candle(#[from] candle_core::Error),
}

fn fmt_mismatch(
    path: &std::path::Path,
    missing: &[String],
    unexpected: &[String],
    mis_shaped: &[MisShaped],
) -> String {
    let mut s = format!(
        "{}: weights do not match the network config ({} missing, {} unexpected, {} mis-shaped)",
        path.display(),
        missing.len(),
        unexpected.len(),
        mis_shaped.len()
    );
    for m in missing {
        s.push_str(&format!("\n  missing: {m}"));
    }
    for u in unexpected {
        s.push_str(&format!("\n  unexpected: {u}"));
    }
    for m in mis_shaped {
        s.push_str(&format!(
            "\n  mis-shaped: {} expected {:?}, found {:?}",
            m.name, m.expected, m.found
        ));
    }
    s
}
