//! A miniature raw RobotCar run (lms_front scans, timestamps, ins.csv) to dense submaps in the
//! benchmark layout, then through `prepare`; bad raw input names file and line.

mod oxford_fixture;

use std::path::{Path, PathBuf};

use ndt_data::ground::GroundConfig;
use ndt_data::oxford::raw::{DenseSubmapConfig, Extrinsics, RawRun};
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

/// Makes the run folder `raw_root/RUN` with its `lms_front/` and writes `gps/ins.csv`: 81 INS
/// samples at 10 Hz from `T0`, sample `k` at `pose(k)` = `[northing, easting, down, roll,
/// pitch, yaw]`. Returns the run folder and its `lms_front/`.
fn write_ins(raw_root: &Path, pose: impl Fn(usize) -> [f64; 6]) -> Result<(PathBuf, PathBuf)> {
    let dir = raw_root.join(RUN);
    let scans = dir.join("lms_front");
    std::fs::create_dir_all(&scans).map_err(io(&scans))?;
    std::fs::create_dir_all(dir.join("gps")).map_err(io(&dir))?;
    let mut ins = String::from(
        "timestamp,ins_status,latitude,longitude,altitude,northing,easting,down,utm_zone,\
         velocity_north,velocity_east,velocity_down,roll,pitch,yaw\n",
    );
    for k in 0..=80 {
        let t = T0 + k as i64 * 100_000;
        let [n, e, d, roll, pitch, yaw] = pose(k);
        ins.push_str(&format!(
            "{t},INS_SOLUTION_GOOD,51.76,-1.26,110.0,{n:.6},{e:.6},{d:.6},30U,{SPEED_M_S},0,0,\
             {roll:.9},{pitch:.9},{yaw:.9}\n"
        ));
    }
    let p = dir.join("gps").join("ins.csv");
    std::fs::write(&p, ins).map_err(io(&p))?;
    Ok((dir, scans))
}

/// Writes the raw run under `raw_root/RUN`: INS at 10 Hz over 8 s, a 60-point scan at 10 Hz
/// half-way between INS samples.
fn write_raw(raw_root: &Path) -> Result<PathBuf> {
    let (dir, scans) = write_ins(raw_root, |k| {
        let n = START_N + SPEED_M_S * (k as f64) * 0.1;
        [n, PE, -110.0, 0.001, -0.002, 0.01]
    })?;
    write_scans(&dir, &scans, |k, _| {
        (0..60)
            .map(|i| {
                let theta =
                    -std::f64::consts::FRAC_PI_4 + i as f64 * (1.5 * std::f64::consts::PI / 59.0);
                let r = 6.0 + ((i + k) % 7) as f64 * 0.5;
                [r * theta.cos(), r * theta.sin()]
            })
            .collect()
    })?;
    Ok(dir)
}

