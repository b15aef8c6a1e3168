//! `prepare` end to end on the miniature fixture: counts, cells, resumability, the official-cells
//! policies, and bad input (errors naming file and line, `--skip-bad` warnings, nothing
//! half-written).

mod oxford_fixture;

use std::path::{Path, PathBuf};

use ndt_data::cell_io::write_official_cells;
use ndt_data::oxford::{
    BadInput, CellCountPolicy, CellsMode, EvalOptions, MANIFEST_FILE, PrepareOptions, Prepared,
    RunSelection, TRAINING_FILE, prepare,
};
use ndt_data::sets_pickle::OfficialEvalSets;
use ndt_places::EvalSets;
use oxford_fixture::*;

struct Case {
    _dir: tempfile::TempDir,
    root: PathBuf,
    out: PathBuf,
}

fn case() -> Result<Case> {
    let dir = tempfile::tempdir().map_err(io(Path::new("tempdir")))?;
    let root = dir.path().join("benchmark_datasets");
    write_benchmark(&root)?;
    let out = dir.path().join("prepared");
    Ok(Case {
        _dir: dir,
        root,
        out,
    })
}

fn options(c: &Case, cells: CellsMode) -> PrepareOptions {
    let mut o = PrepareOptions::new(&c.root, &c.out);
    o.cells = cells;
    o.eval = EvalOptions {
        runs: RunSelection::All,
        ..EvalOptions::default()
    };
    o.sampler = Some(tiny_sampler());
    o.expected_cells = OFFICIAL_N;
    o.jobs = Some(2);
    o
}

#[test]
fn benchmark_cells_counts_loader_and_resume() -> Result<()> {
    let c = case()?;
    let report = prepare(&options(&c, CellsMode::Benchmark))?;
    let m = &report.manifest;
    assert_eq!(m.counts.training_submaps, 7);
    assert_eq!(m.counts.test_submaps, 7);
    assert_eq!(m.counts.queries, 5);
    let per_run: Vec<usize> = m.counts.queries_per_run.values().copied().collect();
    assert_eq!(per_run, vec![2, 2, 1]);
    assert_eq!((m.counts.cells_written, m.counts.cells_reused), (14, 0));
    assert!(m.skipped.is_empty());
    assert_eq!(m.crate_version, env!("CARGO_PKG_VERSION"));
    assert_eq!(m.settings.sampler.as_ref().map(|s| s.n_cells), Some(8));
    let clouds_per_s = report.cells.written as f64 / report.cells.elapsed_s.max(1e-9);
    eprintln!(
        "cell generation over the fixture: {} clouds of 300 points in {:.3} s = {clouds_per_s:.1} clouds/s (2 threads)",
        report.cells.written, report.cells.elapsed_s
    );

    let prepared = Prepared::open(&c.out)?;
    let training = prepared.training_set()?;
    assert_eq!(training.len(), 7);
    let eval = prepared.eval_sets()?;
    assert_eq!(eval.n_queries(), 5);
    for place in training
        .places
        .iter()
        .chain(eval.databases.iter().flatten())
    {
        let cells = prepared.load_cells(place)?;
        assert_eq!(cells.len(), 8, "{}", place.file);
        assert!(cells.iter().all(|cell| cell.n_points >= 5));
    }
    // The official pickles are there and hold the same sets.
    let pickles = c.out.join("pickles");
    let back = EvalSets::read_official(
        &pickles.join("oxford_evaluation_database.pickle"),
        &pickles.join("oxford_evaluation_query.pickle"),
    )?;
    assert_eq!(back.queries, eval.queries);

    // Resume: nothing is redone and the outputs are identical.
    let sets_before = std::fs::read(c.out.join(TRAINING_FILE)).map_err(io(&c.out))?;
    let manifest_before = std::fs::read(c.out.join(MANIFEST_FILE)).map_err(io(&c.out))?;
    let again = prepare(&options(&c, CellsMode::Benchmark))?;
    assert_eq!((again.cells.written, again.cells.reused), (0, 14));
    assert_eq!(
        std::fs::read(c.out.join(TRAINING_FILE)).map_err(io(&c.out))?,
        sets_before
    );
    let manifest_after = std::fs::read(c.out.join(MANIFEST_FILE)).map_err(io(&c.out))?;
    assert_ne!(manifest_after, manifest_before, "the counts say 14 reused");
    assert!(!has_temp_files(&c.out));

    // Another sampler config never reuses these cells: refused while the manifest says
    // otherwise, and each cell file records its config, so without the manifest all are redone.
    let mut other = options(&c, CellsMode::Benchmark);
    other.sampler = Some(ndt_sample::SamplerConfig {
        n_cells: 6,
        ..tiny_sampler()
    });
    let msg = prepare(&other)
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(
        msg.contains("manifest.json") && msg.contains("another"),
        "{msg}"
    );
    std::fs::remove_file(c.out.join(MANIFEST_FILE)).map_err(io(&c.out))?;
    let redone = prepare(&other)?;
    assert_eq!((redone.cells.written, redone.cells.reused), (14, 0));
    let prepared = Prepared::open(&c.out)?;
    assert_eq!(
        prepared
            .load_cells(&prepared.training_set()?.places[0])?
            .len(),
        6
    );
    Ok(())
}

