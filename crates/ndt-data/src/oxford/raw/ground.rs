//! Ground-plane removal: a seeded RANSAC plane fit (as MATLAB `pcfitplane` in
//! `generate_submaps.m`), keeping the points farther than the threshold from the plane.

use nalgebra::{Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Configuration of the ground removal.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GroundConfig {
    /// Points within this distance of the plane are ground, metres (official 0.5).
    pub threshold_m: f64,
    /// RANSAC trials (MATLAB `pcfitplane` default `MaxNumTrials` 1000).
    pub trials: usize,
    /// Base seed; each submap mixes in its own first-scan timestamp.
    pub seed: u64,
}

impl Default for GroundConfig {
    fn default() -> Self {
        Self {
            threshold_m: 0.5,
            trials: 1000,
            seed: 0,
        }
    }
}

/// The points off the best plane (most inliers within `threshold_m`; the first such plane on a
/// tie). Fewer than 3 points, or only degenerate triples: every point is kept.
pub fn remove_ground(points: &[Point3<f64>], config: &GroundConfig, seed: u64) -> Vec<Point3<f64>> {
    let n = points.len();
    if n < 3 {
        return points.to_vec();
    }
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed ^ seed.rotate_left(17));
    let mut best: Option<(usize, Vector3<f64>, f64)> = None;
    for _ in 0..config.trials {
        let (i, j, k) = (
            rng.random_range(0..n),
            rng.random_range(0..n),
            rng.random_range(0..n),
        );
        let normal = (points[j] - points[i]).cross(&(points[k] - points[i]));
        let norm = normal.norm();
        if norm.is_nan() || norm <= 1e-12 {
            continue;
        }
        let normal = normal / norm;
        let offset = normal.dot(&points[i].coords);
        let inliers = points
            .iter()
            .filter(|p| (normal.dot(&p.coords) - offset).abs() <= config.threshold_m)
            .count();
        if best.is_none_or(|(b, _, _)| inliers > b) {
            best = Some((inliers, normal, offset));
        }
    }
    match best {
        Some((_, normal, offset)) => points
            .iter()
            .filter(|p| (normal.dot(&p.coords) - offset).abs() > config.threshold_m)
            .copied()
            .collect(),
        None => points.to_vec(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn removes_the_dominant_plane_deterministically() {
        // A 20 x 20 ground grid at z = 0 (with 0.1 m noise) and a 5 x 10 wall block above it.
        let mut pts = Vec::new();
        for i in 0..20 {
            for j in 0..20 {
                let noise = ((i * 7 + j * 3) % 5) as f64 * 0.02;
                pts.push(Point3::new(i as f64, j as f64, noise));
            }
        }
        for i in 0..5 {
            for k in 0..10 {
                pts.push(Point3::new(3.0, i as f64, 1.0 + k as f64 * 0.3));
            }
        }
        let config = GroundConfig::default();
        let off = remove_ground(&pts, &config, 42);
        assert_eq!(off.len(), 50, "the 50 wall points stay");
        assert!(off.iter().all(|p| p.z >= 1.0));
        assert_eq!(off, remove_ground(&pts, &config, 42));
    }
}
