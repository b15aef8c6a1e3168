//! The filter G end to end: exact counts, determinism, brute-force cells, degenerate inputs.

#[path = "../../../benches/lib.rs"]
#[allow(dead_code)]
mod fixtures;

use nalgebra::{Matrix3, Point3, Vector3};
use ndt_core::{Cloud, symmetric_eigenvalues};
use ndt_sample::{
    Isa, RadiusSearch, SampleError, Sampler, SamplerConfig, sample_cells, sample_many,
};

type Result<T = ()> = std::result::Result<T, Box<dyn std::error::Error>>;

/// Brute-force cell of all points within `r` of `q` (two-pass, plain sums).
fn brute_force(
    points: &[Point3<f64>],
    q: &Point3<f64>,
    r: f64,
) -> (usize, Vector3<f64>, Matrix3<f64>) {
    let inside: Vec<_> = points
        .iter()
        .filter(|p| (*p - q).norm_squared() <= r * r)
        .collect();
    let n = inside.len() as f64;
    let mean = inside.iter().map(|p| p.coords).sum::<Vector3<f64>>() / n;
    let cov = inside
        .iter()
        .map(|p| (p.coords - mean) * (p.coords - mean).transpose())
        .sum::<Matrix3<f64>>()
        / (n - 1.0);
    (inside.len(), mean, cov)
}

fn small_config(k: usize, r: f64) -> SamplerConfig {
    SamplerConfig {
        n_cells: k,
        radius: r,
        ..SamplerConfig::paper()
    }
}

#[test]
fn urban_submap_gives_exactly_k_cells_equal_to_brute_force() -> Result {
    let cloud = fixtures::urban_submap(3);
    let config = SamplerConfig::paper();
    let s = sample_cells(&cloud, &config)?;
    assert_eq!(s.cells.len(), 2000);
    assert_eq!(s.seeds.len(), 2000);
    assert!(s.seeds_in_window, "{} seeds", s.n_seeds);
    let (lo, hi) = (3000.0 * 0.95, 3000.0 * 1.05);
    assert!((lo..=hi).contains(&(s.n_seeds as f64)));
    for (cell, seed) in s.cells.iter().zip(&s.seeds).step_by(37) {
        let (n, mean, cov) = brute_force(cloud.points(), seed, config.radius);
        assert_eq!(cell.n_points as usize, n);
        assert!(n >= config.min_points_per_cell);
        assert!((cell.mean - mean).norm() <= 1e-12 * (1.0 + mean.norm()));
        assert!((cell.cov - cov).abs().max() <= 1e-12 * (1.0 + cov.abs().max()));
    }
    Ok(())
}

#[test]
fn kd_tree_and_grid_backends_agree() -> Result {
    let cloud = fixtures::urban_submap(5);
    let grid = sample_cells(&cloud, &SamplerConfig::paper())?;
    let tree = sample_cells(
        &cloud,
        &SamplerConfig {
            radius_search: RadiusSearch::KdTree,
            ..SamplerConfig::paper()
        },
    )?;
    assert_eq!(grid.n_seeds, tree.n_seeds);
    assert_eq!(grid.n_usable, tree.n_usable);
    assert_eq!(grid.cells.len(), tree.cells.len());
    // Same seeds and point sets; the sums differ only by rounding (different order and shift).
    for (a, b) in grid.cells.iter().zip(&tree.cells) {
        assert_eq!(a.n_points, b.n_points);
        assert!((a.mean - b.mean).norm() < 1e-12);
        assert!((a.cov - b.cov).abs().max() < 1e-12);
    }
    Ok(())
}