/// Writes scan `k` (at [`scan_time`]`(k)`) of `N_SCANS` into `scans` as `points(k, t)` (x, y in
/// the scan plane; reflectance 100) and lists them in `dir/lms_front.timestamps`.
fn write_scans(
    dir: &Path,
    scans: &Path,
    points: impl Fn(usize, i64) -> Vec<[f64; 2]>,
) -> Result<()> {
    let mut stamps = String::new();
    for k in 0..N_SCANS {
        let t = scan_time(k);
        stamps.push_str(&format!("{t} 1\n"));
        let mut bytes = Vec::new();
        for [x, y] in points(k, t) {
            for v in [x, y, 100.0] {
                bytes.extend_from_slice(&f64::to_le_bytes(v));
            }
        }
        let p = scans.join(format!("{t}.bin"));
        std::fs::write(&p, bytes).map_err(io(&p))?;
    }
    let p = dir.join("lms_front.timestamps");
    std::fs::write(&p, stamps).map_err(io(&p))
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

// A swerving, pitching drive past a wall at a known UTM position. The attitude changes at every
// INS sample, so a scan between two samples lands on the wall only if the pose is interpolated
// (SLERP) and the extrinsics are composed right; the expected positions come from the geometry
// built here with its own rotation matrices, never from the code under test.

/// Yaw of INS sample `k`: a triangle wave of 0.15 rad amplitude over 10 samples (0.06 rad per
/// sample, linear between samples).
fn swerve_yaw(k: usize) -> f64 {
    triangle(k, 10, 0.15)
}

/// Pitch of INS sample `k`: 0.12 rad amplitude over 12 samples (0.04 rad per sample).
fn swerve_pitch(k: usize) -> f64 {
    triangle(k + 3, 12, 0.12)
}

/// `-a` at phase 0, `a` at half the period, linear in between.
fn triangle(k: usize, period: usize, a: f64) -> f64 {
    let phase = (k % period) as f64 / period as f64;
    a * if phase < 0.5 {
        4.0 * phase - 1.0
    } else {
        3.0 - 4.0 * phase
    }
}

/// INS sample `k` (10 Hz from `T0`): `[northing, easting, down, roll, pitch, yaw]`.
fn swerve_ins(k: usize) -> [f64; 6] {
    let n = START_N + SPEED_M_S * k as f64 * 0.1;
    [n, PE, -110.0, 0.002, swerve_pitch(k), swerve_yaw(k)]
}

/// The true INS components at `t` (UNIX us): each component linear between the samples.
fn swerve_ins_at(t: i64) -> [f64; 6] {
    let x = (t - T0) as f64 / 100_000.0;
    let k = x.floor() as usize;
    let f = x - k as f64;
    let (a, b) = (swerve_ins(k), swerve_ins(k + 1));
    std::array::from_fn(|i| a[i] + (b[i] - a[i]) * f)
}

/// `Rz(yaw) Ry(pitch) Rx(roll)` written out (the RobotCar SDK's `euler_to_so3`).
fn rotation(roll: f64, pitch: f64, yaw: f64) -> nalgebra::Matrix3<f64> {
    let (sr, cr) = roll.sin_cos();
    let (sp, cp) = pitch.sin_cos();
    let (sy, cy) = yaw.sin_cos();
    nalgebra::Matrix3::new(
        cy * cp,
        cy * sp * sr - sy * cr,
        cy * sp * cr + sy * sr,
        sy * cp,
        sy * sp * sr + cy * cr,
        sy * sp * cr - cy * sr,
        -sp,
        cp * sr,
        cp * cr,
    )
}

/// `(R, t)` of components `[x, y, z, roll, pitch, yaw]`.
fn rigid(c: &[f64; 6]) -> (nalgebra::Matrix3<f64>, nalgebra::Vector3<f64>) {
    (
        rotation(c[3], c[4], c[5]),
        nalgebra::Vector3::new(c[0], c[1], c[2]),
    )
}

/// The wall's base (NED down) 1.5 m below the INS; it stands 8 m high. There is no ground: the
/// RANSAC ground removal then takes off the best plane of the wall (at least one segment), and
/// whatever it leaves is wall, so every point left must lie on it.
const WALL_BASE_DOWN: f64 = -108.5;
const WALL_HEIGHT: f64 = 8.0;

/// The wall: a zig-zag of vertical 45-degree segments 6 to 9 m east of the road (so an error
/// in northing shows as much as one in easting), along the whole drive.
fn wall_vertices() -> Vec<[f64; 2]> {
    (0..45)
        .map(|j| {
            let n = START_N - 20.0 + 3.0 * j as f64;
            [n, PE + if j % 2 == 0 { 6.0 } else { 9.0 }]
        })
        .collect()
}

/// Horizontal distance from `(n, e)` to the wall.
fn distance_to_wall(p: [f64; 2]) -> f64 {
    wall_vertices()
        .windows(2)
        .map(|w| {
            let (a, b) = (w[0], w[1]);
            let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
            let s =
                (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / (dx * dx + dy * dy)).clamp(0.0, 1.0);
            (p[0] - a[0] - s * dx).hypot(p[1] - a[1] - s * dy)
        })
        .fold(f64::INFINITY, f64::min)
}

/// Range along the world ray `o + t d` to its first hit of the wall (40 m at most).
fn cast(o: nalgebra::Vector3<f64>, d: nalgebra::Vector3<f64>) -> Option<f64> {
    let mut best: Option<f64> = None;
    let mut hit = |t: f64| {
        if t > 1e-6 && t <= 40.0 && best.is_none_or(|b| t < b) {
            best = Some(t);
        }
    };
    for w in wall_vertices().windows(2) {
        let (a, b) = (w[0], w[1]);
        let e = [b[0] - a[0], b[1] - a[1]];
        // o + t d = a + s e in the horizontal plane.
        let det = d.x * -e[1] + e[0] * d.y;
        if det.abs() < 1e-12 {
            continue;
        }
        let (rx, ry) = (a[0] - o.x, a[1] - o.y);
        let t = (rx * -e[1] + e[0] * ry) / det;
        let s = (d.x * ry - d.y * rx) / det;
        let z = o.z + t * d.z;
        if (0.0..=1.0).contains(&s) && (WALL_BASE_DOWN - WALL_HEIGHT..=WALL_BASE_DOWN).contains(&z)
        {
            hit(t);
        }
    }
    best
}

/// Writes the swerving run under `raw_root/RUN`: the INS of [`swerve_ins`] at 10 Hz over 8 s and
/// at every scan time (half-way between INS samples) a 271-ray scan over 270 degrees of what
/// the front LMS (SDK extrinsics) sees of the wall.
fn write_swerving_raw(raw_root: &Path) -> Result<PathBuf> {
    let (dir, scans) = write_ins(raw_root, swerve_ins)?;
    // The lidar in the INS frame: G = SE3(ins)^-1 SE3(lms_front).
    let ext = Extrinsics::default();
    let (r_ins, t_ins) = rigid(&ext.ins);
    let (r_lms, t_lms) = rigid(&ext.lms_front);
    let (r_g, t_g) = (
        r_ins.transpose() * r_lms,
        r_ins.transpose() * (t_lms - t_ins),
    );
    write_scans(&dir, &scans, |_, t| {
        let (r_p, t_p) = rigid(&swerve_ins_at(t));
        let (r_w, o) = (r_p * r_g, r_p * t_g + t_p);
        (0..271)
            .filter_map(|i| {
                let (s, c) = (-45.0 + i as f64).to_radians().sin_cos();
                cast(o, r_w * nalgebra::Vector3::new(c, s, 0.0)).map(|range| [range * c, range * s])
            })
            .collect()
    })?;
    Ok(dir)
}

#[test]
fn the_wall_lands_at_its_utm_position_while_yaw_and_pitch_vary() -> Result<()> {
    let tmp = tempfile::tempdir().map_err(io(Path::new("tempdir")))?;
    let run = RawRun::new(write_swerving_raw(&tmp.path().join("raw"))?);
    // The attitude really changes between every pair of INS samples.
    for k in 0..80 {
        let (a, b) = (swerve_ins(k), swerve_ins(k + 1));
        assert!(
            (a[4] - b[4]).abs() > 0.03 && (a[5] - b[5]).abs() > 0.05,
            "sample {k}"
        );
    }
    let mut checked = 0;
    for set in [SubmapSet::Training, SubmapSet::Test] {
        let mut skipped = Vec::new();
        let submaps = run.dense_submaps(
            set,
            &Extrinsics::default(),
            &config(),
            BadInput::Error,
            &mut skipped,
        )?;
        assert!(skipped.is_empty(), "{skipped:?}");
        assert!(submaps.len() >= 3, "{set:?}: {} submaps", submaps.len());
        for m in &submaps {
            // The submap's axes are those of its first scan's INS frame; its origin is the
            // centroid at (northing, easting).
            let (r0, _) = rigid(&swerve_ins_at(m.timestamp.as_micros()));
            let mut worst: f64 = 0.0;
            for q in m.points.points() {
                let w = r0 * q.coords;
                worst = worst.max(distance_to_wall([
                    w.x + m.position.northing_m,
                    w.y + m.position.easting_m,
                ]));
            }
            assert!(
                m.points.len() >= 500,
                "submap {}: {} points",
                m.timestamp,
                m.points.len()
            );
            eprintln!(
                "{set:?} submap {}: {} points, farthest {worst:.4} m from the wall",
                m.timestamp,
                m.points.len()
            );
            assert!(
                worst <= 0.05,
                "{set:?} submap {}: a point lies {worst:.3} m from the wall",
                m.timestamp
            );
            checked += 1;
        }
    }
    assert!(checked >= 9, "{checked} submaps checked");
    Ok(())
}

/// The default dense config skips 5000 + 1000 scans: a run of 79 is an error naming the run,
/// its scan count and both settings, not an empty benchmark that reports success.
#[test]
fn a_run_shorter_than_the_skipped_scans_is_an_error_naming_it() -> Result<()> {
    let tmp = tempfile::tempdir().map_err(io(Path::new("tempdir")))?;
    write_raw(&tmp.path().join("raw"))?;
    let mut options = prepare_options(tmp.path());
    options.dense = DenseSubmapConfig {
        ground: config().ground,
        ..DenseSubmapConfig::default()
    };
    let msg = prepare(&options)
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    for needle in [
        RUN,
        &format!("{N_SCANS} scans"),
        "skip_first_scans = 5000",
        "skip_last_scans = 1000",
    ] {
        assert!(msg.contains(needle), "{needle:?} not in {msg:?}");
    }
    assert!(!tmp.path().join("prepared").join(MANIFEST_FILE).exists());
    Ok(())
}

/// The prepared directory is never the raw root, inside it or around it: refused before any
/// work, naming both.
#[test]
fn the_prepared_directory_is_never_in_or_around_the_raw_root() -> Result<()> {
    let tmp = tempfile::tempdir().map_err(io(Path::new("tempdir")))?;
    let raw = tmp.path().join("raw");
    write_raw(&raw)?;
    let before = all_files(tmp.path());
    for (out, how) in [
        (raw.clone(), "is the raw root directory itself"),
        (raw.join("prepared"), "lies inside the raw root directory"),
        (tmp.path().to_path_buf(), "contains the raw root directory"),
    ] {
        let mut options = prepare_options(tmp.path());
        options.out = out.clone();
        let msg = prepare(&options)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(msg.contains(how), "{how:?} not in {msg:?}");
        assert!(msg.contains(&raw.display().to_string()), "{msg}");
        assert!(msg.contains(&out.display().to_string()), "{msg}");
    }
    assert_eq!(all_files(tmp.path()), before, "nothing was written");
    Ok(())
}
