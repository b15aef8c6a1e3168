//! #15 "one far outlier fails the whole cloud" and "silent nonsense": a failed voxel size search
//! names the far outliers (index and value) and suggests the crop, an overflowing bounding box is
//! an error (never `voxel size inf`), cells that are all one Gaussian are refused by
//! `check_not_degenerate`, and the units check warns about extents that do not fit the radius.

use nalgebra::Point3;
use ndt_core::Cloud;
use ndt_sample::{SampleError, SamplerConfig, check_extent, check_not_degenerate, sample_cells};
use rand::{Rng, SeedableRng};

type Result<T> = std::result::Result<T, Box<dyn std::error::Error>>;

/// 4096 points on the surfaces of a box in `[-1, 1]^3` (a benchmark-like cloud), seeded.
fn benchmark_like(seed: u64) -> Vec<Point3<f64>> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..4096)
        .map(|i| {
            let (a, b) = (rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
            let side = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
            match i % 3 {
                0 => Point3::new(side, a, b),
                1 => Point3::new(a, side, b),
                _ => Point3::new(a, b, side * 0.2),
            }
        })
        .collect()
}

/// The committed example scan (`data/examples/query.bin`: a PointNetVLAD float64 cloud of 4096
/// normalised points), read as raw little-endian triples.
fn example_scan() -> Result<Vec<Point3<f64>>> {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../data/examples/query.bin");
    let bytes = std::fs::read(path)?;
    Ok(bytes
        .chunks_exact(24)
        .map(|p| {
            let f = |i: usize| {
                let mut b = [0u8; 8];
                b.copy_from_slice(&p[8 * i..8 * i + 8]);
                f64::from_le_bytes(b)
            };
            Point3::new(f(0), f(1), f(2))
        })
        .collect())
}

fn config() -> SamplerConfig {
    SamplerConfig::pointnetvlad()
}

#[test]
fn the_clean_cloud_samples() -> Result<()> {
    let cloud = Cloud::new(benchmark_like(1))?;
    let sampled = sample_cells(&cloud, &config())?;
    assert_eq!(sampled.cells.len(), 2000);
    check_not_degenerate(&sampled, &config())?;
    assert_eq!(check_extent(&cloud, &config()), None);
    Ok(())
}

#[test]
fn one_far_outlier_is_named_with_its_index_and_value() -> Result<()> {
    // The scan samples; with one far point it did not (`only 473 distinct occupied voxels even
    // at voxel size 4.77e-2` for 1e5, `voxel size inf` for 1.7e308).
    assert_eq!(
        sample_cells(&Cloud::new(example_scan()?)?, &config())?
            .cells
            .len(),
        2000
    );
    for far in [1e5, 1.7e308, -1.7e308] {
        let mut points = example_scan()?;
        points.insert(1234, Point3::new(0.5, far, 0.25));
        let err = sample_cells(&Cloud::new(points)?, &config()).expect_err("sampled");
        let msg = err.to_string();
        assert!(
            matches!(err, SampleError::FarOutliers { .. }),
            "{far}: {msg}"
        );
        assert!(
            msg.contains(&format!("point 1234 at (5e-1, {far:e}, 2.5e-1)")),
            "{far}: {msg}"
        );
        assert!(msg.contains("1 point(s) lie far outside"), "{far}: {msg}");
        assert!(msg.contains("--max-range"), "{far}: {msg}");
        assert!(!msg.contains("inf"), "{far}: {msg}");
    }
    Ok(())
}

#[test]
fn an_overflowing_bounding_box_is_an_error_not_an_infinite_voxel_size() -> Result<()> {
    // Two far points on both sides: the extent overflows to inf.
    let mut points = example_scan()?;
    points.push(Point3::new(1.7e308, 0.0, 0.0));
    points.push(Point3::new(-1.7e308, 0.0, 0.0));
    let err = sample_cells(&Cloud::new(points)?, &config()).expect_err("sampled");
    let msg = err.to_string();
    match &err {
        SampleError::FarOutliers { cause, outliers } => {
            assert!(
                matches!(**cause, SampleError::ExtentOverflow { .. }),
                "{msg}"
            );
            assert_eq!(outliers.count, 2, "{msg}");
            assert_eq!(outliers.examples[0].0, 4096);
            assert_eq!(outliers.examples[1].0, 4097);
        }
        other => panic!("{other}"),
    }
    assert!(msg.contains("too large for a voxel grid"), "{msg}");
    Ok(())
}

#[test]
fn a_cloud_in_the_wrong_units_is_degenerate_and_warned_about() -> Result<()> {
    let tiny: Vec<Point3<f64>> = benchmark_like(3).iter().map(|p| p * 1e-10).collect();
    let cloud = Cloud::new(tiny)?;
    let warning = check_extent(&cloud, &config()).expect("a units warning");
    assert!(
        warning.extent <= 2e-10 && warning.extent >= 1.9e-10,
        "{warning:?}"
    );
    assert_eq!(warning.expected(), (0.5, 50.0));
    assert!(warning.to_string().contains("wrong units"), "{warning}");
    // Today the sampler makes its 2000 cells, all of one mean: refused by the check.
    let sampled = sample_cells(&cloud, &config())?;
    let err = check_not_degenerate(&sampled, &config()).expect_err("degenerate accepted");
    assert!(
        matches!(err, SampleError::DegenerateCells { cells: 2000, .. }),
        "{err}"
    );
    assert!(err.to_string().contains("same Gaussian"), "{err}");
    Ok(())
}

#[test]
fn the_metric_preset_on_a_normalised_cloud_and_the_reverse_are_warned_about() -> Result<()> {
    let normalised = Cloud::new(benchmark_like(4))?;
    let paper = SamplerConfig::paper(); // 0.8 m: 4 .. 400
    let w = check_extent(&normalised, &paper).expect("warning");
    assert!((w.extent - 2.0).abs() < 0.01, "{w:?}");
    let metric: Vec<Point3<f64>> = benchmark_like(4).iter().map(|p| p * 40.0).collect();
    let w = check_extent(&Cloud::new(metric)?, &config()).expect("warning");
    assert!((w.extent - 80.0).abs() < 0.5, "{w:?}");
    Ok(())
}