#[test]
fn every_instruction_set_level_gives_the_same_cells() -> Result {
    // Every SIMD level this CPU runs (portable, AVX2, AVX-512), on the grid and KD-tree
    // backends, on dense submaps and a benchmark-style cloud: identical results, bit for bit.
    let levels = ndt_cpu::runnable();
    let names: Vec<&str> = levels.iter().map(|i| i.name()).collect();
    eprintln!("levels run: {names:?} ({})", ndt_cpu::describe());
    assert!(levels.contains(&Isa::Portable));
    let kd = SamplerConfig {
        radius_search: RadiusSearch::KdTree,
        ..SamplerConfig::paper()
    };
    let runs = [
        (fixtures::urban_submap(1), SamplerConfig::paper()),
        (fixtures::urban_submap(5), kd),
        (
            fixtures::pointnetvlad_cloud(2),
            SamplerConfig::pointnetvlad(),
        ),
    ];
    for (cloud, config) in &runs {
        let reference = Sampler::with_isa(config.clone(), Isa::Portable)?;
        assert_eq!(reference.isa(), Isa::Portable);
        let mut reference = reference;
        let want = reference.sample(cloud)?;
        for &isa in &levels {
            let mut sampler = Sampler::with_isa(config.clone(), isa)?;
            assert_eq!(sampler.isa(), isa);
            assert_eq!(sampler.sample(cloud)?, want, "level {isa}");
        }
        // The default level (`ndt_cpu::isa`, what `sample_cells` runs) gives the same.
        assert_eq!(sample_cells(cloud, config)?, want);
    }
    // A level above the CPU's is capped, never run.
    let top = Sampler::with_isa(SamplerConfig::paper(), Isa::Avx512)?;
    assert_eq!(top.isa(), ndt_cpu::detected());
    Ok(())
}

#[test]
fn same_input_same_output_on_any_thread_count() -> Result {
    let cloud = fixtures::urban_submap(7);
    let config = SamplerConfig::paper();
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    let four = rayon::ThreadPoolBuilder::new().num_threads(4).build()?;
    let a = one.install(|| sample_cells(&cloud, &config))?;
    let b = four.install(|| sample_cells(&cloud, &config))?;
    let c = sample_cells(&cloud, &config)?;
    assert_eq!(a, b);
    assert_eq!(a, c);
    Ok(())
}

#[test]
fn pointnetvlad_preset_on_a_benchmark_style_cloud() -> Result {
    let cloud = fixtures::pointnetvlad_cloud(2);
    assert_eq!(cloud.len(), 4096);
    assert!(
        cloud
            .points()
            .iter()
            .all(|p| p.iter().all(|v| v.abs() <= 1.0))
    );
    let p10 = |c: &SamplerConfig| -> Result<(usize, u32)> {
        let s = sample_cells(&cloud, c)?;
        let mut n: Vec<u32> = s.cells.iter().map(|c| c.n_points).collect();
        n.sort_unstable();
        Ok((s.cells.len(), n[n.len() / 10]))
    };
    let (len, preset_p10) = p10(&SamplerConfig::pointnetvlad())?;
    assert_eq!(len, 2000);
    assert!(
        preset_p10 >= 12,
        "preset cells are well supported: p10 = {preset_p10}"
    );
    // The paper's 0.8 m is about 0.035 benchmark units: balls of a handful of points.
    let metric = SamplerConfig {
        radius: 0.035,
        ..SamplerConfig::pointnetvlad()
    };
    let (_, metric_p10) = p10(&metric)?;
    assert!(
        metric_p10 < 8,
        "0.035 units gives sparse cells: p10 = {metric_p10}"
    );
    Ok(())
}

#[test]
fn many_clouds_in_parallel_match_one_by_one() -> Result {
    let clouds: Vec<Cloud> = (0..3).map(fixtures::pointnetvlad_cloud).collect();
    let config = SamplerConfig::pointnetvlad();
    let many = sample_many(&clouds, &config);
    for (cloud, r) in clouds.iter().zip(many) {
        assert_eq!(r?, sample_cells(cloud, &config)?);
    }
    Ok(())
}

#[test]
fn empty_cloud_is_an_error() {
    let err = sample_cells(&Cloud::default(), &SamplerConfig::paper()).unwrap_err();
    assert!(
        matches!(err, SampleError::EmptyCloud { needed: 2000 }),
        "{err}"
    );
    assert!(err.to_string().contains("empty"));
}

#[test]
fn fewer_points_than_cells_is_an_error_with_counts() -> Result {
    let cloud = Cloud::from_xyz(&(0..300).map(|i| i as f64 * 0.01).collect::<Vec<_>>())?;
    let err = sample_cells(&cloud, &SamplerConfig::paper()).unwrap_err();
    assert!(
        matches!(
            err,
            SampleError::TooFewPoints {
                points: 100,
                needed: 2000
            }
        ),
        "{err}"
    );
    assert!(err.to_string().contains("100 points"));
    Ok(())
}

#[test]
fn identical_points_are_an_error_not_a_hang() -> Result {
    let cloud = Cloud::new(vec![Point3::new(1.0, 2.0, 3.0); 50_000])?;
    let err = sample_cells(&cloud, &SamplerConfig::paper()).unwrap_err();
    assert!(
        matches!(
            err,
            SampleError::TooFewSeeds {
                seeds: 1,
                needed: 2000,
                ..
            }
        ),
        "{err}"
    );
    Ok(())
}

