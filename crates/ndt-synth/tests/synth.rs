//! The synthetic city on the `tiny` preset: determinism (byte-identical outputs), the Oxford
//! layouts and formats, and realism (points per submap, shared structure at the same place,
//! differences between re-visits).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use ndt_data::DataError;
use ndt_data::oxford::{SubmapSet, TEST_REGION_CENTRES, TEST_REGION_HALF_WIDTH_M};
use ndt_synth::{
    BuiltSubmap, City, INS_CSV_HEADER, LidarKind, Output, Outputs, Preset, Summary, SynthConfig,
};

type Result<T> = std::result::Result<T, Box<dyn std::error::Error>>;

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> DataError + '_ {
    move |source| DataError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Every file under `root` (relative path, sorted) with its bytes hashed (FNV-1a 64).
fn hash_tree(root: &Path) -> Result<BTreeMap<String, (u64, usize)>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for e in std::fs::read_dir(&dir).map_err(io(&dir))? {
            let p = e?.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let bytes = std::fs::read(&p).map_err(io(&p))?;
                let mut h: u64 = 0xcbf2_9ce4_8422_2325;
                for b in &bytes {
                    h = (h ^ *b as u64).wrapping_mul(0x100_0000_01b3);
                }
                out.insert(
                    p.strip_prefix(root)?.to_string_lossy().into_owned(),
                    (h, bytes.len()),
                );
            }
        }
    }
    Ok(out)
}

/// A temporary directory, in RAM where the machine has it (`ndt_testkit::scratch`).
fn tempdir() -> tempfile::TempDir {
    ndt_testkit::scratch::ram_tempdir().expect("temporary directory")
}

/// One tiny benchmark shared by the layout tests (generated once per test binary), in this
/// process's scratch folder: a `static` is never dropped, so a `TempDir` here would be left
/// behind by every run; the next run removes this one.
fn tiny() -> &'static (PathBuf, Summary) {
    static CELL: OnceLock<(PathBuf, Summary)> = OnceLock::new();
    CELL.get_or_init(|| {
        let dir = ndt_testkit::scratch::process_dir("synth_tiny").expect("scratch folder");
        let summary =
            ndt_synth::generate(&SynthConfig::tiny(1), &dir, &|_| {}).expect("generate tiny");
        (dir, summary)
    })
}

fn read_f64(path: &Path) -> Result<Vec<f64>> {
    let b = std::fs::read(path).map_err(io(path))?;
    assert_eq!(b.len() % 8, 0, "{}", path.display());
    Ok(b.chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
        .collect())
}

fn read_csv(path: &Path) -> Result<Vec<(i64, f64, f64)>> {
    let text = std::fs::read_to_string(path).map_err(io(path))?;
    let mut lines = text.lines();
    assert_eq!(
        lines.next(),
        Some("timestamp,northing,easting"),
        "{}",
        path.display()
    );
    let mut rows = Vec::new();
    for l in lines {
        let f: Vec<&str> = l.split(',').collect();
        assert_eq!(f.len(), 3, "{l}");
        assert_eq!(
            f[1].split('.').nth(1).map(str::len),
            Some(6),
            "six decimals: {l}"
        );
        rows.push((f[0].parse()?, f[1].parse()?, f[2].parse()?));
    }
    Ok(rows)
}

fn in_test_region(n: f64, e: f64) -> bool {
    TEST_REGION_CENTRES.iter().any(|c| {
        (n - c[0]).abs() < TEST_REGION_HALF_WIDTH_M && (e - c[1]).abs() < TEST_REGION_HALF_WIDTH_M
    })
}

