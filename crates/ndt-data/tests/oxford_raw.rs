//! A miniature raw RobotCar run (lms_front scans, timestamps, ins.csv) to dense submaps in the
//! benchmark layout, then through `prepare`; bad raw input names file and line.

mod oxford_fixture;

use std::path::{Path, PathBuf};

use ndt_data::oxford::raw::{DenseSubmapConfig, Extrinsics, GroundConfig, RawRun};
use ndt_data::oxford::{
    BadInput, BenchmarkLayout, CellsMode, EvalOptions, MANIFEST_FILE, PrepareOptions, Prepared,
    RunSelection, SubmapSet, prepare, read_locations_csv,
};
use oxford_fixture::*;

const RUN: &str = "2015-05-05-10-00-00";
const T0: i64 = 1_430_820_000_000_000;
/// Start of the drive, north-bound at 9.7 m/s; it crosses the north edge of test region p1.
const START_N: f64 = 5_735_830.0;
const SPEED_M_S: f64 = 9.7;
const N_SCANS: usize = 79;

fn scan_time(k: usize) -> i64 {
    T0 + 50_000 + k as i64 * 100_000
}

/// Writes the raw run under `raw_root/RUN`: INS at 10 Hz over 8 s, a 60-point scan at 10 Hz
/// half-way between INS samples.
fn write_raw(raw_root: &Path) -> Result<PathBuf> {
    let dir = raw_root.join(RUN);
    let scans = dir.join("lms_front");
    std::fs::create_dir_all(&scans).map_err(io(&scans))?;
    std::fs::create_dir_all(dir.join("gps")).map_err(io(&dir))?;
    let mut ins = String::from(
        "timestamp,ins_status,latitude,longitude,altitude,northing,easting,down,utm_zone,\
         velocity_north,velocity_east,velocity_down,roll,pitch,yaw\n",
    );
    for k in 0..=80 {
        let t = T0 + k * 100_000;
        let n = START_N + SPEED_M_S * (k as f64) * 0.1;
        ins.push_str(&format!(
            "{t},INS_SOLUTION_GOOD,51.76,-1.26,110.0,{n:.6},{PE:.6},-110.0,30U,{SPEED_M_S},0,0,0.001,-0.002,0.01\n"
        ));
    }
    let p = dir.join("gps").join("ins.csv");
    std::fs::write(&p, ins).map_err(io(&p))?;
    let mut stamps = String::new();
    for k in 0..N_SCANS {
        let t = scan_time(k);
        stamps.push_str(&format!("{t} 1\n"));
        let mut bytes = Vec::new();
        for i in 0..60 {
            let theta =
                -std::f64::consts::FRAC_PI_4 + i as f64 * (1.5 * std::f64::consts::PI / 59.0);
            let r = 6.0 + ((i + k) % 7) as f64 * 0.5;
            for v in [r * theta.cos(), r * theta.sin(), 100.0] {
                bytes.extend_from_slice(&f64::to_le_bytes(v));
            }
        }
        let p = scans.join(format!("{t}.bin"));
        std::fs::write(&p, bytes).map_err(io(&p))?;
    }
    let p = dir.join("lms_front.timestamps");
    std::fs::write(&p, stamps).map_err(io(&p))?;
    Ok(dir)
}

fn config() -> DenseSubmapConfig {
    DenseSubmapConfig {
        skip_first_scans: 0,
        skip_last_scans: 0,
        min_points: 100,
        ground: GroundConfig {
            trials: 100,
            ..GroundConfig::default()
        },
        ..DenseSubmapConfig::default()
    }
}

#[test]
fn dense_submaps_segments_and_layout() -> Result<()> {
    let tmp = tempfile::tempdir().map_err(io(Path::new("tempdir")))?;
    let run = RawRun::new(write_raw(&tmp.path().join("raw"))?);
    let mut skipped = Vec::new();
    let ext = Extrinsics::default();
    let train = run.dense_submaps(
        SubmapSet::Training,
        &ext,
        &config(),
        BadInput::Error,
        &mut skipped,
    )?;
    let test = run.dense_submaps(
        SubmapSet::Test,
        &ext,
        &config(),
        BadInput::Error,
        &mut skipped,
    )?;
    assert!(skipped.is_empty(), "{skipped:?}");
    // Scans are 0.97 m apart: a submap spans 21 steps (20.37 m >= 20 m); training submaps start
    // every 11 scans (10.67 m > 10 m), test submaps right after the previous one ends.
    let starts = |m: &[ndt_data::oxford::raw::DenseSubmap]| {
        m.iter()
            .map(|s| s.timestamp.as_micros())
            .collect::<Vec<_>>()
    };
    assert_eq!(
        starts(&train),
        [0, 11, 22, 33, 44, 55].map(scan_time).to_vec()
    );
    assert_eq!(starts(&test), [0, 22, 44].map(scan_time).to_vec());
    for (k, m) in [0, 22, 44].iter().zip(&test) {
        // 22 scans of 60 points, some removed as the ground plane.
        assert!(
            m.points.len() >= 100 && m.points.len() < 22 * 60,
            "{}",
            m.points.len()
        );
        let mean = m
            .points
            .points()
            .iter()
            .fold(nalgebra::Vector3::zeros(), |a, p| a + p.coords)
            / m.points.len() as f64;
        assert!(mean.norm() < 1e-6, "centred on the centroid");
        // The centroid lies near the 20 m of trajectory the submap covers (the lidar looks
        // ahead of the vehicle by about its mounting offset and ranges).
        let first_n = START_N + SPEED_M_S * (0.05 + 0.1 * *k as f64);
        assert!(
            (m.position.northing_m - first_n) > -5.0 && (m.position.northing_m - first_n) < 35.0,
            "{}",
            m.position.northing_m
        );
        assert!(
            (m.position.easting_m - PE).abs() < 10.0,
            "{}",
            m.position.easting_m
        );
    }
    Ok(())
}

