//! Submaps the way oxford.md section 1 describes: 20 m trajectory segments (every 10 m for the
//! training set, every 20 m for the test set) of accumulated scans, ground plane removed (RANSAC,
//! 0.5 m), segments with fewer than 4096 points dropped; then the dense cloud (metres, centred on
//! its centroid) and the 4096-point normalised benchmark cloud (voxel size search, padding,
//! centroid, mean distance 0.5, negation, clip and refill).

use nalgebra::{Point3, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::config::SubmapConfig;

/// A trajectory segment: scan index range and the timestamp of its first scan.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Segment {
    /// First scan index.
    pub first: usize,
    /// One past the last scan index.
    pub end: usize,
}

/// Segments of `length_m` starting every `spacing_m` along the cumulative distance `dist_m` of
/// the scans (only complete segments).
pub fn segments(dist_m: &[f64], length_m: f64, spacing_m: f64) -> Vec<Segment> {
    let mut out = Vec::new();
    let Some(&total) = dist_m.last() else {
        return out;
    };
    let mut s0 = 0.0;
    while s0 + length_m <= total {
        let first = dist_m.partition_point(|&d| d < s0);
        let end = dist_m.partition_point(|&d| d < s0 + length_m);
        if end > first {
            out.push(Segment { first, end });
        }
        s0 += spacing_m;
    }
    out
}

fn voxel_keys(points: &[Point3<f64>], size: f64) -> Vec<u64> {
    points
        .iter()
        .map(|p| {
            let q = |v: f64| (((v / size).floor() as i64 + (1 << 20)) as u64) & 0x1F_FFFF;
            (q(p.x) << 42) | (q(p.y) << 21) | q(p.z)
        })
        .collect()
}

fn voxel_count(points: &[Point3<f64>], size: f64) -> usize {
    let mut k = voxel_keys(points, size);
    k.sort_unstable();
    k.dedup();
    k.len()
}

/// Voxel-grid averages at `size` (in sorted voxel order).
pub fn voxel_average(points: &[Point3<f64>], size: f64) -> Vec<Point3<f64>> {
    let keys = voxel_keys(points, size);
    let mut order: Vec<usize> = (0..points.len()).collect();
    order.sort_unstable_by_key(|&i| (keys[i], i));
    let mut out = Vec::new();
    let mut i = 0;
    while i < order.len() {
        let k = keys[order[i]];
        let mut sum = Vector3::zeros();
        let mut n = 0.0;
        while i < order.len() && keys[order[i]] == k {
            sum += points[order[i]].coords;
            n += 1.0;
            i += 1;
        }
        out.push(Point3::from(sum / n));
    }
    out
}

/// The smallest voxel size on the `step_m` lattice whose voxel count is at most `target`
/// (bracketing search with log-log interpolation; counts fall roughly as size^-2).
pub fn search_voxel_size(points: &[Point3<f64>], target: usize, step_m: f64) -> f64 {
    let mut lo = 0usize; // count(lo) > target (size 0: every point its own voxel)
    let mut lo_count = points.len();
    if lo_count <= target {
        return step_m;
    }
    let mut hi = 1usize;
    let mut hi_count;
    loop {
        hi_count = voxel_count(points, hi as f64 * step_m);
        if hi_count <= target {
            break;
        }
        lo = hi;
        lo_count = hi_count;
        hi = (hi * 2).max(hi + 1);
        if hi > 1 << 16 {
            return hi as f64 * step_m;
        }
    }
    while hi > lo + 1 {
        // Interpolate in log space: count ~ size^-2.
        let guess = if lo == 0 {
            (lo + hi) / 2
        } else {
            let (lc, hc) = ((lo_count as f64).ln(), (hi_count as f64).ln());
            let (ls, hs) = ((lo as f64).ln(), (hi as f64).ln());
            let f = if lc > hc {
                (lc - (target as f64).ln()) / (lc - hc)
            } else {
                0.5
            };
            (ls + f * (hs - ls)).exp().round() as usize
        };
        let mid = guess.clamp(lo + 1, hi - 1);
        let c = voxel_count(points, mid as f64 * step_m);
        if c <= target {
            hi = mid;
            hi_count = c;
        } else {
            lo = mid;
            lo_count = c;
        }
    }
    hi as f64 * step_m
}

