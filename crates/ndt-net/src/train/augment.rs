//! Augmentation of NDT cells `[n_cells, 12]`: a rotation about the vertical (z) axis applied to
//! means and covariances (`mu' = R mu`, `C' = R C R^T`), a clipped Gaussian jitter of the
//! means (covariances unchanged), mirror flips of x and / or y (`C' = F C F`), and random cell
//! drops (a dropped cell becomes a copy of a kept one). Each step draws from the generator only
//! when it is on, so turning one on never changes what the others draw in runs without it.

use rand::Rng;
use rand_distr::{Distribution, Normal};

use super::config::AugmentConfig;

/// Rotates every cell by `yaw_rad` about z: `mu' = R mu`, `C' = R C R^T` (C row-major).
pub fn rotate_cells_z(cells: &mut [f32], yaw_rad: f64) {
    let (s, c) = yaw_rad.sin_cos();
    let r = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]];
    for cell in cells.chunks_exact_mut(12) {
        let mu = [f64::from(cell[0]), f64::from(cell[1]), f64::from(cell[2])];
        for i in 0..3 {
            cell[i] = (0..3).map(|k| r[i][k] * mu[k]).sum::<f64>() as f32;
        }
        let mut cov = [[0.0f64; 3]; 3];
        for (i, row) in cov.iter_mut().enumerate() {
            for (j, x) in row.iter_mut().enumerate() {
                *x = f64::from(cell[3 + 3 * i + j]);
            }
        }
        // R C R^T
        let mut rc = [[0.0f64; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                rc[i][j] = (0..3).map(|k| r[i][k] * cov[k][j]).sum();
            }
        }
        for i in 0..3 {
            for j in 0..3 {
                let x: f64 = (0..3).map(|k| rc[i][k] * r[j][k]).sum();
                cell[3 + 3 * i + j] = x as f32;
            }
        }
    }
}

/// Adds `N(0, sigma)` clipped to `[-clip, clip]` to every mean coordinate.
pub fn jitter_means<R: Rng>(cells: &mut [f32], sigma: f64, clip: f64, rng: &mut R) {
    let Ok(normal) = Normal::new(0.0, sigma) else {
        return;
    };
    for cell in cells.chunks_exact_mut(12) {
        for x in &mut cell[..3] {
            let d: f64 = normal.sample(rng);
            *x += d.clamp(-clip, clip) as f32;
        }
    }
}

/// Mirrors every cell: `x -> -x` when `flip_x`, `y -> -y` when `flip_y` (means, and the
/// covariance entries that pair a flipped axis with an unflipped one change sign).
pub fn flip_cells(cells: &mut [f32], flip_x: bool, flip_y: bool) {
    let sign = [
        if flip_x { -1.0f32 } else { 1.0 },
        if flip_y { -1.0 } else { 1.0 },
        1.0,
    ];
    for cell in cells.chunks_exact_mut(12) {
        for i in 0..3 {
            cell[i] *= sign[i];
            for j in 0..3 {
                cell[3 + 3 * i + j] *= sign[i] * sign[j];
            }
        }
    }
}

/// Replaces `round(fraction * n)` distinct random cells of the cloud by copies of random cells
/// that are kept (at least one cell is kept).
pub fn drop_cells<R: Rng>(cells: &mut [f32], fraction: f64, rng: &mut R) {
    let n = cells.len() / 12;
    let dropped = ((fraction.clamp(0.0, 1.0) * n as f64).round() as usize).min(n.saturating_sub(1));
    if dropped == 0 {
        return;
    }
    let order = rand::seq::index::sample(rng, n, n).into_vec();
    let (gone, kept) = order.split_at(dropped);
    for &g in gone {
        let k = kept[rng.random_range(0..kept.len())];
        cells.copy_within(k * 12..k * 12 + 12, g * 12);
    }
}

/// Applies the configured augmentation to one cloud (nothing when disabled).
pub fn augment_cells<R: Rng>(cells: &mut [f32], cfg: &AugmentConfig, rng: &mut R) {
    if !cfg.enabled {
        return;
    }
    if cfg.max_rotation_deg > 0.0 {
        let max = cfg.max_rotation_deg.to_radians();
        let yaw = rng.random_range(-max..=max);
        rotate_cells_z(cells, yaw);
    }
    if cfg.jitter_sigma > 0.0 {
        jitter_means(cells, cfg.jitter_sigma, cfg.jitter_clip, rng);
    }
    if cfg.flip_probability > 0.0 {
        let flip_x = rng.random_bool(cfg.flip_probability);
        let flip_y = rng.random_bool(cfg.flip_probability);
        flip_cells(cells, flip_x, flip_y);
    }
    if cfg.drop_max_fraction > 0.0 {
        let fraction = rng.random_range(0.0..=cfg.drop_max_fraction);
        drop_cells(cells, fraction, rng);
    }
}