#[test]
fn same_seed_gives_byte_identical_output_and_other_seeds_other_cities() -> Result<()> {
    let (dir, _) = tiny();
    let again = tempdir();
    ndt_synth::generate(&SynthConfig::tiny(1), again.path(), &|_| {})?;
    let (a, b) = (hash_tree(dir.as_path())?, hash_tree(again.path())?);
    assert!(a.len() > 300, "only {} files", a.len());
    assert_eq!(a, b, "same seed and preset must give byte-identical files");
    // Another seed: another city (street jitter, lots, archetypes) and other submaps.
    let (c1, c2) = (
        City::generate(&SynthConfig::tiny(1)),
        City::generate(&SynthConfig::tiny(2)),
    );
    assert_ne!(c1.footprints, c2.footprints);
    assert_ne!(c1.routes[0].points(), c2.routes[0].points());
    Ok(())
}

#[test]
fn layouts_and_formats_follow_oxford() -> Result<()> {
    let (dir, summary) = tiny();
    let root = dir.as_path();
    assert_eq!(summary.runs.len(), 3);
    let raw_ext = std::fs::read_to_string(root.join("raw/extrinsics/lms_front.txt"))?;
    assert_eq!(
        raw_ext.trim(),
        "1.7589 0.2268 1.0411 -0.0437 -1.4572 0.0356"
    );
    let mut test_inside = 0;
    let mut train_outside = 0;
    for run in &summary.runs {
        // Folder name YYYY-MM-DD-HH-MM-SS.
        let parts: Vec<&str> = run.name.split('-').collect();
        assert_eq!(parts.len(), 6, "{}", run.name);
        assert!(parts.iter().all(|p| p.chars().all(|c| c.is_ascii_digit())));
        // Raw run.
        let raw = root.join("raw").join(&run.name);
        let ins = std::fs::read_to_string(raw.join("gps/ins.csv"))?;
        let mut lines = ins.lines();
        assert_eq!(lines.next(), Some(INS_CSV_HEADER));
        let first: Vec<&str> = lines.next().ok_or("empty ins.csv")?.split(',').collect();
        assert_eq!(first.len(), 15);
        let northing: f64 = first[5].parse()?;
        assert!(
            (5_734_000.0..5_737_000.0).contains(&northing),
            "northing {northing}"
        );
        let stamps = std::fs::read_to_string(raw.join("lms_front.timestamps"))?;
        let stamps: Vec<i64> = stamps
            .lines()
            .map(|l| l.split(' ').next().unwrap_or("").parse())
            .collect::<std::result::Result<_, _>>()?;
        assert_eq!(stamps.len(), run.scans);
        assert!(
            stamps.windows(2).all(|w| w[1] - w[0] == 20_000),
            "50 Hz scans"
        );
        for &t in stamps.iter().step_by(97) {
            let v = read_f64(&raw.join("lms_front").join(format!("{t}.bin")))?;
            assert_eq!(v.len() % 3, 0);
            assert!(
                v.len() / 3 <= 541 && v.len() / 3 > 100,
                "{} returns",
                v.len() / 3
            );
            assert!(
                v.chunks_exact(3)
                    .all(|p| p[0].hypot(p[1]) <= 50.0 && (0.0..=1.0).contains(&p[2]))
            );
        }
        // Benchmark and dense submaps.
        for (dir_name, csv, train) in [
            (
                SubmapSet::Training.cloud_dir(),
                SubmapSet::Training.csv_name(),
                true,
            ),
            (
                SubmapSet::Test.cloud_dir(),
                SubmapSet::Test.csv_name(),
                false,
            ),
        ] {
            let bench = root.join("benchmark_datasets/oxford").join(&run.name);
            let rows = read_csv(&bench.join(csv))?;
            assert_eq!(
                rows.len(),
                if train {
                    run.train_submaps
                } else {
                    run.test_submaps
                }
            );
            assert_eq!(
                read_csv(&root.join("dense/oxford").join(&run.name).join(csv))?,
                rows
            );
            for (t, n, e) in &rows {
                let v = read_f64(&bench.join(dir_name).join(format!("{t}.bin")))?;
                assert_eq!(v.len(), 4096 * 3, "98,304 bytes");
                assert!(v.iter().all(|x| x.abs() <= 1.0));
                let dense = read_f64(
                    &root
                        .join("dense/oxford")
                        .join(&run.name)
                        .join(dir_name)
                        .join(format!("{t}.bin")),
                )?;
                assert!(dense.len() / 3 > 1000);
                match (train, in_test_region(*n, *e)) {
                    (false, true) => test_inside += 1,
                    (true, false) => train_outside += 1,
                    _ => {}
                }
            }
        }
    }
    assert!(
        test_inside >= 10,
        "{test_inside} test submaps inside the official test regions"
    );
    assert!(
        train_outside >= 10,
        "{train_outside} training submaps outside them"
    );
    Ok(())
}