#[test]
fn official_cells_are_used_in_place_with_a_count_policy() -> Result<()> {
    let c = case()?;
    let report = prepare(&options(&c, CellsMode::Official))?;
    assert_eq!(report.manifest.counts.cells_official, 14);
    assert!(!c.out.join("cells").exists(), "no resampling, no copy");
    let prepared = Prepared::open(&c.out)?;
    let training = prepared.training_set()?;
    assert_eq!(
        training.places[0].file,
        format!("oxford/{}/output_files_2k/cloud_0_ndt.bin", RUNS[0])
    );
    // Row 4 of the training set is run 1's CSV row 1.
    assert_eq!(
        training.places[4].file,
        format!("oxford/{}/output_files_2k/cloud_1_ndt.bin", RUNS[1])
    );
    let cells = prepared.load_cells(&training.places[4])?;
    assert_eq!(cells, official_cells(timestamp(1, 0, 1) as u64, OFFICIAL_N));

    // One file with 5 cells instead of 8.
    let odd = c
        .root
        .join("oxford")
        .join(RUNS[1])
        .join("output_files_2k_20")
        .join("cloud_1_ndt.bin");
    write_official_cells(&odd, &official_cells(1, 5))?;
    std::fs::remove_dir_all(&c.out).map_err(io(&c.out))?;
    let err = prepare(&options(&c, CellsMode::Official))
        .err()
        .map(|e| e.to_string());
    let msg = err.unwrap_or_default();
    assert!(
        msg.contains("cloud_1_ndt.bin") && msg.contains("5 cells, expected 8"),
        "{msg}"
    );
    assert!(!c.out.join(MANIFEST_FILE).exists());

    let mut skip = options(&c, CellsMode::Official);
    skip.cell_count = CellCountPolicy::Skip;
    let m = prepare(&skip)?.manifest;
    assert_eq!(m.counts.database_per_run[RUNS[1]], 1);
    assert_eq!(m.skipped.len(), 1);
    assert_eq!(m.counts.cells_wrong_count.len(), 1);

    let mut keep = options(&c, CellsMode::Official);
    keep.cell_count = CellCountPolicy::Keep;
    let m = prepare(&keep)?.manifest;
    assert_eq!(m.counts.database_per_run[RUNS[1]], 2);
    assert_eq!(m.counts.cells_wrong_count[0].n_cells, 5);
    assert!(m.skipped.is_empty());
    Ok(())
}

