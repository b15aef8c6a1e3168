//! A miniature Oxford benchmark written by the tests in the exact official layout, with real
//! Oxford coordinates (the test region p1 selects queries), and its hand-checked expectations.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Vector3};
use ndt_core::NdtCell;
use ndt_data::DataError;
use ndt_sample::SamplerConfig;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

pub type Result<T> = std::result::Result<T, DataError>;

pub fn io(path: &Path) -> impl FnOnce(std::io::Error) -> DataError + '_ {
    move |source| DataError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// The three runs, sorted.
pub const RUNS: [&str; 3] = [
    "2015-01-01-10-00-00",
    "2015-02-01-10-00-00",
    "2015-03-01-10-00-00",
];

/// Far from every test region.
pub const N0: f64 = 5_735_000.0;
pub const E0: f64 = 621_000.0;
/// Inside test region p1 (centre 5735712.768124, 620084.402381).
pub const PN: f64 = 5_735_700.0;
pub const PE: f64 = 620_080.0;

/// Training rows (northing, easting) per run; run 0's last row lies in the test region p1.
pub fn training_rows() -> [Vec<(f64, f64)>; 3] {
    [
        vec![(N0, E0), (N0 + 10.0, E0), (N0 + 50.0, E0), (PN, PE)],
        vec![(N0 + 5.0, E0), (N0 + 50.5, E0), (N0 + 200.0, E0)],
        vec![(N0, E0 + 10.000_001)],
    ]
}

/// Test rows per run.
pub fn test_rows() -> [Vec<(f64, f64)>; 3] {
    [
        vec![(PN, PE), (PN, PE + 25.0), (N0, E0)],
        vec![(PN + 25.0, PE), (PN + 100.0, PE + 100.0)],
        vec![(PN + 3.0, PE + 4.0), (N0, E0)],
    ]
}

/// Hand-checked training tuples over the rows [a0, a1, a2, b0, b1, b2, c0] (a3 is in the test
/// region): (positives, negatives). Distances: a0-a1 10 (positive, boundary), a0-a2 50 (not a
/// negative, boundary), a0-b1 50.5 (negative), a0-c0 10.000001 (neither), a2-c0 50.99 (negative).
pub fn expected_tuples() -> Vec<(Vec<usize>, Vec<usize>)> {
    vec![
        (vec![1, 3], vec![4, 5]),
        (vec![0, 3], vec![5]),
        (vec![4], vec![5, 6]),
        (vec![0, 1], vec![5]),
        (vec![2], vec![0, 5, 6]),
        (vec![], vec![0, 1, 2, 3, 4, 6]),
        (vec![], vec![2, 4, 5]),
    ]
}

/// Hand-checked queries per run: (database index of the query, {run: true neighbours}).
/// A0-B0 is exactly 25 m (a true neighbour, boundary included).
/// One expected query: its database index and its true neighbours per other run.
pub type ExpectedQuery = (usize, Vec<(usize, Vec<usize>)>);

pub fn expected_queries() -> Vec<Vec<ExpectedQuery>> {
    vec![
        vec![
            (0, vec![(1, vec![0]), (2, vec![0])]),
            (1, vec![(1, vec![]), (2, vec![0])]),
        ],
        vec![
            (0, vec![(0, vec![0]), (2, vec![0])]),
            (1, vec![(0, vec![]), (2, vec![])]),
        ],
        vec![(0, vec![(0, vec![0, 1]), (1, vec![0])])],
    ]
}

pub fn timestamp(run: usize, set: usize, row: usize) -> i64 {
    1_420_106_400_000_000
        + (run as i64) * 10_000_000_000
        + (set as i64) * 1_000_000_000
        + (row as i64) * 1_000_000
}

/// A small structured cloud (metres-like units), deterministic.
pub fn cloud_xyz(seed: u64, n: usize) -> Vec<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .flat_map(|_| {
            [
                rng.random_range(0.0..10.0),
                rng.random_range(0.0..10.0),
                rng.random_range(0.0..3.0),
            ]
        })
        .collect()
}