/// Mean distance from (a sample of) `a`'s points to their nearest neighbour in `b`, both in their
/// own submap frame (first scan's INS axes, centroid origin): a shape comparison, as a place
/// recognition method sees the clouds.
fn nn_mean(a: &BuiltSubmap, b: &BuiltSubmap) -> f64 {
    let step = (a.dense_m.len() / 400).max(1);
    let d: Vec<f64> = a
        .dense_m
        .iter()
        .step_by(step)
        .map(|p| {
            b.dense_m
                .iter()
                .map(|q| (p - q).norm_squared())
                .fold(f64::INFINITY, f64::min)
                .sqrt()
        })
        .collect();
    d.iter().sum::<f64>() / d.len() as f64
}

fn preview(run: usize) -> &'static [BuiltSubmap] {
    static CELL: OnceLock<Vec<Vec<BuiltSubmap>>> = OnceLock::new();
    &CELL.get_or_init(|| {
        (0..2)
            .map(|r| {
                ndt_synth::preview_run(&SynthConfig::tiny(1), r)
                    .expect("preview")
                    .3
            })
            .collect()
    })[run]
}

#[test]
fn submaps_have_real_benchmark_density() {
    let (_, summary) = tiny();
    for run in &summary.runs {
        let segments = run.train_submaps + run.test_submaps + run.dropped;
        assert!(
            run.dropped * 10 <= segments,
            "{}: {} of {segments} segments dropped",
            run.name,
            run.dropped
        );
    }
    for s in preview(0) {
        // PointNetVLAD needs >= 4096 points after ground removal; real submaps hold tens of thousands.
        assert!(
            (4096..200_000).contains(&s.n_ground_removed),
            "{}",
            s.n_ground_removed
        );
    }
}

#[test]
fn revisits_share_structure_but_differ() {
    let (a, b) = (preview(0), preview(1));
    let mut same = Vec::new();
    let mut far = Vec::new();
    for sa in a {
        for sb in b {
            let d = (sa.centroid_ne[0] - sb.centroid_ne[0])
                .hypot(sa.centroid_ne[1] - sb.centroid_ne[1]);
            if d < 4.0 {
                same.push(nn_mean(sa, sb));
            } else if d > 150.0 && far.len() < 20 {
                far.push(nn_mean(sa, sb));
            }
        }
    }
    assert!(
        same.len() >= 5 && !far.is_empty(),
        "{} same-place pairs",
        same.len()
    );
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let (ms, mf) = (mean(&same), mean(&far));
    eprintln!(
        "mean NN distance: same place {ms:.3} m ({} pairs), distant {mf:.3} m",
        same.len()
    );
    assert!(ms < 0.25 * mf, "same place {ms:.2} m vs distant {mf:.2} m");
    // Re-visits are not copies: lane offset, INS noise, parked cars, pedestrians, foliage.
    assert!(ms > 0.05, "same-place submaps nearly identical ({ms:.3} m)");
    for s in a.iter().take(3) {
        assert!(nn_mean(s, s) < 1e-9);
    }
}

