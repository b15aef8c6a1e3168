//! The metrics file of a run: JSON lines, one [`StepRecord`] per step and one [`EpochRecord`]
//! per epoch (`{"kind": "step", ...}` / `{"kind": "epoch", ...}`), appended and flushed as they
//! happen so a run can be watched with `tail -f`.

use std::io::Write;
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
///
/// The one exception is the signature of an interrupted append (a kill while
/// [`MetricsWriter::write`] was writing): a last line without its newline that does not parse is
/// ignored. A last line without its newline that parses is a whole record and is kept; a
/// malformed line anywhere else is an error.
pub fn read_metrics(path: &Path) -> Result<Vec<Record>> {
    let bytes = std::fs::read(path).map_err(|e| TrainError::io(path, e))?;
    let bad = |message: String| TrainError::Metrics {
        path: path.to_path_buf(),
        message,
    };
    let mut out = Vec::new();
    let mut lines = bytes.split(|&b| b == b'\n').enumerate().peekable();
    while let Some((i, line)) = lines.next() {
        // `split` yields one piece after the last newline: the unterminated tail (empty when
        // the file ends with a newline).
        let unterminated = lines.peek().is_none();
        let parsed = std::str::from_utf8(line)
            .map_err(|e| e.to_string())
            .and_then(|text| {
                if text.trim().is_empty() {
                    Ok(None)
                } else {
                    serde_json::from_str::<Record>(text)
                        .map(Some)
                        .map_err(|e| e.to_string())
                }
            });
        match parsed {
            Ok(Some(r)) => out.push(r),
            Ok(None) => {}
            Err(_) if unterminated => {} // an append cut short by a kill
            Err(e) => return Err(bad(format!("line {}: {e}", i + 1))),
        }
    }
    Ok(out)
}

/// After a resume from the state `(epoch, global_step)`: keeps only the records that the
/// checkpoint covers (steps up to `global_step`, epochs before `epoch`), so the file has no
/// duplicates, and drops a last line cut short by a kill (see [`read_metrics`]). A missing file
/// is left missing. Atomic.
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

#[cfg(test)]
mod tests {
    use super::*;

    fn step(global_step: usize, loss: f64) -> Record {
        Record::Step(StepRecord {
            epoch: 0,
            step: global_step - 1,
            global_step,
            loss,
            lr: 1e-3,
            tuples: 1,
            hard_negatives: 0,
            step_s: 0.5,
            wait_s: 0.0,
            elapsed_s: global_step as f64,
        })
    }

    fn line(r: &Record) -> String {
        let mut s = serde_json::to_string(r).expect("serialises");
        s.push('\n');
        s
    }

    /// Every prefix of a last line (a kill at any byte of the append) reads as the records
    /// before it; the full line without its newline is a whole record; a resume truncation of
    /// such a file keeps exactly the records the checkpoint covers, each on a whole line.
    #[test]
    fn a_last_line_cut_at_any_byte_is_an_interrupted_append() -> Result<()> {
        let dir = tempfile::tempdir().map_err(|e| TrainError::io(Path::new("tmp"), e))?;
        let path = dir.path().join("metrics.jsonl");
        let records: Vec<Record> = (1..=3).map(|g| step(g, 1.0 / g as f64)).collect();
        let head: String = records[..2].iter().map(line).collect();
        let last = line(&records[2]);
        let body = last.trim_end_matches('\n');
        for cut in 0..=body.len() {
            std::fs::write(&path, format!("{head}{}", &body[..cut]))
                .map_err(|e| TrainError::io(&path, e))?;
            let read = read_metrics(&path)?;
            let want = if cut == body.len() { 3 } else { 2 };
            assert_eq!(read, records[..want].to_vec(), "cut at byte {cut}");
        }
        // Resume from a checkpoint at global step 1: the torn tail and step 2 go.
        std::fs::write(&path, format!("{head}{}", &body[..body.len() / 2]))
            .map_err(|e| TrainError::io(&path, e))?;
        truncate_for_resume(&path, 0, 1)?;
        let text = std::fs::read_to_string(&path).map_err(|e| TrainError::io(&path, e))?;
        assert_eq!(text, line(&records[0]));
        Ok(())
    }

    /// A malformed line that is not the unterminated last one stays an error naming its line.
    #[test]
    fn a_malformed_line_elsewhere_is_an_error_naming_it() -> Result<()> {
        let dir = tempfile::tempdir().map_err(|e| TrainError::io(Path::new("tmp"), e))?;
        let path = dir.path().join("metrics.jsonl");
        let good = line(&step(1, 0.5));
        for (text, line_no) in [
            (format!("{good}{{\"kind\": \"st\n{good}"), 2),
            (format!("{good}not json\n"), 2),
            (format!("garbage\n{good}"), 1),
        ] {
            std::fs::write(&path, &text).map_err(|e| TrainError::io(&path, e))?;
            let err = read_metrics(&path).expect_err(&text).to_string();
            assert!(
                err.contains(&format!("line {line_no}:")) && err.contains("metrics.jsonl"),
                "{err}"
            );
            assert!(truncate_for_resume(&path, 0, 1).is_err());
        }
        Ok(())
    }
}