fn write_bin(path: &Path, xyz: &[f64]) -> Result<()> {
    let bytes: Vec<u8> = xyz.iter().flat_map(|v| v.to_le_bytes()).collect();
    std::fs::create_dir_all(path.parent().unwrap_or(Path::new("."))).map_err(io(path))?;
    std::fs::write(path, bytes).map_err(io(path))
}

fn write_csv(path: &Path, rows: &[(i64, f64, f64)]) -> Result<()> {
    let mut text = String::from("timestamp,northing,easting\n");
    for (t, n, e) in rows {
        text.push_str(&format!("{t},{n:.6},{e:.6}\n"));
    }
    std::fs::write(path, text).map_err(io(path))
}

/// Official cells with `n` random cells.
pub fn official_cells(seed: u64, n: usize) -> Vec<NdtCell> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| NdtCell {
            mean: Vector3::new(rng.random(), rng.random(), rng.random()),
            cov: Matrix3::from_diagonal(&Vector3::new(1e-3, 2e-3, 3e-3)),
            n_points: 0,
        })
        .collect()
}

/// Cells per official file in the fixture.
pub const OFFICIAL_N: usize = 8;

/// Writes the benchmark fixture under `root` (`root/oxford/<run>/...`): CSVs, a 300-point
/// `.bin` per row, official cell files with [`OFFICIAL_N`] cells, and two entries that are not
/// runs (a hidden folder and a plain file).
pub fn write_benchmark(root: &Path) -> Result<()> {
    let oxford = root.join("oxford");
    std::fs::create_dir_all(oxford.join(".hidden")).map_err(io(&oxford))?;
    std::fs::write(oxford.join("README.txt"), "not a run").map_err(io(&oxford))?;
    for (r, run) in RUNS.iter().enumerate() {
        let dir = oxford.join(run);
        for (s, (rows, cloud_dir, csv, ndt_dir)) in [
            (
                training_rows()[r].clone(),
                "pointcloud_20m_10overlap",
                "pointcloud_locations_20m_10overlap.csv",
                "output_files_2k",
            ),
            (
                test_rows()[r].clone(),
                "pointcloud_20m",
                "pointcloud_locations_20m.csv",
                "output_files_2k_20",
            ),
        ]
        .into_iter()
        .enumerate()
        {
            let mut csv_rows = Vec::new();
            for (i, &(n, e)) in rows.iter().enumerate() {
                let ts = timestamp(r, s, i);
                csv_rows.push((ts, n, e));
                write_bin(
                    &dir.join(cloud_dir).join(format!("{ts}.bin")),
                    &cloud_xyz(ts as u64, 300),
                )?;
                let cells = official_cells(ts as u64, OFFICIAL_N);
                ndt_data::cell_io::write_official_cells(
                    &dir.join(ndt_dir).join(format!("cloud_{i}_ndt.bin")),
                    &cells,
                )?;
            }
            write_csv(&dir.join(csv), &csv_rows)?;
        }
    }
    Ok(())
}

/// A sampler for the tiny clouds.
pub fn tiny_sampler() -> SamplerConfig {
    SamplerConfig {
        n_cells: 8,
        radius: 2.0,
        ..SamplerConfig::paper()
    }
}

/// Every file under `dir`, recursively, sorted.
pub fn all_files(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        if let Ok(entries) = std::fs::read_dir(&d) {
            for e in entries.flatten() {
                let p = e.path();
                if p.is_dir() {
                    stack.push(p);
                } else {
                    out.push(p);
                }
            }
        }
    }
    out.sort();
    out
}

/// True if some file under `dir` is a temporary file of an atomic write.
pub fn has_temp_files(dir: &Path) -> bool {
    all_files(dir).iter().any(|p| {
        p.file_name()
            .is_some_and(|n| n.to_string_lossy().contains(".tmp-"))
    })
}
