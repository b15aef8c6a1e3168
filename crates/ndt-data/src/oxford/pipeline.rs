//! [`prepare`]: the whole preparation of `cargo xtask prepare-oxford`, from a benchmark layout
//! (or raw runs) to a prepared directory.
//!
//! Order: (raw runs -> dense layout), read the CSVs of the training and evaluation runs, make or
//! check the cells of every place the sets can use (training rows outside the test regions,
//! every test row of the evaluation runs), drop the places whose input was bad (under
//! `--skip-bad`), build the sets from what is left (none at all is an error), write the sets and
//! pickles, and the manifest LAST. The output directory must not be, hold or lie inside an
//! input folder (refused first). Every file is written atomically; an error leaves no sets and no manifest behind (cell
//! files already written are complete and reused by the next run).

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::time::Instant;

use ndt_sample::SamplerConfig;

use crate::DataError;
use crate::oxford::cells::{CellJob, CellsReport, generate_cells};
use crate::oxford::eval_sets::{EvalOptions, eval_sets};
use crate::oxford::layout::{BenchmarkLayout, Location, PlaceNaming, SubmapSet};
use crate::oxford::manifest::{
    CellsLocation, CellsMode, Counts, Inputs, MANIFEST_FORMAT, MANIFEST_VERSION, Manifest, Settings,
};
use crate::oxford::official::{CellCountPolicy, check_official_cells};
use crate::oxford::prepared::{
    CELLS_DIR, DENSE_DIR, EVALUATION_FILE, MANIFEST_FILE, PICKLES_DIR, TRAINING_FILE, cells_path,
};
use crate::oxford::raw::{DenseSubmapConfig, Extrinsics, list_raw_runs, write_dense_layout};
use crate::oxford::regions::in_test_region;
use crate::oxford::report::{BadInput, Skipped};
use crate::oxford::runs::RunSelection;
use crate::oxford::tuples::{RunPlaces, TrainingOptions, training_set};
use crate::sets_pickle::OfficialEvalSets;
use ndt_places::Place;

/// Everything [`prepare`] needs.
#[derive(Debug, Clone, PartialEq)]
pub struct PrepareOptions {
    /// The benchmark root (holds `oxford/`). Not needed with `raw`.
    pub root: Option<PathBuf>,
    /// A raw RobotCar root: dense submaps are built from it into `<out>/dense`, then used.
    pub raw: Option<PathBuf>,
    /// Runs of the raw root to build (default all).
    pub raw_runs: RunSelection,
    /// The prepared directory to write.
    pub out: PathBuf,
    /// Cells source.
    pub cells: CellsMode,
    /// Training tuples.
    pub training: TrainingOptions,
    /// Evaluation sets.
    pub eval: EvalOptions,
    /// Sampler config; `None`: `SamplerConfig::paper()` for dense, `pointnetvlad()` for benchmark.
    pub sampler: Option<SamplerConfig>,
    /// Dense submaps from raw runs.
    pub dense: DenseSubmapConfig,
    /// Folder with `lms_front.txt` / `ins.txt`; default `<raw>/extrinsics/` if it exists, else the
    /// built-in SDK values.
    pub extrinsics_dir: Option<PathBuf>,
    /// Bad-input policy (`--skip-bad`).
    pub bad_input: BadInput,
    /// Policy for official cell files with N != `expected_cells`.
    pub cell_count: CellCountPolicy,
    /// Expected official cells per file (2000).
    pub expected_cells: usize,
    /// Worker threads (default: rayon's).
    pub jobs: Option<usize>,
    /// Show a progress bar.
    pub progress: bool,
    /// Also write `training_queries_baseline.pickle` (rows x rows negatives: large).
    pub training_pickle: bool,
}

impl PrepareOptions {
    /// Defaults for a benchmark root and an output directory.
    pub fn new(root: impl Into<PathBuf>, out: impl Into<PathBuf>) -> Self {
        Self {
            root: Some(root.into()),
            raw: None,
            raw_runs: RunSelection::All,
            out: out.into(),
            cells: CellsMode::default(),
            training: TrainingOptions::default(),
            eval: EvalOptions::default(),
            sampler: None,
            dense: DenseSubmapConfig::default(),
            extrinsics_dir: None,
            bad_input: BadInput::Error,
            cell_count: CellCountPolicy::Error,
            expected_cells: 2000,
            jobs: None,
            progress: false,
            training_pickle: false,
        }
    }
}

