//! A dense bucket grid over the points of one cloud, for fast exact radius searches.
//!
//! Points (relative to the bounding-box minimum) are counting-sorted by cell, x fastest, so the
//! points of consecutive x cells of one (y, z) row are contiguous. A radius query visits only the
//! rows that intersect the ball and, in each, the x range of the ball's chord: one contiguous slice
//! per row, no allocation. With cells of `radius / 2` about half of the visited points are hits on
//! surface-like data. Used when the dense index fits in `MAX_CELLS_PER_POINT * points + 2^20`
//! cells; otherwise the sampler falls back to the kiddo KD-tree.

use crate::downsample::GridFrame;

/// Budget of grid cells per point (memory: 4 bytes per cell).
const MAX_CELLS_PER_POINT: usize = 4;

/// Points bucketed in a dense grid of cubic cells.
pub(crate) struct PointGrid {
    cell: f64,
    inv: f64,
    dims: [usize; 3],
    /// `starts[id]..starts[id + 1]` are the points of cell `id = ix + nx (iy + ny iz)`.
    starts: Vec<u32>,
    /// Coordinates relative to the frame minimum, sorted by cell id.
    pub rel: Vec<[f64; 3]>,
}

impl PointGrid {
    /// Buckets `rel` (coordinates relative to `frame.min`) in cells of edge `cell`; `None` if the
    /// dense index would be too large or the cloud has `u32::MAX` points or more.
    pub(crate) fn build(rel: &[[f64; 3]], frame: &GridFrame, cell: f64) -> Option<Self> {
        let inv = 1.0 / cell;
        let mut dims = [0usize; 3];
        for (dim, extent) in dims.iter_mut().zip(frame.extent) {
            let d = (extent * inv).floor() + 1.0;
            if !(d.is_finite() && d < 1e12) {
                return None;
            }
            *dim = d as usize;
        }
        let n_cells = dims[0].checked_mul(dims[1])?.checked_mul(dims[2])?;
        if n_cells > MAX_CELLS_PER_POINT * rel.len() + (1 << 20) || rel.len() >= u32::MAX as usize {
            return None;
        }
        let id_of = |p: &[f64; 3]| -> usize {
            let ix = ((p[0] * inv) as usize).min(dims[0] - 1);
            let iy = ((p[1] * inv) as usize).min(dims[1] - 1);
            let iz = ((p[2] * inv) as usize).min(dims[2] - 1);
            ix + dims[0] * (iy + dims[1] * iz)
        };
        let ids: Vec<u32> = rel.iter().map(|p| id_of(p) as u32).collect();
        let mut starts = vec![0u32; n_cells + 1];
        for &id in &ids {
            starts[id as usize + 1] += 1;
        }
        for i in 0..n_cells {
            starts[i + 1] += starts[i];
        }
        let mut fill = starts.clone();
        let mut sorted = vec![[0.0f64; 3]; rel.len()];
        for (p, &id) in rel.iter().zip(&ids) {
            let slot = &mut fill[id as usize];
            sorted[*slot as usize] = *p;
            *slot += 1;
        }
        Some(Self {
            cell,
            inv,
            dims,
            starts,
            rel: sorted,
        })
    }

    /// Calls `hit(d)` with `d = p - q` for every point `p` with `|p - q|^2 <= radius^2`; `q` is
    /// relative to the frame minimum like the points. Returns the number of hits.
    #[inline]
    pub(crate) fn for_each_within(
        &self,
        q: [f64; 3],
        radius: f64,
        mut hit: impl FnMut([f64; 3]),
    ) -> usize {
        let r2 = radius * radius;
        let range = |a: usize| -> Option<(usize, usize)> {
            let lo = ((q[a] - radius) * self.inv).floor();
            let hi = ((q[a] + radius) * self.inv).floor();
            if hi < 0.0 || lo > (self.dims[a] - 1) as f64 {
                return None;
            }
            Some((lo.max(0.0) as usize, (hi as usize).min(self.dims[a] - 1)))
        };
        let (Some((y0, y1)), Some((z0, z1))) = (range(1), range(2)) else {
            return 0;
        };
        // Distance from q to the slab of cell index i along axis a (0 inside).
        let gap = |a: usize, i: usize| -> f64 {
            let lo = i as f64 * self.cell;
            let hi = lo + self.cell;
            if q[a] < lo {
                lo - q[a]
            } else if q[a] > hi {
                q[a] - hi
            } else {
                0.0
            }
        };
        let (nx, ny) = (self.dims[0], self.dims[1]);
        let mut count = 0;
        for iz in z0..=z1 {
            let gz = gap(2, iz);
            let rz = r2 - gz * gz;
            if rz < 0.0 {
                continue;
            }
            for iy in y0..=y1 {
                let gy = gap(1, iy);
                let rem = rz - gy * gy;
                if rem < 0.0 {
                    continue;
                }
                let h = rem.sqrt();
                let lo = ((q[0] - h) * self.inv).floor();
                let hi = ((q[0] + h) * self.inv).floor();
                if hi < 0.0 || lo > (nx - 1) as f64 {
                    continue;
                }
                let (x0, x1) = (lo.max(0.0) as usize, (hi as usize).min(nx - 1));
                let base = nx * (iy + ny * iz);
                let (s, e) = (
                    self.starts[base + x0] as usize,
                    self.starts[base + x1 + 1] as usize,
                );
                for p in &self.rel[s..e] {
                    let d = [p[0] - q[0], p[1] - q[1], p[2] - q[2]];
                    if d[0] * d[0] + d[1] * d[1] + d[2] * d[2] <= r2 {
                        hit(d);
                        count += 1;
                    }
                }
            }
        }
        count
    }
}