#[test]
fn presets_are_valid_and_sized() -> Result<()> {
    for (name, runs) in [
        ("tiny", 3),
        ("small", 8),
        ("oxford", 44),
        ("oxford-eval", 23),
    ] {
        let preset: Preset = name.parse().expect("preset");
        assert_eq!(preset.name(), name);
        let c = preset.config(3);
        assert_eq!(c.preset, preset);
        c.validate().expect("valid");
        assert_eq!(c.runs.n_runs, runs);
        let json = serde_json::to_string(&c).expect("json");
        let back: SynthConfig = serde_json::from_str(&json).expect("parse");
        assert_eq!(back, c);
        assert!(json.contains(&format!("\"preset\":\"{name}\"")), "{json}");
    }
    // The evaluation city: the oxford city and route, denser test submaps.
    let (eval, oxford) = (SynthConfig::oxford_eval(3), SynthConfig::oxford(3));
    assert_eq!(
        (eval.route.clone(), eval.city.clone()),
        (oxford.route, oxford.city)
    );
    assert_eq!(eval.submaps.test_spacing_m, 13.0);
    assert_eq!(eval.runs.partial_fraction, 0.0);
    let err = "huge".parse::<Preset>().expect_err("no such preset");
    assert!(
        err.to_string().contains("tiny, small, oxford"),
        "the error lists the presets: {err}"
    );
    let outputs: Vec<Output> = ["raw", "dense"]
        .iter()
        .map(|s| s.parse())
        .collect::<std::result::Result<_, _>>()?;
    assert_eq!(
        Outputs::only(&outputs),
        Outputs {
            raw: true,
            benchmark: false,
            dense: true
        }
    );
    assert_eq!("velodyne32".parse::<LidarKind>()?, LidarKind::Velodyne32);
    assert!("lidar2".parse::<LidarKind>().is_err());
    Ok(())
}

#[test]
fn oxford_raw_pipeline_rebuilds_our_dense_submaps_from_the_raw_runs() -> Result<()> {
    use ndt_data::oxford::BadInput;
    use ndt_data::oxford::raw::{DenseSubmapConfig, Extrinsics, RawRun};
    let (dir, summary) = tiny();
    let ext = Extrinsics::from_dir(&dir.as_path().join("raw/extrinsics"))?;
    // The synthetic runs have no car park to skip at the start and end.
    let cfg = DenseSubmapConfig {
        skip_first_scans: 0,
        skip_last_scans: 0,
        ..Default::default()
    };
    for run in &summary.runs {
        let raw = RawRun::new(dir.as_path().join("raw").join(&run.name));
        let mut skipped = Vec::new();
        let theirs =
            raw.dense_submaps(SubmapSet::Test, &ext, &cfg, BadInput::Error, &mut skipped)?;
        let ours = read_csv(
            &dir.as_path()
                .join("dense/oxford")
                .join(&run.name)
                .join(SubmapSet::Test.csv_name()),
        )?;
        let diff = theirs.len().abs_diff(ours.len());
        assert!(
            diff <= 2 + ours.len() / 10,
            "{}: {} submaps from raw vs {} written",
            run.name,
            theirs.len(),
            ours.len()
        );
        // Disjoint 20 m segments of the same trajectory: their phases may differ by up to 10 m.
        let close = theirs
            .iter()
            .filter(|t| {
                ours.iter()
                    .any(|o| (o.1 - t.position.northing_m).hypot(o.2 - t.position.easting_m) < 10.0)
            })
            .count();
        assert!(
            close * 10 >= theirs.len() * 9,
            "{}: only {close} of {} rebuilt submaps near ours",
            run.name,
            theirs.len()
        );
    }
    Ok(())
}

/// The baselines score the tiny benchmark's test sets: every run a database, queries inside the
/// test regions, recalls in percent.
#[test]
fn baselines_evaluate_the_test_sets() -> Result<()> {
    let (dir, summary) = tiny();
    let report = ndt_synth::baseline::evaluate_baselines(dir.as_path())?;
    assert_eq!(report.runs, summary.runs.len());
    assert_eq!(report.database_submaps, summary.test_submaps());
    assert!(report.queries > 0 && report.queries < report.database_submaps);
    assert_eq!(report.recalls.len(), ndt_synth::baseline::BASELINES.len());
    for r in &report.recalls {
        for v in [r.recall_at_1, r.recall_at_1_percent] {
            assert!((0.0..=100.0).contains(&v), "{}: {v}", r.name);
        }
    }
    Ok(())
}