/// What [`prepare`] did: the manifest it wrote, and timings.
#[derive(Debug, Clone, PartialEq)]
pub struct PrepareReport {
    /// The manifest (also in `<out>/manifest.json`).
    pub manifest: Manifest,
    /// Cell generation (sampled modes).
    pub cells: CellsReport,
    /// Wall time, seconds.
    pub elapsed_s: f64,
}

struct Candidate {
    run_index: usize,
    place: Place,
    source: PathBuf,
}

/// Prepares the benchmark (see the module doc).
pub fn prepare(options: &PrepareOptions) -> Result<PrepareReport, DataError> {
    let start = Instant::now();
    match options.jobs {
        Some(n) => rayon::ThreadPoolBuilder::new()
            .num_threads(n.max(1))
            .build()
            .map_err(|e| DataError::Dataset {
                path: options.out.clone(),
                message: format!("cannot start {n} worker threads: {e}"),
            })?
            .install(|| prepare_inner(options, start)),
        None => prepare_inner(options, start),
    }
}

fn prepare_inner(options: &PrepareOptions, start: Instant) -> Result<PrepareReport, DataError> {
    let out = &options.out;
    // The prepared directory never is, holds or lies inside an input folder.
    let inputs = [
        ("benchmark root", &options.root),
        ("raw root", &options.raw),
        ("extrinsics folder", &options.extrinsics_dir),
    ];
    let inputs: Vec<(&str, &Path)> = inputs
        .iter()
        .filter_map(|(label, p)| p.as_deref().map(|p| (*label, p)))
        .collect();
    ndt_fs::refuse_overwrite(&[ndt_fs::Output::Dir(out)], &inputs)?;
    check_previous_settings(options)?;
    let mut skipped: Vec<Skipped> = Vec::new();
    let mut counts = Counts::default();

    // 1. The benchmark layout: given, or built from raw runs.
    let (layout, dense) = match &options.raw {
        Some(raw_root) => {
            if options.cells != CellsMode::Dense {
                return Err(DataError::Dataset {
                    path: raw_root.clone(),
                    message: "raw runs give dense submaps: use the dense cells mode".into(),
                });
            }
            let default_dir = raw_root.join("extrinsics");
            let extrinsics = match &options.extrinsics_dir {
                Some(dir) => Extrinsics::from_dir(dir)?,
                None if default_dir.is_dir() => Extrinsics::from_dir(&default_dir)?,
                None => Extrinsics::default(),
            };
            let runs = options
                .raw_runs
                .select(raw_root, &list_raw_runs(raw_root)?)?;
            // The dense layout will hold exactly these runs: check the training and evaluation
            // selections against them before spending minutes on the submaps.
            let mut dense_runs = runs.clone();
            dense_runs.sort();
            dense_runs.dedup();
            options.training.runs.select(raw_root, &dense_runs)?;
            options.eval.runs.select(raw_root, &dense_runs)?;
            let layout = BenchmarkLayout::new(out.join(DENSE_DIR));
            let written = write_dense_layout(
                raw_root,
                &runs,
                &layout,
                &extrinsics,
                &options.dense,
                options.bad_input,
                &mut skipped,
            )?;
            counts.dense_submaps = written.iter().map(|(_, _, n)| n).sum();
            (layout, Some((options.dense.clone(), extrinsics)))
        }
        None => {
            let root = options.root.clone().ok_or_else(|| DataError::Dataset {
                path: out.clone(),
                message: "no benchmark root and no raw root given".into(),
            })?;
            (BenchmarkLayout::new(root), None)
        }
    };
    let all_runs = layout.list_runs()?;
    let training_runs = options.training.runs.select(layout.root(), &all_runs)?;
    let eval_runs = options.eval.runs.select(layout.root(), &all_runs)?;
    let naming = match options.cells {
        CellsMode::Official => PlaceNaming::NdtCells,
        CellsMode::Dense | CellsMode::Benchmark => PlaceNaming::Benchmark,
    };

    // 2. The CSVs and the candidate places.
    let read_set = |runs: &[String], set: SubmapSet, skipped: &mut Vec<Skipped>| {
        let mut per_run = Vec::new();
        for run in runs {
            let csv = layout.csv_path(run, set);
            let rows = match layout.read_locations(run, set, options.bad_input, skipped) {
                Ok(rows) => rows,
                Err(e) if options.bad_input == BadInput::Skip => {
                    skipped.push(Skipped::from_error(&csv, &e));
                    Vec::new()
                }
                Err(e) => return Err(e),
            };
            per_run.push(rows);
        }
        Ok::<Vec<Vec<Location>>, DataError>(per_run)
    };
    let training_rows = read_set(&training_runs, SubmapSet::Training, &mut skipped)?;
    let eval_rows = read_set(&eval_runs, SubmapSet::Test, &mut skipped)?;
    let candidates = |runs: &[String], rows: &[Vec<Location>], set: SubmapSet, training: bool| {
        let mut out = Vec::new();
        for (run_index, (run, rows)) in runs.iter().zip(rows).enumerate() {
            for loc in rows {
                if training && in_test_region(loc.position.northing_m, loc.position.easting_m) {
                    continue;
                }
                let source = match options.cells {
                    CellsMode::Official => layout.ndt_cells_path(run, set, loc.row),
                    _ => layout.submap_path(run, set, loc.timestamp),
                };
                let place = Place {
                    file: naming.file(run, set, loc),
                    position: loc.position,
                };
                out.push(Candidate {
                    run_index,
                    place,
                    source,
                });
            }
        }
        out
    };
    let mut training_cands = candidates(&training_runs, &training_rows, SubmapSet::Training, true);
    let mut eval_cands = candidates(&eval_runs, &eval_rows, SubmapSet::Test, false);

    // 3. Cells: check the official files, or sample the clouds.
    let location = match options.cells {
        // Absolute, so the prepared directory can be read from anywhere.
        CellsMode::Official => CellsLocation::InPlace {
            root: std::fs::canonicalize(layout.root())
                .unwrap_or_else(|_| layout.root().to_path_buf()),
        },
        _ => CellsLocation::Prepared {
            dir: CELLS_DIR.to_string(),
        },
    };
    let all: Vec<&Candidate> = training_cands.iter().chain(&eval_cands).collect();
    let mut rejected: BTreeSet<PathBuf> = BTreeSet::new();
    let mut cells_report = CellsReport::default();
    let sampler = sampler_for(options);
    match &sampler {
        None => {
            let files: Vec<PathBuf> = all.iter().map(|c| c.source.clone()).collect();
            let report = check_official_cells(
                &files,
                options.expected_cells,
                options.cell_count,
                options.bad_input,
                &mut skipped,
            )?;
            rejected.extend(report.rejected.iter().map(|&i| files[i].clone()));
            counts.cells_official = report.accepted;
            counts.cells_wrong_count = report.wrong_count;
        }
        Some(config) => {
            let jobs: Vec<CellJob> = all
                .iter()
                .map(|c| CellJob {
                    place: c.place.file.clone(),
                    cloud: c.source.clone(),
                    cells: cells_path(out, &location, &c.place.file),
                })
                .collect();
            cells_report = generate_cells(&jobs, config, options.bad_input, options.progress)?;
            rejected.extend(cells_report.failed.iter().map(|s| s.file.clone()));
            skipped.extend(cells_report.failed.iter().cloned());
            counts.cells_written = cells_report.written;
            counts.cells_reused = cells_report.reused;
        }
    }
    training_cands.retain(|c| !rejected.contains(&c.source));
    eval_cands.retain(|c| !rejected.contains(&c.source));

    // 4. The sets.
    let group = |runs: &[String], cands: Vec<Candidate>| {
        let mut per_run: Vec<RunPlaces> = runs
            .iter()
            .map(|r| RunPlaces {
                run: r.clone(),
                places: Vec::new(),
            })
            .collect();
        for c in cands {
            per_run[c.run_index].places.push(c.place);
        }
        per_run
    };
    let training = training_set(&group(&training_runs, training_cands), &options.training);
    let eval = eval_sets(&group(&eval_runs, eval_cands), &options.eval);

    // Nothing to prepare is an error, not an empty benchmark that reports success.
    if training.is_empty() && eval.n_database() == 0 {
        return Err(DataError::Dataset {
            path: layout.root().to_path_buf(),
            message: format!(
                "no training and no test submaps from {} training and {} evaluation runs \
                 ({} inputs skipped); nothing was prepared",
                training_runs.len(),
                eval_runs.len(),
                skipped.len()
            ),
        });
    }

    // 5. Write the sets, the pickles, and the manifest last.
    training.write_json(&out.join(TRAINING_FILE))?;
    eval.write_json(&out.join(EVALUATION_FILE))?;
    let pickles = out.join(PICKLES_DIR);
    eval.write_official(
        &pickles.join("oxford_evaluation_database.pickle"),
        &pickles.join("oxford_evaluation_query.pickle"),
    )?;
    if options.training_pickle {
        training
            .to_queries()
            .write_official(&pickles.join("training_queries_baseline.pickle"))?;
    }
    counts.training_submaps = training.len();
    counts.test_submaps = eval.n_database();
    counts.queries = eval.n_queries();
    for (i, run) in eval.run_names.iter().enumerate() {
        counts
            .queries_per_run
            .insert(run.clone(), eval.queries[i].len());
        counts
            .database_per_run
            .insert(run.clone(), eval.databases[i].len());
    }
    counts.skipped = skipped.len();
    let manifest = Manifest {
        format: MANIFEST_FORMAT.to_string(),
        version: MANIFEST_VERSION,
        crate_version: env!("CARGO_PKG_VERSION").to_string(),
        inputs: Inputs {
            benchmark_root: layout.root().to_path_buf(),
            raw_root: options.raw.clone(),
            training_runs,
            eval_runs,
        },
        settings: Settings {
            cells: options.cells,
            naming,
            training: options.training.clone(),
            eval: options.eval.clone(),
            sampler,
            dense,
            bad_input: options.bad_input,
            cell_count: options.cell_count,
            expected_cells: options.expected_cells,
        },
        cells: location,
        counts,
        skipped,
    };
    manifest.write(&out.join(MANIFEST_FILE))?;
    Ok(PrepareReport {
        manifest,
        cells: cells_report,
        elapsed_s: start.elapsed().as_secs_f64(),
    })
}

