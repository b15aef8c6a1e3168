//! Non-learned place descriptors for the difficulty check of the synthetic benchmark, computed on
//! the normalised 4096-point benchmark clouds (coordinates in `[-1, 1]`):
//! - [`ring_height_descriptor`]: occupancy histogram over (radial ring, height) bins, yaw
//!   invariant (like Scan Context's ring key); `[rings * heights]` values, L2-normalised.
//! - [`bev_occupancy_descriptor`]: bird's-eye occupancy grid `[cells * cells]` over x and y,
//!   L2-normalised (not yaw invariant; the runs drive the route in one direction).
//!
//! [`evaluate_baselines`] scores both on the test sets of a generated benchmark with the
//! official protocol (`ndt_eval`): every run a database, the queries inside the test regions.

use std::path::Path;

use nalgebra::Point3;
use ndt_data::oxford::{
    BadInput, BenchmarkLayout, EvalOptions, PlaceNaming, RunPlaces, SubmapSet, eval_sets,
};
use ndt_places::Place;
use rayon::prelude::*;

use crate::SynthError;

/// A non-learned descriptor of a normalised benchmark cloud.
pub type BaselineDescriptor = fn(&[Point3<f64>]) -> Vec<f32>;

/// The baselines [`evaluate_baselines`] scores: name and descriptor.
pub const BASELINES: [(&str, BaselineDescriptor); 2] = [
    ("ring-height histogram (20x8)", |p| {
        ring_height_descriptor(p, 20, 8)
    }),
    ("bird's-eye occupancy (32x32)", |p| {
        bev_occupancy_descriptor(p, 32)
    }),
];

/// The recall of one baseline.
#[derive(Debug, Clone, PartialEq)]
pub struct BaselineRecall {
    /// The baseline's name (of [`BASELINES`]).
    pub name: &'static str,
    /// Average Recall@1, percent.
    pub recall_at_1: f64,
    /// Average Recall@1%, percent.
    pub recall_at_1_percent: f64,
}

/// What [`evaluate_baselines`] measured.
#[derive(Debug, Clone, PartialEq)]
pub struct BaselineReport {
    /// Runs (each a database).
    pub runs: usize,
    /// Database submaps over all runs.
    pub database_submaps: usize,
    /// Queries inside the test regions over all runs.
    pub queries: usize,
    /// One entry per baseline, in [`BASELINES`] order.
    pub recalls: Vec<BaselineRecall>,
}

/// Scores [`BASELINES`] on the test sets (`pointcloud_20m`) of every run under
/// `out/benchmark_datasets/oxford` (what [`crate::generate`] writes), official protocol.
pub fn evaluate_baselines(out: &Path) -> Result<BaselineReport, SynthError> {
    let layout = BenchmarkLayout::new(out.join("benchmark_datasets"));
    let mut runs = Vec::new();
    for run in layout.list_runs()? {
        let locations =
            layout.read_locations(&run, SubmapSet::Test, BadInput::Error, &mut Vec::new())?;
        let places = locations
            .iter()
            .map(|loc| {
                Place::new(
                    PlaceNaming::Benchmark.file(&run, SubmapSet::Test, loc),
                    loc.position,
                )
            })
            .collect();
        runs.push(RunPlaces { run, places });
    }
    let sets = eval_sets(&runs, &EvalOptions::default());
    // Every query is also a database place: each cloud is read and described once, then laid
    // out in the evaluation's order.
    let distinct = ndt_eval::DistinctPlaces::of(&sets);
    let clouds: Vec<ndt_core::Cloud> = distinct
        .places
        .par_iter()
        .map(|p| ndt_data::cloud_io::read_pointnetvlad_bin(&layout.resolve(&p.file)))
        .collect::<Result<_, _>>()?;
    let mut recalls = Vec::new();
    for (name, describe) in BASELINES {
        let rows: Vec<Vec<f32>> = clouds.par_iter().map(|c| describe(c.points())).collect();
        let dim = rows.first().map_or(0, Vec::len);
        let flat: Vec<f32> = rows.concat();
        let rows = ndt_index::Descriptors::from_vec(flat, dim, name)?;
        let descriptors = ndt_eval::RunDescriptors::from_flat(&sets, &distinct.expand(&rows)?)?;
        let results = ndt_eval::evaluate(&sets, &descriptors)?;
        recalls.push(BaselineRecall {
            name,
            recall_at_1: results.average_recall_at_1(),
            recall_at_1_percent: results.average_recall_at_1_percent,
        });
    }
    Ok(BaselineReport {
        runs: sets.databases.len(),
        database_submaps: sets.databases.iter().map(Vec::len).sum(),
        queries: sets.queries.iter().map(Vec::len).sum(),
        recalls,
    })
}

fn l2_normalised(mut v: Vec<f32>) -> Vec<f32> {
    let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    if n > 0.0 {
        v.iter_mut().for_each(|x| *x /= n);
    }
    v
}

/// The (ring, height) occupancy histogram: `rings` radial bins over `r = hypot(x, y)` in `[0, 1]`
/// and `heights` bins over `z` in `[-1, 1]`; square-rooted counts, L2-normalised.
pub fn ring_height_descriptor(points: &[Point3<f64>], rings: usize, heights: usize) -> Vec<f32> {
    let mut h = vec![0f32; rings * heights];
    for p in points {
        let r = p.x.hypot(p.y);
        if r >= 1.0 {
            continue;
        }
        let ri = ((r * rings as f64) as usize).min(rings - 1);
        let zi = (((p.z + 1.0) / 2.0 * heights as f64).max(0.0) as usize).min(heights - 1);
        h[ri * heights + zi] += 1.0;
    }
    l2_normalised(h.into_iter().map(f32::sqrt).collect())
}

/// The bird's-eye occupancy grid: `cells x cells` bins over `x, y` in `[-1, 1]`; square-rooted
/// counts, L2-normalised.
pub fn bev_occupancy_descriptor(points: &[Point3<f64>], cells: usize) -> Vec<f32> {
    let mut h = vec![0f32; cells * cells];
    let bin = |v: f64| (((v + 1.0) / 2.0 * cells as f64).max(0.0) as usize).min(cells - 1);
    for p in points {
        h[bin(p.x) * cells + bin(p.y)] += 1.0;
    }
    l2_normalised(h.into_iter().map(f32::sqrt).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn descriptors_are_unit_and_ring_is_yaw_invariant() {
        let pts: Vec<Point3<f64>> = (0..500)
            .map(|i| {
                let a = i as f64 * 0.37;
                Point3::new(
                    0.6 * a.cos() * (i % 7) as f64 / 7.0,
                    0.6 * a.sin(),
                    -0.9 + (i % 11) as f64 * 0.15,
                )
            })
            .collect();
        let rot: Vec<Point3<f64>> = pts.iter().map(|p| Point3::new(-p.y, p.x, p.z)).collect();
        let (a, b) = (
            ring_height_descriptor(&pts, 20, 8),
            ring_height_descriptor(&rot, 20, 8),
        );
        assert_eq!(a.len(), 160);
        assert!((a.iter().map(|x| x * x).sum::<f32>() - 1.0).abs() < 1e-5);
        assert!(a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-6));
        let c = bev_occupancy_descriptor(&pts, 32);
        assert_eq!(c.len(), 1024);
        assert!((c.iter().map(|x| x * x).sum::<f32>() - 1.0).abs() < 1e-5);
    }
}
