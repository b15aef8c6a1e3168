//! A dense bucket grid over the points of one cloud, for fast exact radius searches.
//!
//! Points (relative to the bounding-box minimum) are counting-sorted by cell, x fastest, into three
//! coordinate arrays, so the points of consecutive x cells of one (y, z) row are contiguous. A
//! radius query visits only the rows that intersect the ball and, in each, the x range of the
//! ball's chord: one contiguous slice per row, no allocation. The slice is scanned four points at a
//! time without branches (masked sums in four lanes, reduced at the end), which the compiler turns
//! into SIMD. With cells of `radius / 2` about half of the visited points are hits on surface-like
//! data. Used when the dense index fits in `MAX_CELLS_PER_POINT * points + 2^20` cells; otherwise
//! the sampler falls back to the kiddo KD-tree.

use nalgebra::Point3;

use crate::downsample::{Coords, GridFrame};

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
    pub rel: Coords,
    /// Number of non-empty cells.
    pub occupied: usize,
}

/// Lanes of the masked sums: two f64 fill one SSE2 register, and ten accumulators of two lanes
/// stay in registers (four lanes spilled to the stack on x86-64 baseline).
const LANES: usize = 2;

/// Sums of one radius query: count, first and second moments of `d = p - q`, per lane.
#[derive(Default)]
pub(crate) struct LaneSums {
    n: [f64; LANES],
    s: [[f64; LANES]; 3],
    /// xx, xy, xz, yy, yz, zz.
    ss: [[f64; LANES]; 6],
}

impl LaneSums {
    /// `(n, [sx, sy, sz], [sxx, sxy, sxz, syy, syz, szz])`, lanes reduced in a fixed order.
    pub(crate) fn reduce(&self) -> (u64, [f64; 3], [f64; 6]) {
        let r = |v: &[f64; LANES]| v[0] + v[1];
        (
            r(&self.n) as u64,
            [r(&self.s[0]), r(&self.s[1]), r(&self.s[2])],
            [
                r(&self.ss[0]),
                r(&self.ss[1]),
                r(&self.ss[2]),
                r(&self.ss[3]),
                r(&self.ss[4]),
                r(&self.ss[5]),
            ],
        )
    }
}

impl PointGrid {
    /// Buckets `points` (made relative to `frame.min`) in cells of edge `cell`; `None` if the
    /// dense index would be too large or the cloud has `u32::MAX` points or more.
    pub(crate) fn build(points: &[Point3<f64>], frame: &GridFrame, cell: f64) -> Option<Self> {
        let inv = 1.0 / cell;
        let mut dims = [0usize; 3];
        for (dim, extent) in dims.iter_mut().zip(frame.extent) {
            let d = (extent * inv).floor() + 1.0;
            if !(d.is_finite() && d < 1e12) {
                return None;
            }
            *dim = d as usize;
        }
        let n = points.len();
        let n_cells = dims[0].checked_mul(dims[1])?.checked_mul(dims[2])?;
        if n_cells > MAX_CELLS_PER_POINT * n + (1 << 20) || n >= u32::MAX as usize {
            return None;
        }
        let m = frame.min;
        let index = |v: f64, a: usize| ((v * inv) as usize).min(dims[a] - 1);
        let ids: Vec<u32> = points
            .iter()
            .map(|p| {
                let (x, y, z) = (p.x - m[0], p.y - m[1], p.z - m[2]);
                (index(x, 0) + dims[0] * (index(y, 1) + dims[1] * index(z, 2))) as u32
            })
            .collect();
        let mut starts = vec![0u32; n_cells + 1];
        let mut occupied = 0;
        for &id in &ids {
            let c = &mut starts[id as usize + 1];
            occupied += usize::from(*c == 0);
            *c += 1;
        }
        for i in 0..n_cells {
            starts[i + 1] += starts[i];
        }
        let mut fill = starts.clone();
        let mut sorted = Coords {
            x: vec![0.0; n],
            y: vec![0.0; n],
            z: vec![0.0; n],
        };
        for (p, &id) in points.iter().zip(&ids) {
            let slot = &mut fill[id as usize];
            let j = *slot as usize;
            // Same subtraction as for the ids, so a point's cell and coordinates agree.
            sorted.x[j] = p.x - m[0];
            sorted.y[j] = p.y - m[1];
            sorted.z[j] = p.z - m[2];
            *slot += 1;
        }
        Some(Self {
            cell,
            inv,
            dims,
            starts,
            rel: sorted,
            occupied,
        })
    }