#[test]
fn sparse_cloud_has_too_few_usable_cells() -> Result {
    // 3000 points 5 m apart: every 0.8 m ball holds one point.
    let xyz: Vec<f64> = (0..3000)
        .flat_map(|i| [5.0 * (i % 60) as f64, 5.0 * (i / 60) as f64, 0.0])
        .collect();
    let cloud = Cloud::from_xyz(&xyz)?;
    let err = sample_cells(&cloud, &small_config(1000, 0.8)).unwrap_err();
    assert!(
        matches!(
            err,
            SampleError::TooFewCells {
                usable: 0,
                needed: 1000,
                ..
            }
        ),
        "{err}"
    );
    assert!(err.to_string().contains("try a larger radius"));
    Ok(())
}

#[test]
fn perfectly_planar_cloud_gives_flat_cells() -> Result {
    // 20k points on the plane z = 0.3 x - 0.2 y (tilted), jittered in-plane only.
    let mut state = 42u64;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let pts: Vec<Point3<f64>> = (0..20_000)
        .map(|_| {
            let (x, y) = (20.0 * next(), 20.0 * next());
            Point3::new(x, y, 0.3 * x - 0.2 * y)
        })
        .collect();
    let cloud = Cloud::new(pts)?;
    let s = sample_cells(&cloud, &SamplerConfig::paper())?;
    assert_eq!(s.cells.len(), 2000);
    for cell in &s.cells {
        let [l1, _, l3] = symmetric_eigenvalues(&cell.cov);
        assert!(
            l3.abs() <= 1e-9 * l1,
            "raw covariance stays planar: {l3} vs {l1}"
        );
    }
    Ok(())
}

#[test]
fn invalid_config_is_rejected() {
    let cloud = fixtures::pointnetvlad_cloud(0);
    for bad in [
        SamplerConfig {
            n_cells: 0,
            ..SamplerConfig::paper()
        },
        SamplerConfig {
            radius: -1.0,
            ..SamplerConfig::paper()
        },
        SamplerConfig {
            oversample: 1.02,
            ..SamplerConfig::paper()
        },
        SamplerConfig {
            tolerance: f64::NAN,
            ..SamplerConfig::paper()
        },
        SamplerConfig {
            min_points_per_cell: 1,
            ..SamplerConfig::paper()
        },
        SamplerConfig {
            eigen_floor_ratio: 1.5,
            ..SamplerConfig::paper()
        },
    ] {
        let err = sample_cells(&cloud, &bad).unwrap_err();
        assert!(matches!(err, SampleError::InvalidConfig { .. }), "{err}");
    }
}