/// The sampler config of the sampled modes (`None` for official cells).
fn sampler_for(options: &PrepareOptions) -> Option<SamplerConfig> {
    match options.cells {
        CellsMode::Official => None,
        CellsMode::Dense => Some(options.sampler.clone().unwrap_or_else(SamplerConfig::paper)),
        CellsMode::Benchmark => Some(
            options
                .sampler
                .clone()
                .unwrap_or_else(SamplerConfig::pointnetvlad),
        ),
    }
}

/// A directory prepared before must have been prepared with the same cells mode, sampler and
/// dense-submap settings, so that resuming never mixes cells of two configurations.
fn check_previous_settings(options: &PrepareOptions) -> Result<(), DataError> {
    let path = options.out.join(MANIFEST_FILE);
    if !path.is_file() {
        return Ok(());
    }
    let previous = Manifest::read(&path)?;
    let sampler = sampler_for(options);
    let dense = previous.settings.dense.as_ref().map(|(d, _)| d);
    let same = previous.settings.cells == options.cells
        && previous.settings.sampler == sampler
        && (options.raw.is_none() || dense == Some(&options.dense));
    if !same {
        return Err(DataError::Dataset {
            path: path.clone(),
            message:
                "this directory was prepared with another cells mode, sampler or dense-submap \
                      config: use another output directory or remove this one"
                    .into(),
        });
    }
    Ok(())
}

/// True if `dir` holds a finished preparation (its manifest).
pub fn is_prepared(dir: &Path) -> bool {
    dir.join(MANIFEST_FILE).is_file()
}