    /// Edge of a cell.
    pub(crate) fn cell_size(&self) -> f64 {
        self.cell
    }

    /// Adds to `sums` every point `p` with `|p - q|^2 <= radius^2` as `d = p - q`; `q` is relative
    /// to the frame minimum like the points.
    #[inline]
    pub(crate) fn sum_within(&self, q: [f64; 3], radius: f64, sums: &mut LaneSums) {
        let r2 = radius * radius;
        // Cell index ranges; `as usize` truncates (= floor for the non-negative values kept) and
        // saturates negatives to 0, so no libm floor call is needed.
        let range = |a: usize| -> Option<(usize, usize)> {
            let lo = (q[a] - radius) * self.inv;
            let hi = (q[a] + radius) * self.inv;
            if hi < 0.0 || lo > (self.dims[a] - 1) as f64 {
                return None;
            }
            Some((lo as usize, (hi as usize).min(self.dims[a] - 1)))
        };
        let (Some((y0, y1)), Some((z0, z1))) = (range(1), range(2)) else {
            return;
        };
        // Distance from q to the slab of cell index i along axis a (0 inside).
        let gap = |a: usize, i: usize| -> f64 {
            let lo = i as f64 * self.cell;
            let hi = lo + self.cell;
            (lo - q[a]).max(q[a] - hi).max(0.0)
        };
        let (nx, ny) = (self.dims[0], self.dims[1]);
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
                let lo = (q[0] - h) * self.inv;
                let hi = (q[0] + h) * self.inv;
                if hi < 0.0 || lo > (nx - 1) as f64 {
                    continue;
                }
                let (x0, x1) = (lo as usize, (hi as usize).min(nx - 1));
                let base = nx * (iy + ny * iz);
                let (s, e) = (
                    self.starts[base + x0] as usize,
                    self.starts[base + x1 + 1] as usize,
                );
                self.scan(s, e, q, r2, sums);
            }
        }
    }

    /// Branch-free masked sums over points `s..e`, `LANES` at a time.
    #[inline]
    fn scan(&self, s: usize, e: usize, q: [f64; 3], r2: f64, acc: &mut LaneSums) {
        let (xs, ys, zs) = (&self.rel.x[s..e], &self.rel.y[s..e], &self.rel.z[s..e]);
        let mut lane = |l: usize, x: f64, y: f64, z: f64| {
            let (dx, dy, dz) = (x - q[0], y - q[1], z - q[2]);
            let m = if dx * dx + dy * dy + dz * dz <= r2 {
                1.0
            } else {
                0.0
            };
            let (mx, my, mz) = (m * dx, m * dy, m * dz);
            acc.n[l] += m;
            acc.s[0][l] += mx;
            acc.s[1][l] += my;
            acc.s[2][l] += mz;
            acc.ss[0][l] += mx * dx;
            acc.ss[1][l] += mx * dy;
            acc.ss[2][l] += mx * dz;
            acc.ss[3][l] += my * dy;
            acc.ss[4][l] += my * dz;
            acc.ss[5][l] += mz * dz;
        };
        let chunks = xs.len() / LANES;
        for c in 0..chunks {
            let i = LANES * c;
            for l in 0..LANES {
                lane(l, xs[i + l], ys[i + l], zs[i + l]);
            }
        }
        for (l, i) in (LANES * chunks..xs.len()).enumerate() {
            lane(l, xs[i], ys[i], zs[i]);
        }
    }
}