fn prepare_options(tmp: &Path) -> PrepareOptions {
    let mut o = PrepareOptions::new(tmp.join("unused"), tmp.join("prepared"));
    o.root = None;
    o.raw = Some(tmp.join("raw"));
    o.cells = CellsMode::Dense;
    o.dense = config();
    o.sampler = Some(tiny_sampler());
    o.eval = EvalOptions {
        runs: RunSelection::All,
        ..EvalOptions::default()
    };
    o.jobs = Some(2);
    o
}

#[test]
fn raw_run_through_prepare() -> Result<()> {
    let tmp = tempfile::tempdir().map_err(io(Path::new("tempdir")))?;
    write_raw(&tmp.path().join("raw"))?;
    let report = prepare(&prepare_options(tmp.path()))?;
    let m = &report.manifest;
    assert_eq!(m.counts.dense_submaps, 9);
    assert_eq!(m.counts.test_submaps, 3);
    // Every submap is outside or inside p1; training keeps only those outside.
    let dense = BenchmarkLayout::new(tmp.path().join("prepared").join("dense"));
    let rows = read_locations_csv(
        &dense.csv_path(RUN, SubmapSet::Training),
        BadInput::Error,
        &mut Vec::new(),
    )?;
    let outside = rows
        .iter()
        .filter(|r| !ndt_data::oxford::in_test_region(r.position.northing_m, r.position.easting_m))
        .count();
    assert_eq!(m.counts.training_submaps, outside);
    assert!(
        outside > 0 && outside < 6,
        "the drive crosses the region edge: {outside}"
    );
    assert!(m.counts.queries > 0);
    assert_eq!(m.counts.cells_written, outside + 3);
    let prepared = Prepared::open(tmp.path().join("prepared"))?;
    let eval = prepared.eval_sets()?;
    assert_eq!(prepared.load_cells(&eval.databases[0][0])?.len(), 8);
    Ok(())
}

#[test]
fn ins_not_covering_a_scan_names_file_and_line() -> Result<()> {
    let tmp = tempfile::tempdir().map_err(io(Path::new("tempdir")))?;
    let dir = write_raw(&tmp.path().join("raw"))?;
    // One more scan, 2 s after the last INS sample.
    let late = T0 + 10_000_000;
    let p = dir.join("lms_front.timestamps");
    let mut stamps = std::fs::read_to_string(&p).map_err(io(&p))?;
    stamps.push_str(&format!("{late} 1\n"));
    std::fs::write(&p, stamps).map_err(io(&p))?;
    std::fs::copy(
        dir.join("lms_front").join(format!("{}.bin", scan_time(0))),
        dir.join("lms_front").join(format!("{late}.bin")),
    )
    .map_err(io(&dir))?;
    let msg = prepare(&prepare_options(tmp.path()))
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    let line = N_SCANS + 1;
    assert!(
        msg.contains(&format!("lms_front.timestamps:{line}:")),
        "{msg}"
    );
    assert!(
        msg.contains("not covered by") && msg.contains("ins.csv"),
        "{msg}"
    );
    let out = tmp.path().join("prepared");
    assert!(!out.join(MANIFEST_FILE).exists());
    assert!(!has_temp_files(&out));

    let mut skip = prepare_options(tmp.path());
    skip.bad_input = BadInput::Skip;
    let m = prepare(&skip)?.manifest;
    assert_eq!(
        m.skipped.len(),
        2,
        "the scan, once per set: {:#?}",
        m.skipped
    );
    assert_eq!(m.counts.dense_submaps, 9);
    Ok(())
}

#[test]
fn malformed_ins_row_and_truncated_scan() -> Result<()> {
    let tmp = tempfile::tempdir().map_err(io(Path::new("tempdir")))?;
    let dir = write_raw(&tmp.path().join("raw"))?;
    let scan = dir.join("lms_front").join(format!("{}.bin", scan_time(30)));
    let mut bytes = std::fs::read(&scan).map_err(io(&scan))?;
    bytes.truncate(bytes.len() - 8);
    std::fs::write(&scan, bytes).map_err(io(&scan))?;
    let msg = prepare(&prepare_options(tmp.path()))
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(
        msg.contains(&format!("{}.bin", scan_time(30))) && msg.contains("24-byte"),
        "{msg}"
    );
    let mut skip = prepare_options(tmp.path());
    skip.bad_input = BadInput::Skip;
    let m = prepare(&skip)?.manifest;
    // Scan 30 lies in training submaps 22 and 33 and in test submap 22.
    assert_eq!(m.skipped.len(), 3, "{:#?}", m.skipped);
    assert_eq!(m.counts.dense_submaps, 6);

    let p = dir.join("gps").join("ins.csv");
    let text = std::fs::read_to_string(&p).map_err(io(&p))?;
    let mut lines: Vec<&str> = text.lines().collect();
    lines[5] = "oops";
    std::fs::write(&p, lines.join("\n")).map_err(io(&p))?;
    let msg = prepare(&prepare_options(tmp.path()))
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(msg.contains("ins.csv:6:"), "{msg}");
    Ok(())
}
