//! NDT cells for every submap with `ndt-sample`, in parallel (rayon) with a progress bar.
//!
//! Resumable: a job whose cell file exists and records the same place and sampler config is not
//! redone (every write is atomic, so an existing file is complete). Under [`BadInput::Error`] the first failure stops the remaining jobs and the
//! failure of the lowest job index is returned (deterministic); under [`BadInput::Skip`] each
//! failure becomes a [`Skipped`] entry, in job order.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use ndt_sample::{SamplerConfig, sample_cells};
use rayon::prelude::*;

use super::cellfiles::write_sampled;
use crate::DataError;
use crate::cell_io::read_cell_file;
use crate::oxford::report::{BadInput, Skipped};

/// One submap to turn into cells.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CellJob {
    /// The place's relative path (as in the sets).
    pub place: String,
    /// The submap cloud (float64 `x, y, z` `.bin`).
    pub cloud: PathBuf,
    /// Where its cells go.
    pub cells: PathBuf,
}

/// What a run of [`generate_cells`] did.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CellsReport {
    /// Cell files written by this run.
    pub written: usize,
    /// Jobs whose cell file already existed (resumed).
    pub reused: usize,
    /// Jobs that failed (under [`BadInput::Skip`]).
    pub failed: Vec<Skipped>,
    /// Wall time of the run, seconds.
    pub elapsed_s: f64,
}

enum Outcome {
    Written,
    Reused,
    Failed(DataError),
    NotRun,
}

fn run_job(job: &CellJob, sampler: &SamplerConfig) -> Result<Outcome, DataError> {
    if job.cells.is_file() && is_current(job, sampler) {
        return Ok(Outcome::Reused);
    }
    let cloud = crate::cloud_io::read_pointnetvlad_bin(&job.cloud)?;
    let sampled = sample_cells(&cloud, sampler).map_err(|e| DataError::Format {
        path: job.cloud.clone(),
        message: format!("cannot sample NDT cells: {e}"),
    })?;
    write_sampled(&job.cells, sampled, sampler, &job.place)?;
    Ok(Outcome::Written)
}

/// True if the existing cell file of `job` was made from the same place with the same sampler
/// config (an unreadable or different file is redone).
fn is_current(job: &CellJob, sampler: &SamplerConfig) -> bool {
    read_cell_file(&job.cells).is_ok_and(|f| {
        f.sampler.as_ref() == Some(sampler) && f.source.as_deref() == Some(job.place.as_str())
    })
}

/// Runs every job on the current rayon pool (use `ThreadPool::install` to bound the threads).
pub fn generate_cells(
    jobs: &[CellJob],
    sampler: &SamplerConfig,
    policy: BadInput,
    progress: bool,
) -> Result<CellsReport, DataError> {
    let start = Instant::now();
    let bar = if progress {
        let bar = indicatif::ProgressBar::new(jobs.len() as u64);
        if let Ok(style) = indicatif::ProgressStyle::with_template(
            "cells {bar:40} {pos}/{len} [{elapsed_precise} < {eta_precise}] {per_sec}",
        ) {
            bar.set_style(style);
        }
        bar
    } else {
        indicatif::ProgressBar::hidden()
    };
    let abort = AtomicBool::new(false);
    let outcomes: Vec<Outcome> = jobs
        .par_iter()
        .map(|job| {
            if abort.load(Ordering::Relaxed) {
                return Outcome::NotRun;
            }
            let outcome = run_job(job, sampler).unwrap_or_else(Outcome::Failed);
            if matches!(outcome, Outcome::Failed(_)) && policy == BadInput::Error {
                abort.store(true, Ordering::Relaxed);
            }
            bar.inc(1);
            outcome
        })
        .collect();
    bar.finish_and_clear();
    let mut report = CellsReport::default();
    for (job, outcome) in jobs.iter().zip(outcomes) {
        match outcome {
            Outcome::Written => report.written += 1,
            Outcome::Reused => report.reused += 1,
            Outcome::Failed(e) => match policy {
                BadInput::Error => return Err(e),
                BadInput::Skip => report.failed.push(Skipped::from_error(&job.cloud, &e)),
            },
            Outcome::NotRun => {}
        }
    }
    report.elapsed_s = start.elapsed().as_secs_f64();
    Ok(report)
}
