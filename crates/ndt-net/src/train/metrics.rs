//! The metrics file of a run: JSON lines, one [`StepRecord`] per step and one [`EpochRecord`]
//! per epoch (`{"kind": "step", ...}` / `{"kind": "epoch", ...}`), appended and flushed as they
//! happen so a run can be watched with `tail -f`.

use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::error::{Result, TrainError};

/// One optimiser step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepRecord {
    /// 0-based epoch.
    pub epoch: usize,
    /// 0-based step within the epoch.
    pub step: usize,
    /// Steps done over the run, this one included.
    pub global_step: usize,
    /// Loss of the step.
    pub loss: f64,
    /// Learning rate used.
    pub lr: f64,
    /// Query tuples in the step.
    pub tuples: usize,
    /// Hard negatives in the step.
    pub hard_negatives: usize,
    /// Wall time of the step (forward, backward, update), seconds.
    pub step_s: f64,
    /// Time the step waited for its batch (0 when prefetching keeps up), seconds.
    pub wait_s: f64,
    /// Training wall time of the run so far, seconds.
    pub elapsed_s: f64,
}

/// One epoch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpochRecord {
    /// 0-based epoch.
    pub epoch: usize,
    /// Steps done over the run at the end of the epoch.
    pub global_step: usize,
    /// Mean step loss of the epoch.
    pub mean_loss: f64,
    /// Learning rate of the epoch.
    pub lr: f64,
    /// Steps of the epoch.
    pub steps: usize,
    /// Queries skipped for too few positives.
    pub skipped_few_positives: usize,
    /// Queries skipped for too few negatives.
    pub skipped_few_negatives: usize,
    /// Steps skipped because no tuple could be made.
    pub empty_steps: usize,
    /// Validation AR@1 (%), when validated.
    pub recall_at_1: Option<f64>,
    /// Validation AR@1% (%), when validated.
    pub recall_at_1_percent: Option<f64>,
    /// Seconds spent validating.
    pub validation_s: f64,
    /// Training wall time of the run so far, seconds.
    pub elapsed_s: f64,
}

/// A line of the metrics file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Record {
    /// A step.
    Step(StepRecord),
    /// An epoch.
    Epoch(EpochRecord),
}

/// Appends records to a JSON-lines file.
#[derive(Debug)]
pub struct MetricsWriter {
    path: PathBuf,
    file: std::fs::File,
}

impl MetricsWriter {
    /// Opens `path` for appending (created if missing).
    pub fn append(path: &Path) -> Result<Self> {
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(|e| TrainError::io(path, e))?;
        Ok(Self {
            path: path.to_path_buf(),
            file,
        })
    }

    /// Writes one record as a line and flushes it.
    pub fn write(&mut self, record: &Record) -> Result<()> {
        let mut line = serde_json::to_string(record).map_err(|e| TrainError::Metrics {
            path: self.path.clone(),
            message: e.to_string(),
        })?;
        line.push('\n');
        self.file
            .write_all(line.as_bytes())
            .and_then(|_| self.file.flush())
            .map_err(|e| TrainError::io(&self.path, e))
    }
}

/// Reads every record of a metrics file; a malformed line is an error naming its line number.
pub fn read_metrics(path: &Path) -> Result<Vec<Record>> {
    let file = std::fs::File::open(path).map_err(|e| TrainError::io(path, e))?;
    let mut out = Vec::new();
    for (i, line) in std::io::BufReader::new(file).lines().enumerate() {
        let line = line.map_err(|e| TrainError::io(path, e))?;
        if line.trim().is_empty() {
            continue;
        }
        let r: Record = serde_json::from_str(&line).map_err(|e| TrainError::Metrics {
            path: path.to_path_buf(),
            message: format!("line {}: {e}", i + 1),
        })?;
        out.push(r);
    }
    Ok(out)
}

/// After a resume from the state `(epoch, global_step)`: keeps only the records that the
/// checkpoint covers (steps up to `global_step`, epochs before `epoch`), so the file has no
/// duplicates. A missing file is left missing. Atomic.
pub fn truncate_for_resume(path: &Path, epoch: usize, global_step: usize) -> Result<()> {
    if !path.exists() {
        return Ok(());
    }
    let keep: Vec<Record> = read_metrics(path)?
        .into_iter()
        .filter(|r| match r {
            Record::Step(s) => s.global_step <= global_step,
            Record::Epoch(e) => e.epoch < epoch,
        })
        .collect();
    let mut text = String::new();
    for r in &keep {
        text.push_str(&serde_json::to_string(r).map_err(|e| TrainError::Metrics {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?);
        text.push('\n');
    }
    super::checkpoint::write_atomic(path, text.as_bytes())
}
