//! Load time of a prepared directory's set files: the JSON parse (what `Prepared` did before
//! the cache) against the bincode cache (`ndt_data::oxford::load_cached`, what it does now).
//!
//! ```text
//! cargo run --release -p ndt-data --example sets_cache_timing [-- PREPARED_DIR]
//! ```
//!
//! With a prepared directory its `training.json` and `evaluation.json` are timed (the cache
//! files are written under `PREPARED_DIR/cache/` as a normal load would). Without one, sets of
//! the Oxford benchmark's size are built in a temporary directory: 44 training runs of about
//! 493 submaps each (21.7 k training rows, PointNetVLAD's count) along one 10 km route with
//! the official radii (10 m positives, 50 m near lists), and 23 evaluation runs. Each number is
//! the fastest of 5 loads (the files are in the page cache).

use std::path::{Path, PathBuf};
use std::time::Instant;

use ndt_data::DataError;
use ndt_data::oxford::{
    CacheOutcome, EvalOptions, RunPlaces, TEST_REGION_CENTRES, TrainingOptions, cache_path,
    eval_sets, load_cached, training_set,
};
use ndt_data::sets::TrainingSet;
use ndt_places::{EvalSets, Place};

/// Milliseconds of the fastest of 5 runs of `f`.
fn best_ms<T>(mut f: impl FnMut() -> Result<T, DataError>) -> Result<f64, DataError> {
    let mut best = f64::INFINITY;
    for _ in 0..5 {
        let t = Instant::now();
        std::hint::black_box(f()?);
        best = best.min(t.elapsed().as_secs_f64() * 1e3);
    }
    Ok(best)
}

fn time<T: serde::Serialize + serde::de::DeserializeOwned + PartialEq>(
    json: &Path,
    read_json: fn(&Path) -> Result<T, DataError>,
) -> Result<(), DataError> {
    let _ = std::fs::remove_file(cache_path(json));
    let json_ms = best_ms(|| read_json(json))?;
    let t = Instant::now();
    let (first, outcome) = load_cached(json, |_| read_json(json))?;
    let miss_ms = t.elapsed().as_secs_f64() * 1e3;
    assert_eq!(outcome, CacheOutcome::Miss);
    let hit_ms = best_ms(|| {
        let (v, o) = load_cached(json, |_| read_json(json))?;
        assert_eq!(o, CacheOutcome::Hit);
        Ok(v)
    })?;
    assert!(load_cached(json, |_| read_json(json))?.0 == first);
    let size = |p: &Path| {
        std::fs::metadata(p)
            .map(|m| m.len() as f64 / 1e6)
            .unwrap_or(0.0)
    };
    println!(
        "{}: JSON {:.1} MB parse {json_ms:.1} ms | cache {:.1} MB: first load (parse + write) \
         {miss_ms:.1} ms, cached load {hit_ms:.1} ms ({:.1}x)",
        json.file_name().unwrap_or_default().to_string_lossy(),
        size(json),
        size(&cache_path(json)),
        json_ms / hit_ms
    );
    Ok(())
}

/// A 10 km closed route through the Oxford test regions: position at arc length `s` metres.
fn route(s: f64) -> [f64; 2] {
    let c = TEST_REGION_CENTRES;
    let pts = [
        c[0],
        c[1],
        c[2],
        c[3],
        [5_734_900.0, 619_300.0],
        [5_735_500.0, 619_500.0],
    ];
    let seg: Vec<f64> = (0..pts.len())
        .map(|i| {
            let (a, b) = (pts[i], pts[(i + 1) % pts.len()]);
            ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
        })
        .collect();
    let total: f64 = seg.iter().sum();
    let mut s = (s * total / 10_000.0).rem_euclid(total);
    for i in 0..pts.len() {
        if s <= seg[i] {
            let (a, b) = (pts[i], pts[(i + 1) % pts.len()]);
            let t = s / seg[i];
            return [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])];
        }
        s -= seg[i];
    }
    pts[0]
}

/// `runs` runs of `per_run` places every `spacing_m` along the route, each with its own start
/// and a few metres of lateral noise (deterministic LCG).
fn runs(runs: usize, per_run: usize, spacing_m: f64, folder: &str) -> Vec<RunPlaces> {
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let mut noise = move || {
        state = state
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        ((state >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 4.0
    };
    (0..runs)
        .map(|r| {
            let run = format!("2014-{:02}-{:02}-run{r:02}", 1 + r % 12, 1 + r % 28);
            let start = r as f64 * 4_321.0;
            let places = (0..per_run)
                .map(|i| {
                    let [n, e] = route(start + i as f64 * spacing_m);
                    Place {
                        file: format!(
                            "oxford/{run}/{folder}/{}.bin",
                            1_400_000_000_000_000u64 + i as u64
                        ),
                        position: ndt_places::Position::new(n + noise(), e + noise()),
                    }
                })
                .collect();
            RunPlaces { run, places }
        })
        .collect()
}

fn main() -> Result<(), DataError> {
    let arg = std::env::args_os().nth(1).map(PathBuf::from);
    let tmp;
    let dir = match arg {
        Some(d) => d,
        None => {
            tmp = tempfile::tempdir().map_err(|source| DataError::Io {
                path: std::env::temp_dir(),
                source,
            })?;
            let train = training_set(
                &runs(44, 493, 10.0, "pointcloud_20m_10overlap"),
                &TrainingOptions::default(),
            );
            train.write_json(&tmp.path().join("training.json"))?;
            let eval = eval_sets(
                &runs(23, 1_500, 6.7, "pointcloud_20m"),
                &EvalOptions::default(),
            );
            eval.write_json(&tmp.path().join("evaluation.json"))?;
            println!(
                "Oxford-size sets: {} training rows, {} evaluation runs x {} database rows",
                train.len(),
                eval.databases.len(),
                eval.databases[0].len()
            );
            tmp.path().to_path_buf()
        }
    };
    time(&dir.join("training.json"), TrainingSet::read_json)?;
    time(&dir.join("evaluation.json"), |p| {
        Ok(EvalSets::read_json(p)?)
    })?;
    Ok(())
}