/// Normalises a ground-removed submap (metres) to exactly `cfg.n_points` points in `[-1, 1]^3`.
pub fn normalise(
    points: &[Point3<f64>],
    cfg: &SubmapConfig,
    r: &mut ChaCha8Rng,
) -> Vec<Point3<f64>> {
    let n = cfg.n_points;
    let size = search_voxel_size(points, n, cfg.voxel_step_m);
    let mut out = voxel_average(points, size);
    out.truncate(n);
    while out.len() < n {
        out.push(points[r.random_range(0..points.len())]);
    }
    let centroid = out.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / n as f64;
    let mean_dist = out
        .iter()
        .map(|p| (p.coords - centroid).norm())
        .sum::<f64>()
        / n as f64;
    let scale = if mean_dist > 0.0 {
        0.5 / mean_dist
    } else {
        1.0
    };
    let tf = |p: &Point3<f64>| Point3::from(-(p.coords - centroid) * scale);
    let inside = |p: &Point3<f64>| p.x.abs() <= 1.0 && p.y.abs() <= 1.0 && p.z.abs() <= 1.0;
    let mut norm: Vec<Point3<f64>> = out.iter().map(tf).filter(inside).collect();
    let pool: Vec<Point3<f64>> = points.iter().map(tf).filter(inside).collect();
    while norm.len() < n && !pool.is_empty() {
        norm.push(pool[r.random_range(0..pool.len())]);
    }
    norm
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn cloud(n: usize, r: &mut ChaCha8Rng) -> Vec<Point3<f64>> {
        (0..n)
            .map(|_| {
                Point3::new(
                    r.random_range(-20.0..20.0),
                    r.random_range(-20.0..20.0),
                    r.random_range(-10.0..0.0),
                )
            })
            .collect()
    }

    #[test]
    fn segments_cover_length_and_spacing() {
        let d: Vec<f64> = (0..1000).map(|i| i as f64 * 0.1).collect(); // 0..99.9 m
        let s = segments(&d, 20.0, 10.0);
        assert_eq!(s.len(), 8);
        assert_eq!(
            s[1],
            Segment {
                first: 100,
                end: 300
            }
        );
    }

    #[test]
    fn voxel_search_finds_smallest_lattice_size() {
        let mut r = ChaCha8Rng::seed_from_u64(1);
        let pts = cloud(30_000, &mut r);
        let size = search_voxel_size(&pts, 4096, 0.025);
        assert!(voxel_count(&pts, size) <= 4096);
        assert!(voxel_count(&pts, size - 0.025) > 4096);
    }

    #[test]
    fn normalised_cloud_has_exact_size_unit_scale_and_bounds() {
        let mut r = ChaCha8Rng::seed_from_u64(2);
        let pts = cloud(20_000, &mut r);
        let cfg = crate::SynthConfig::tiny(0).submaps;
        let out = normalise(&pts, &cfg, &mut r);
        assert_eq!(out.len(), 4096);
        assert!(
            out.iter()
                .all(|p| p.x.abs() <= 1.0 && p.y.abs() <= 1.0 && p.z.abs() <= 1.0)
        );
        let c = out.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / 4096.0;
        let md = out.iter().map(|p| (p.coords - c).norm()).sum::<f64>() / 4096.0;
        assert!((md - 0.5).abs() < 0.05, "mean distance {md}");
    }

    #[test]
    fn ground_plane_is_removed() {
        let mut r = ChaCha8Rng::seed_from_u64(3);
        let mut pts: Vec<Point3<f64>> = (0..5000)
            .map(|_| {
                Point3::new(
                    r.random_range(-20.0..20.0),
                    r.random_range(-20.0..20.0),
                    0.05,
                )
            })
            .collect();
        pts.extend(
            (0..1000)
                .map(|_| Point3::new(5.0, r.random_range(-20.0..20.0), -r.random_range(1.0..10.0))),
        );
        let cfg = crate::SynthConfig::tiny(0).submaps;
        let kept = ndt_data::ground::remove_ground_with(&pts, &cfg.ground(), &mut r);
        assert_eq!(kept.len(), 1000);
    }
}
