//! Ground-plane removal, the one implementation of the workspace: a seeded RANSAC plane fit (as
//! MATLAB `pcfitplane` in the official `generate_submaps.m`), keeping the points at or beyond the
//! threshold from the best plane. The raw RobotCar submaps fit on every point and accept any
//! plane ([`GroundConfig::default`]); the synthetic city fits on a random subset and accepts only
//! near-horizontal planes ([`GroundConfig::fit_subset`], [`GroundConfig::min_normal_z`]).

use nalgebra::{Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Configuration of the ground removal.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct GroundConfig {
    /// Points closer than this to the plane are ground, metres (official 0.5).
    pub threshold_m: f64,
    /// RANSAC trials (MATLAB `pcfitplane` default `MaxNumTrials` 1000); 0 keeps every point.
    pub trials: usize,
    /// Fit on this many points drawn with replacement instead of all of them (`None`: all).
    pub fit_subset: Option<usize>,
    /// Accept only planes whose unit normal has `|z| >= min_normal_z` (0: any plane; 0.9: within
    /// about 26 degrees of horizontal).
    pub min_normal_z: f64,
    /// Base seed; [`remove_ground`] mixes in a per-submap seed.
    pub seed: u64,
}

impl Default for GroundConfig {
    fn default() -> Self {
        Self {
            threshold_m: 0.5,
            trials: 1000,
            fit_subset: None,
            min_normal_z: 0.0,
            seed: 0,
        }
    }
}

/// The points off the best plane, with a generator seeded from `config.seed` and `seed` (e.g.
/// a submap's first-scan timestamp): [`remove_ground_with`].
pub fn remove_ground(points: &[Point3<f64>], config: &GroundConfig, seed: u64) -> Vec<Point3<f64>> {
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed ^ seed.rotate_left(17));
    remove_ground_with(points, config, &mut rng)
}

/// The points off the best plane (most fit points closer than `threshold_m`; the first such
/// plane on a tie), drawing from `rng` (`config.seed` is not used). Fewer than 3 points, or no
/// acceptable plane among the trials: every point is kept.
pub fn remove_ground_with<R: Rng + ?Sized>(
    points: &[Point3<f64>],
    config: &GroundConfig,
    rng: &mut R,
) -> Vec<Point3<f64>> {
    if points.len() < 3 {
        return points.to_vec();
    }
    let drawn: Vec<Point3<f64>>;
    let fit: &[Point3<f64>] = match config.fit_subset {
        Some(m) => {
            drawn = (0..m.min(points.len()))
                .map(|_| points[rng.random_range(0..points.len())])
                .collect();
            &drawn
        }
        None => points,
    };
    if fit.is_empty() {
        return points.to_vec();
    }
    let distance = |normal: &Vector3<f64>, offset: f64, p: &Point3<f64>| {
        (normal.dot(&p.coords) - offset).abs()
    };
    let mut best: Option<(usize, Vector3<f64>, f64)> = None;
    for _ in 0..config.trials {
        let (a, b, c) = (
            fit[rng.random_range(0..fit.len())],
            fit[rng.random_range(0..fit.len())],
            fit[rng.random_range(0..fit.len())],
        );
        let normal = (b - a).cross(&(c - a));
        let norm = normal.norm();
        // Degenerate (or non-finite) triples give no plane.
        if norm.is_nan() || norm < 1e-9 {
            continue;
        }
        let normal = normal / norm;
        if normal.z.abs() < config.min_normal_z {
            continue;
        }
        let offset = normal.dot(&a.coords);
        let inliers = fit
            .iter()
            .filter(|p| distance(&normal, offset, p) < config.threshold_m)
            .count();
        if best.is_none_or(|(most, _, _)| inliers > most) {
            best = Some((inliers, normal, offset));
        }
    }
    match best {
        Some((_, normal, offset)) => points
            .iter()
            .filter(|p| distance(&normal, offset, p) >= config.threshold_m)
            .copied()
            .collect(),
        None => points.to_vec(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 20 x 20 ground grid at z = 0 (with up to 0.08 m noise) and a 5 x 10 wall block above it.
    fn ground_and_wall() -> Vec<Point3<f64>> {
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
        pts
    }

    #[test]
    fn removes_the_dominant_plane_deterministically() {
        let pts = ground_and_wall();
        let config = GroundConfig::default();
        let off = remove_ground(&pts, &config, 42);
        assert_eq!(off.len(), 50, "the 50 wall points stay");
        assert!(off.iter().all(|p| p.z >= 1.0));
        assert_eq!(off, remove_ground(&pts, &config, 42));
    }

    #[test]
    fn a_subset_fit_with_a_horizontal_constraint_finds_the_ground_not_the_wall() {
        // Make the wall the largest plane: 600 points at x = 3 (a vertical plane).
        let mut pts = ground_and_wall();
        for i in 0..30 {
            for k in 0..20 {
                pts.push(Point3::new(3.0, 0.5 + i as f64 * 0.5, 1.0 + k as f64 * 0.3));
            }
        }
        let config = GroundConfig {
            fit_subset: Some(300),
            min_normal_z: 0.9,
            trials: 200,
            ..GroundConfig::default()
        };
        let off = remove_ground(&pts, &config, 7);
        let wall = off.iter().filter(|p| p.z >= 1.0 && p.x == 3.0).count();
        assert_eq!(wall, 650, "every wall point stays");
        assert!(
            off.len() - wall <= 10,
            "{} ground points stay",
            off.len() - wall
        );
        // Without the constraint the vertical plane wins and is removed instead.
        let any = GroundConfig {
            min_normal_z: 0.0,
            ..config
        };
        let off = remove_ground(&pts, &any, 7);
        assert!(
            off.iter().all(|p| p.x != 3.0),
            "the wall plane is the largest"
        );
    }

    #[test]
    fn too_few_points_or_no_trials_keep_everything() {
        let pts = ground_and_wall();
        let none = GroundConfig {
            trials: 0,
            ..GroundConfig::default()
        };
        assert_eq!(remove_ground(&pts, &none, 1), pts);
        let two = &pts[..2];
        assert_eq!(remove_ground(two, &GroundConfig::default(), 1), two);
    }
}