#[test]
fn config_serde_round_trip_and_defaults() -> Result {
    let c = SamplerConfig::pointnetvlad();
    let json = serde_json::to_string(&c)?;
    assert_eq!(serde_json::from_str::<SamplerConfig>(&json)?, c);
    // Missing fields take the paper defaults.
    let partial: SamplerConfig = serde_json::from_str(r#"{"n_cells": 100}"#)?;
    assert_eq!(
        partial,
        SamplerConfig {
            n_cells: 100,
            ..SamplerConfig::default()
        }
    );
    assert_eq!(SamplerConfig::default(), SamplerConfig::paper());
    assert_eq!(
        (
            SamplerConfig::paper().n_cells,
            SamplerConfig::paper().radius
        ),
        (2000, 0.8)
    );
    Ok(())
}

/// Mean points per cell ball: the points one radius search returns.
fn mean_ball(s: &ndt_sample::Sampled) -> f64 {
    s.cells.iter().map(|c| c.n_points as f64).sum::<f64>() / s.cells.len() as f64
}

/// 20 tiled urban submaps (1M points over 400 m) against 5 of them (250k points over 100 m).
/// Linear, from the counts the sampler reports (not time): each voxel-size count pass reads
/// every point at most once and there are at most `max_voxel_iterations` of them at any size;
/// the seed count stays in the window around `oversample * n_cells` whatever the cloud size;
/// each radius search returns as many points at 1M as at 250k (the balls do not grow with the
/// cloud); pruning touches only the seeds. So the work is a bounded number of passes over the
/// points plus a size-independent amount per seed. Exact: the cells are the brute-force cells of
/// their seeds over all million points, and the KD-tree backend finds the same cells. The
/// wall-clock budget of this cloud lives in `cargo xtask bench` (`cells/million_points_*`,
/// 20 s) and the criterion bench `cells`.
#[test]
fn million_point_cloud_is_linear_and_exact() -> Result {
    let config = SamplerConfig::paper();
    let quarter = fixtures::tiled_urban(5, 250_000);
    let million = fixtures::tiled_urban(20, 1_000_000);
    assert_eq!((quarter.len(), million.len()), (250_000, 1_000_000));
    let small = sample_cells(&quarter, &config)?;
    let big = sample_cells(&million, &config)?;
    let target = config.seed_target();
    for (name, s, points) in [("250k", &small, quarter.len()), ("1M", &big, million.len())] {
        assert_eq!(s.cells.len(), 2000, "{name}");
        assert!(s.seeds_in_window, "{name}: {} seeds", s.n_seeds);
        let seeds = s.n_seeds as f64;
        assert!(
            (target * (1.0 - config.tolerance)..=target * (1.0 + config.tolerance))
                .contains(&seeds),
            "{name}: {seeds} seeds, target {target}"
        );
        assert!(s.voxel_iterations <= config.max_voxel_iterations, "{name}");
        eprintln!(
            "{name}: {points} points, {} count passes, {} seeds, {:.0} points per ball",
            s.voxel_iterations,
            s.n_seeds,
            mean_ball(s)
        );
    }
    let balls = mean_ball(&big) / mean_ball(&small);
    assert!(
        (0.5..=2.0).contains(&balls),
        "the radius searches grow with the cloud: {balls:.2}x the points per ball"
    );

    for (cell, seed) in big.cells.iter().zip(&big.seeds).step_by(41) {
        let (n, mean, cov) = brute_force(million.points(), seed, config.radius);
        assert_eq!(cell.n_points as usize, n);
        assert!((cell.mean - mean).norm() <= 1e-12 * (1.0 + mean.norm()));
        assert!((cell.cov - cov).abs().max() <= 1e-12 * (1.0 + cov.abs().max()));
    }
    // The KD-tree backend: the same seeds (step 1 sums them in another order, so to rounding)
    // and the same point sets.
    let tree = SamplerConfig {
        radius_search: RadiusSearch::KdTree,
        ..config
    };
    let tree = sample_cells(&million, &tree)?;
    assert_eq!((tree.n_seeds, tree.n_usable), (big.n_seeds, big.n_usable));
    for ((a, b), (sa, sb)) in tree
        .cells
        .iter()
        .zip(&big.cells)
        .zip(tree.seeds.iter().zip(&big.seeds))
    {
        assert!((sa - sb).norm() < 1e-9, "seed {sa} vs {sb}");
        assert_eq!(a.n_points, b.n_points);
        assert!((a.mean - b.mean).norm() < 1e-12);
        assert!((a.cov - b.cov).abs().max() < 1e-12);
    }
    Ok(())
}

#[test]
fn a_reused_sampler_gives_the_cells_of_a_fresh_one() -> Result {
    // Different clouds through one sampler (and through `sample_cells`' per-thread buffers),
    // including a failing one, each equal to a fresh sampler's result: no state leaks.
    let config = SamplerConfig {
        n_cells: 1000,
        ..SamplerConfig::paper()
    };
    let planar: Vec<Point3<f64>> = (0..40_000)
        .map(|i| Point3::new((i % 200) as f64 * 0.05, (i / 200) as f64 * 0.05, 0.0))
        .collect();
    let clouds = [
        fixtures::urban_submap(11),
        Cloud::new(planar)?,
        fixtures::urban_submap(12),
        Cloud::new(vec![Point3::new(1.0, 2.0, 3.0); 5_000])?,
        fixtures::urban_submap(11),
    ];
    let mut reused = Sampler::new(config.clone())?;
    for cloud in &clouds {
        let fresh = Sampler::new(config.clone())?.sample(cloud);
        let again = reused.sample(cloud);
        let cached = sample_cells(cloud, &config);
        match (fresh, again, cached) {
            (Ok(a), Ok(b), Ok(c)) => {
                assert_eq!(a, b);
                assert_eq!(a, c);
            }
            (Err(a), Err(b), Err(c)) => {
                assert_eq!(a.to_string(), b.to_string());
                assert_eq!(a.to_string(), c.to_string());
            }
            (a, b, c) => panic!("outcomes differ: {a:?} / {b:?} / {c:?}"),
        }
    }
    Ok(())
}