/// Applies `mutate` to a fresh fixture, checks that `prepare` fails with a message containing
/// every `parts`, leaves nothing behind, and that `--skip-bad` turns it into `n_skipped` warnings.
fn check_bad(
    mutate: impl Fn(&Path) -> Result<()>,
    parts: &[&str],
    n_skipped: usize,
    check_skip: impl Fn(&ndt_data::oxford::Manifest),
) -> Result<()> {
    let c = case()?;
    mutate(&c.root)?;
    let err = prepare(&options(&c, CellsMode::Benchmark))
        .err()
        .map(|e| e.to_string());
    let msg = err.unwrap_or_default();
    for part in parts {
        assert!(msg.contains(part), "{msg:?} lacks {part:?}");
    }
    assert!(
        !c.out.join(MANIFEST_FILE).exists(),
        "no manifest after an error"
    );
    assert!(
        !c.out.join(TRAINING_FILE).exists(),
        "no sets after an error"
    );
    assert!(!has_temp_files(&c.out), "no temporary files after an error");

    let mut skip = options(&c, CellsMode::Benchmark);
    skip.bad_input = BadInput::Skip;
    let m = prepare(&skip)?.manifest;
    assert_eq!(m.skipped.len(), n_skipped, "{:#?}", m.skipped);
    assert_eq!(m.counts.skipped, n_skipped);
    for part in parts {
        assert!(
            m.skipped.iter().any(|s| s.to_string().contains(part)),
            "{:#?}",
            m.skipped
        );
    }
    check_skip(&m);
    assert!(!has_temp_files(&c.out));
    Ok(())
}

fn run_file(root: &Path, run: usize, rel: &str) -> PathBuf {
    root.join("oxford").join(RUNS[run]).join(rel)
}

#[test]
fn missing_csv_column() -> Result<()> {
    let csv = "pointcloud_locations_20m_10overlap.csv";
    check_bad(
        |root| {
            let p = run_file(root, 1, csv);
            std::fs::write(&p, "timestamp,northing\n1,2\n").map_err(io(&p))
        },
        &[&format!("{csv}:1:"), "missing column `easting`"],
        1,
        |m| assert_eq!(m.counts.training_submaps, 4, "run 1's three rows are gone"),
    )
}

#[test]
fn malformed_csv_row() -> Result<()> {
    let csv = "pointcloud_locations_20m.csv";
    check_bad(
        |root| {
            let p = run_file(root, 0, csv);
            let text = std::fs::read_to_string(&p).map_err(io(&p))?;
            let mut lines: Vec<String> = text.lines().map(String::from).collect();
            lines[2] = format!("{},not-a-number,{PE}", timestamp(0, 1, 1));
            std::fs::write(&p, lines.join("\n")).map_err(io(&p))
        },
        &[&format!("{csv}:3:"), "northing \"not-a-number\""],
        1,
        |m| {
            assert_eq!(m.counts.database_per_run[RUNS[0]], 2);
            assert_eq!(m.counts.queries_per_run[RUNS[0]], 1);
        },
    )
}

#[test]
fn missing_submap_file() -> Result<()> {
    let name = format!("pointcloud_20m/{}.bin", timestamp(1, 1, 1));
    check_bad(
        |root| {
            let p = run_file(root, 1, &name);
            std::fs::remove_file(&p).map_err(io(&p))
        },
        &[&format!("{}.bin", timestamp(1, 1, 1))],
        1,
        |m| assert_eq!(m.counts.database_per_run[RUNS[1]], 1),
    )
}

#[test]
fn bin_not_a_whole_number_of_points() -> Result<()> {
    let name = format!("pointcloud_20m_10overlap/{}.bin", timestamp(0, 0, 2));
    check_bad(
        |root| {
            let p = run_file(root, 0, &name);
            let mut bytes = std::fs::read(&p).map_err(io(&p))?;
            bytes.truncate(bytes.len() - 5);
            std::fs::write(&p, bytes).map_err(io(&p))
        },
        &[
            &format!("{}.bin", timestamp(0, 0, 2)),
            "not a multiple of 24",
        ],
        1,
        |m| assert_eq!(m.counts.training_submaps, 6),
    )
}
