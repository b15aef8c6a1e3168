//! Classic voxel-grid NDT (Biber & Strasser, Magnusson): one cell per occupied voxel.

use nalgebra::Point3;

use crate::{Cloud, CoreError, MomentAccumulator, NdtCell};

/// Largest voxel index range per axis accepted, so that keys stay exact in `i64` arithmetic.
const MAX_VOXELS_PER_AXIS: f64 = (1u64 << 40) as f64;

/// One cell per voxel of edge `voxel_size_m` (grid anchored at the frame origin: voxel
/// `floor(x / voxel_size_m)`) holding at least `min_points_per_cell` points (and at least 2).
///
/// Deterministic: cells are sorted by voxel key `(ix, iy, iz)` lexicographically. Voxels with
/// fewer points are dropped. The covariance is the raw unbiased one; regularise before inverting.
pub fn voxel_ndt(
    cloud: &Cloud,
    voxel_size_m: f64,
    min_points_per_cell: usize,
) -> Result<Vec<NdtCell>, CoreError> {
    if !(voxel_size_m.is_finite() && voxel_size_m > 0.0) {
        return Err(CoreError::InvalidParameter {
            name: "voxel_size_m",
            value: voxel_size_m,
            reason: "the voxel size must be finite and > 0",
        });
    }
    let inv = 1.0 / voxel_size_m;
    let mut keyed: Vec<([i64; 3], u32)> = Vec::with_capacity(cloud.len());
    for (i, p) in cloud.points().iter().enumerate() {
        let k = voxel_key(p, inv).ok_or(CoreError::InvalidParameter {
            name: "voxel_size_m",
            value: voxel_size_m,
            reason: "too small for the extent of the cloud (voxel index overflow)",
        })?;
        let i = u32::try_from(i).map_err(|_| CoreError::InvalidParameter {
            name: "cloud.len()",
            value: cloud.len() as f64,
            reason: "voxel NDT supports at most 2^32 points",
        })?;
        keyed.push((k, i));
    }
    keyed.sort_unstable();
    let min = min_points_per_cell.max(2);
    let points = cloud.points();
    let mut cells = Vec::new();
    let mut start = 0;
    while start < keyed.len() {
        let key = keyed[start].0;
        let mut end = start + 1;
        while end < keyed.len() && keyed[end].0 == key {
            end += 1;
        }
        if end - start >= min {
            let first = points[keyed[start].1 as usize];
            let mut acc = MomentAccumulator::new(first.coords);
            for &(_, i) in &keyed[start..end] {
                acc.push(&points[i as usize]);
            }
            if let Some(cell) = acc.cell() {
                cells.push(cell);
            }
        }
        start = end;
    }
    Ok(cells)
}

fn voxel_key(p: &Point3<f64>, inv: f64) -> Option<[i64; 3]> {
    let f = [
        (p.x * inv).floor(),
        (p.y * inv).floor(),
        (p.z * inv).floor(),
    ];
    if f.iter().all(|v| v.abs() < MAX_VOXELS_PER_AXIS) {
        Some([f[0] as i64, f[1] as i64, f[2] as i64])
    } else {
        None
    }
}
