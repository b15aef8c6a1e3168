//! Non-learned place descriptors for the difficulty check of the synthetic benchmark, computed on
//! the normalised 4096-point benchmark clouds (coordinates in `[-1, 1]`):
//! - [`ring_height_descriptor`]: occupancy histogram over (radial ring, height) bins, yaw
//!   invariant (like Scan Context's ring key); `[rings * heights]` values, L2-normalised.
//! - [`bev_occupancy_descriptor`]: bird's-eye occupancy grid `[cells * cells]` over x and y,
//!   L2-normalised (not yaw invariant; the runs drive the route in one direction).

use nalgebra::Point3;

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
