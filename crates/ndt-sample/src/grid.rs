//! A dense bucket grid over the points of one cloud, for fast exact radius searches.
//!
//! Points (relative to the bounding-box minimum) are counting-sorted by cell, x fastest, into three
//! coordinate arrays, so the points of consecutive x cells of one (y, z) row are contiguous. A
//! radius query visits only the rows that intersect the ball and, in each, the x range of the
//! ball's chord: one contiguous slice per row, no allocation. The slice is scanned four points at a
//! time without branches (masked sums in four lanes, reduced at the end). The SIMD queries first
//! list the chunks of all rows of the ball and then scan them in one flat loop, so the short,
//! irregular rows cost no loop-exit mispredictions; the rows to list are the set bits of one mask
//! (rows inside the ball and, from a per-grid occupancy bitmap, holding a point), so empty rows
//! cost neither a load nor a branch. With cells of `radius / 2` about half of the
//! visited points are hits on surface-like data. Used when the dense index fits in
//! `MAX_CELLS_PER_POINT * points + 2^20` cells; otherwise the sampler falls back to the kiddo
//! KD-tree.

use std::mem::MaybeUninit;

use nalgebra::Point3;
use ndt_cpu::Isa;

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
    /// Scratch: the cell id of every point in input order.
    ids: Vec<u32>,
    /// Occupancy of the (y, z) rows: bit `iy + ny iz` (bit `b % 64` of word `b / 64`) is set
    /// iff the row holds a point; one zero word past the last, so that a window of bits can
    /// always be read from two consecutive words.
    row_bits: Vec<u64>,
    /// Number of non-empty cells.
    pub occupied: usize,
    /// The level of the kernels (cell ids, radius query) that this grid runs, at most what the
    /// CPU runs (`ndt_cpu`): AVX2 runs a 256-bit compilation of the same arithmetic, AVX-512
    /// the compilation with mask registers and 32 vector registers; the same bits at every
    /// level.
    isa: Isa,
}

/// Lanes of the masked sums. Fixed at four on every machine, so the summation order (lane `l`
/// takes every fourth point of a slice, lanes reduced in a fixed order) and hence every result bit
/// is the same with or without AVX2: one 256-bit register per accumulator with AVX2 (the nine
/// moment accumulators plus temporaries fit the sixteen ymm registers; the count is an integer),
/// two SSE2 registers otherwise.
const LANES: usize = 4;

/// Sums of one radius query: count, and first and second moments of `d = p - q` per lane.
#[derive(Default, Clone, Copy)]
pub(crate) struct LaneSums {
    /// Points counted (an integer at every level: a sum of per-lane counts is the same number).
    n: u64,
    s: [[f64; LANES]; 3],
    /// xx, xy, xz, yy, yz, zz.
    ss: [[f64; LANES]; 6],
}

impl LaneSums {
    /// `(n, [sx, sy, sz], [sxx, sxy, sxz, syy, syz, szz])`, lanes reduced in a fixed order.
    pub(crate) fn reduce(&self) -> (u64, [f64; 3], [f64; 6]) {
        let r = |v: &[f64; LANES]| (v[0] + v[1]) + (v[2] + v[3]);
        (
            self.n,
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

/// Most chunks listed for one query (the paper's setting lists 20-100); a query of more is
/// computed by the portable scan instead (the same bits, see [`PointGrid::sum_within`]).
const LIST_CHUNKS: usize = 256;
/// Chunk entries written unconditionally per row (rows of more chunks take a slower loop).
const ROW_CHUNKS: usize = 16;

/// The chunks of `LANES` points that one radius query scans: chunk `i` covers the `live[i]`
/// points (1 to `LANES`) from `start[i]` (a row's slice in full chunks, then its tail). Entries
/// `0..len` are initialised.
pub(crate) struct ChunkList {
    start: [MaybeUninit<u32>; LIST_CHUNKS + ROW_CHUNKS],
    live: [MaybeUninit<u32>; LIST_CHUNKS + ROW_CHUNKS],
    len: usize,
}

impl ChunkList {
    #[inline(always)]
    fn new() -> Self {
        Self {
            start: [const { MaybeUninit::uninit() }; LIST_CHUNKS + ROW_CHUNKS],
            live: [const { MaybeUninit::uninit() }; LIST_CHUNKS + ROW_CHUNKS],
            len: 0,
        }
    }

    /// Appends the chunks of the points `s..e` (`s <= e`, one row's slice): full chunks
    /// from `s`, then the tail; `false` if they do not fit. A row's entries are written
    /// `ROW_CHUNKS` at a time without a loop of data-dependent length.
    #[inline(always)]
    fn push(&mut self, s: usize, e: usize) -> bool {
        let n_chunks = (e - s).div_ceil(LANES);
        let at = self.len;
        if at + n_chunks.max(ROW_CHUNKS) > LIST_CHUNKS + ROW_CHUNKS {
            return false;
        }
        // Chunk `j` of the row starts at `s + LANES j` and holds `min(e - that, LANES)`
        // points (`>= 1` for `j < n_chunks`).
        let len = (e - s) as u32;
        if n_chunks <= ROW_CHUNKS {
            // Built in registers (vectorised: one add, max, sub and min per 8 entries), then
            // copied: entries past `n_chunks` are overwritten or never read.
            let (mut st, mut lv) = ([0u32; ROW_CHUNKS], [0u32; ROW_CHUNKS]);
            for (j, (a, b)) in st.iter_mut().zip(lv.iter_mut()).enumerate() {
                let off = (LANES * j) as u32;
                *a = (s as u32).wrapping_add(off);
                *b = len.max(off).wrapping_sub(off).min(LANES as u32);
            }
            // SAFETY: `at + ROW_CHUNKS <= LIST_CHUNKS + ROW_CHUNKS`, the arrays' length (checked
            // above); `MaybeUninit<u32>` has the layout of `u32`.
            unsafe {
                let dst = self.start.as_mut_ptr().add(at).cast::<u32>();
                std::ptr::copy_nonoverlapping(st.as_ptr(), dst, ROW_CHUNKS);
                let dst = self.live.as_mut_ptr().add(at).cast::<u32>();
                std::ptr::copy_nonoverlapping(lv.as_ptr(), dst, ROW_CHUNKS);
            }
        } else {
            for (j, c) in (s..e).step_by(LANES).enumerate() {
                self.start[at + j].write(c as u32);
                self.live[at + j].write((e - c).min(LANES) as u32);
            }
        }
        self.len = at + n_chunks;
        true
    }

    /// `(start, live points)` of every chunk, in list order.
    #[inline(always)]
    fn chunks(&self) -> impl Iterator<Item = (usize, usize)> + '_ {
        let len = self.len.min(self.start.len());
        self.start[..len]
            .iter()
            .zip(&self.live[..len])
            // SAFETY: entries `0..len` were written (`ball_chunks` writes every entry it counts).
            .map(|(s, l)| unsafe { (s.assume_init() as usize, l.assume_init() as usize) })
    }
}

/// Lane masks of a chunk with `live` live points (1 to `LANES`), at index `live & 7`: lane `l`
/// is all ones iff `l < live` (one load per chunk in the AVX2 query instead of a compare
/// against a lane-index register; rows 5 to 7 are never used, the mask only spares a bound
/// check).
#[cfg(target_arch = "x86_64")]
static LIVE_LANES: [[i64; LANES]; 8] = [
    [0, 0, 0, 0],
    [-1, 0, 0, 0],
    [-1, -1, 0, 0],
    [-1, -1, -1, 0],
    [-1, -1, -1, -1],
    [0; LANES],
    [0; LANES],
    [0; LANES],
];

/// Slots past the end of each coordinate array of a [`PointGrid`] that are allocated and
/// initialised (to 0), so that the SIMD queries load whole chunks of `LANES` points from any
/// start inside the array; the lanes past a chunk's live points are masked out.
const PAD: usize = LANES;

/// Set bits of a `LANES`-bit lane mask (the SIMD queries count hits in a general register).
#[cfg(target_arch = "x86_64")]
static POPCOUNT: [u8; 1 << LANES] = [0, 1, 1, 2, 1, 2, 2, 3, 1, 2, 2, 3, 2, 3, 3, 4];

impl PointGrid {
    /// An empty grid whose buffers [`Self::rebuild`] fills (and reuses on later calls).
    pub(crate) fn empty() -> Self {
        Self {
            cell: 1.0,
            inv: 1.0,
            dims: [1; 3],
            starts: vec![0, 0],
            rel: Coords::default(),
            ids: Vec::new(),
            row_bits: vec![0; 2],
            occupied: 0,
            isa: Isa::Portable,
        }
    }

    /// Buckets `points` (made relative to `frame.min`) in cells of edge `cell`; `None` if the
    /// dense index would be too large or the cloud has `u32::MAX` points or more.
    #[cfg(test)]
    pub(crate) fn build(
        points: &[Point3<f64>],
        frame: &GridFrame,
        cell: f64,
        isa: Isa,
    ) -> Option<Self> {
        let mut grid = Self::empty();
        grid.rebuild(points, frame, cell, isa).then_some(grid)
    }

    /// Buckets `points` into this grid's buffers (no allocation once they are large enough);
    /// `false` (and the grid unusable) if the dense index would be too large. The grid runs
    /// the kernels of level `isa`, capped at what the CPU runs.
    pub(crate) fn rebuild(
        &mut self,
        points: &[Point3<f64>],
        frame: &GridFrame,
        cell: f64,
        isa: Isa,
    ) -> bool {
        self.isa = isa.min(ndt_cpu::detected());
        let inv = 1.0 / cell;
        let mut dims = [0usize; 3];
        for (dim, extent) in dims.iter_mut().zip(frame.extent) {
            let d = (extent * inv).floor() + 1.0;
            if !(d.is_finite() && d < 1e12) {
                return false;
            }
            *dim = d as usize;
        }
        let n = points.len();
        let Some(n_cells) = dims[0]
            .checked_mul(dims[1])
            .and_then(|v| v.checked_mul(dims[2]))
        else {
            return false;
        };
        if n_cells > MAX_CELLS_PER_POINT * n + (1 << 20) || n >= u32::MAX as usize {
            return false;
        }
        let m = frame.min;
        self.ids.clear();
        #[cfg(target_arch = "x86_64")]
        if self.isa >= Isa::Avx2 && n_cells < i32::MAX as usize {
            // SAFETY: `isa` is capped at the CPU's level, and level AVX2 means AVX2.
            unsafe { cell_ids_avx2(points, &m, inv, dims, &mut self.ids) };
        }
        let index = |v: f64, a: usize| floor_index(v * inv).min(dims[a] - 1);
        let done = self.ids.len();
        self.ids.extend(points[done..].iter().map(|p| {
            let (x, y, z) = (p.x - m[0], p.y - m[1], p.z - m[2]);
            (index(x, 0) + dims[0] * (index(y, 1) + dims[1] * index(z, 2))) as u32
        }));
        // Counts of cell `id` at `starts[id + 2]`; after the prefix sum `starts[id + 1]` is the
        // first slot of cell `id`, which the scatter advances to its end, i.e. to the first slot
        // of cell `id + 1`: then `starts[id]..starts[id + 1]` are the points of cell `id`.
        let starts = &mut self.starts;
        starts.clear();
        starts.resize(n_cells + 2, 0);
        let mut occupied = 0;
        for &id in &self.ids {
            let c = &mut starts[id as usize + 2];
            occupied += usize::from(*c == 0);
            *c += 1;
        }
        // Running sum in a register (not `starts[i] += starts[i - 1]`, a chain through memory).
        let mut sum = 0;
        for v in &mut starts[2..] {
            sum += *v;
            *v = sum;
        }
        let rel = &mut self.rel;
        for v in [&mut rel.x, &mut rel.y, &mut rel.z] {
            v.clear();
            v.reserve(n + PAD);
        }
        // The scatter writes straight into the spare capacity (no zeroing first).
        let (xs, ys, zs) = (
            &mut rel.x.spare_capacity_mut()[..n],
            &mut rel.y.spare_capacity_mut()[..n],
            &mut rel.z.spare_capacity_mut()[..n],
        );
        for (p, &id) in points.iter().zip(&self.ids) {
            let slot = &mut starts[id as usize + 1];
            let j = *slot as usize;
            // Same subtraction as for the ids, so a point's cell and coordinates agree.
            xs[j].write(p.x - m[0]);
            ys[j].write(p.y - m[1]);
            zs[j].write(p.z - m[2]);
            *slot += 1;
        }
        // SAFETY: every index `0..n` was written exactly once: cell `id` writes the slots
        // `start(id) .. start(id) + count(id)`, and these ranges of the prefix sums tile `0..n`.
        unsafe {
            rel.x.set_len(n);
            rel.y.set_len(n);
            rel.z.set_len(n);
        }
        // The padding the SIMD queries may load past the last point (never counted).
        for v in [&mut rel.x, &mut rel.y, &mut rel.z] {
            for slot in &mut v.spare_capacity_mut()[..PAD] {
                slot.write(0.0);
            }
        }
        starts.truncate(n_cells + 1);
        let rows = dims[1] * dims[2];
        self.row_bits.clear();
        self.row_bits.resize(rows.div_ceil(64) + 1, 0);
        for (row, cells) in starts.windows(dims[0] + 1).step_by(dims[0]).enumerate() {
            self.row_bits[row / 64] |= u64::from(cells[0] != cells[dims[0]]) << (row % 64);
        }
        self.cell = cell;
        self.inv = inv;
        self.dims = dims;
        self.occupied = occupied;
        true
    }

    /// Occupied cells of the grid with cells twice as large (same anchor): exactly the
    /// occupied voxels of size `2 * cell_size()` (`floor(x / 2c) = floor(floor(x / c) / 2)`, and
    /// `x * (1 / 2c)` is exactly half of `x * (1 / c)` in floating point, the factor being a power
    /// of two).
    pub(crate) fn occupied_double(&self) -> usize {
        let [nx, ny, nz] = self.dims;
        let (cx, cy) = (nx.div_ceil(2), ny.div_ceil(2));
        let mut seen = vec![false; cx * cy * nz.div_ceil(2)];
        let mut count = 0;
        for iz in 0..nz {
            for iy in 0..ny {
                let base = nx * (iy + ny * iz);
                if self.starts[base] == self.starts[base + nx] {
                    continue; // empty row
                }
                let coarse_row = cx * ((iy / 2) + cy * (iz / 2));
                for ix in 0..nx {
                    if self.starts[base + ix] < self.starts[base + ix + 1] {
                        let flag = &mut seen[coarse_row + ix / 2];
                        count += usize::from(!*flag);
                        *flag = true;
                    }
                }
            }
        }
        count
    }

    /// Edge of a cell.
    pub(crate) fn cell_size(&self) -> f64 {
        self.cell
    }

    /// Adds to `sums` every point `p` with `|p - q|^2 <= radius^2` as `d = p - q`; `q` is relative
    /// to the frame minimum like the points.
    #[inline]
    pub(crate) fn sum_within(&self, q: [f64; 3], radius: f64, sums: &mut LaneSums) {
        self.sum_within_at(self.isa, q, radius, sums);
    }

    /// [`Self::sum_within`] with the kernel of level `isa` (at most the grid's level, which is
    /// at most the CPU's; the tests compare every level).
    #[inline(always)]
    fn sum_within_at(&self, isa: Isa, q: [f64; 3], radius: f64, sums: &mut LaneSums) {
        let isa = isa.min(self.isa);
        #[cfg(all(target_arch = "x86_64", ndt_avx512))]
        if isa >= Isa::Avx512 {
            // SAFETY: `isa` is capped at the CPU's level; level AVX-512 means AVX2, AVX-512F
            // and AVX-512VL.
            unsafe { self.sum_within_avx512(q, radius, sums) };
            return;
        }
        #[cfg(target_arch = "x86_64")]
        if isa >= Isa::Avx2 {
            // SAFETY: `isa` is capped at the CPU's level; level AVX2 means AVX2.
            unsafe { self.sum_within_avx2(q, radius, sums) };
            return;
        }
        let _ = isa;
        let r2 = radius * radius;
        self.rows(q, radius, |s, e| self.scan(s, e, q, r2, sums));
    }

    /// Calls `visit(s, e)` for the point range `s..e` of every (y, z) row that intersects the
    /// ball: the cells of the row that the ball's chord touches.
    #[inline(always)]
    fn rows(&self, q: [f64; 3], radius: f64, mut visit: impl FnMut(usize, usize)) {
        let r2 = radius * radius;
        // Cell index ranges; `floor_index` truncates (= floor for the non-negative values kept) and
        // saturates negatives to 0, so no libm floor call is needed. A range starting at index
        // `dims - 1` or below touches the grid (`lo` may be fractional within the last cell).
        let range = |a: usize| -> Option<(usize, usize)> {
            let lo = (q[a] - radius) * self.inv;
            let hi = (q[a] + radius) * self.inv;
            if hi < 0.0 || lo >= self.dims[a] as f64 {
                return None;
            }
            Some((floor_index(lo), floor_index(hi).min(self.dims[a] - 1)))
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
        // Squared y gaps, once per query (the usual 5 rows of cells of `radius / 2`).
        let mut gy2 = [0.0f64; 8];
        let short = y1 - y0 < gy2.len();
        if short {
            for (g, iy) in gy2.iter_mut().zip(y0..=y1) {
                let gy = gap(1, iy);
                *g = gy * gy;
            }
        }
        for iz in z0..=z1 {
            let gz = gap(2, iz);
            let rz = r2 - gz * gz;
            if rz < 0.0 {
                continue;
            }
            let plane = ny * iz;
            for iy in y0..=y1 {
                let base = nx * (iy + plane);
                // An empty row (most of them in 3-D) costs two loads.
                if self.starts[base] == self.starts[base + nx] {
                    continue;
                }
                let g2 = if short {
                    gy2[iy - y0]
                } else {
                    let gy = gap(1, iy);
                    gy * gy
                };
                let rem = rz - g2;
                if rem < 0.0 {
                    continue;
                }
                let h = rem.sqrt();
                let lo = (q[0] - h) * self.inv;
                let hi = (q[0] + h) * self.inv;
                if hi < 0.0 || lo >= nx as f64 {
                    continue;
                }
                let (x0, x1) = (floor_index(lo), floor_index(hi).min(nx - 1));
                let (s, e) = (
                    self.starts[base + x0] as usize,
                    self.starts[base + x1 + 1] as usize,
                );
                if s < e {
                    visit(s, e);
                }
            }
        }
    }

    /// Bits `0..width` (`width <= 8`) are the occupancy of the rows `iy..iy + width` of slab `iz`
    /// (rows inside the grid: `iy + width <= ny`).
    #[inline(always)]
    fn row_window(&self, iy: usize, iz: usize, width: usize) -> u64 {
        let bit = iy + self.dims[1] * iz;
        let (word, off) = (bit / 64, bit % 64);
        let two = (u128::from(self.row_bits[word + 1]) << 64) | u128::from(self.row_bits[word]);
        ((two >> off) as u64) & ((1u64 << width) - 1)
    }

    /// The chunks of the row slices of [`Self::rows`], in the same order and split the same way
    /// (full chunks from the slice start, then the tail), into `list`; `false` if they do not
    /// fit in it.
    ///
    /// A ball of at most 8 x 8 rows (always, with cells of `radius / 2`: 5 x 5) is one bit mask,
    /// bit `8 kz + ky` for row `(y0 + ky, z0 + kz)`: the rows inside the ball (the test of
    /// [`Self::rows`], for eight rows of a slab at once) and holding a point (the grid's row
    /// occupancy bits), visited in bit order, i.e. z-major then y as in [`Self::rows`]. So the
    /// empty rows (most of them in 3-D) and the corners of the block cost no load and no branch;
    /// the loop over the set bits ends with one branch per query. Wider balls take the row loop
    /// of [`Self::rows`].
    #[inline(always)]
    fn ball_chunks(&self, q: [f64; 3], radius: f64, list: &mut ChunkList) -> bool {
        list.len = 0;
        let r2 = radius * radius;
        // As in `rows`.
        let range = |a: usize| -> Option<(usize, usize)> {
            let lo = (q[a] - radius) * self.inv;
            let hi = (q[a] + radius) * self.inv;
            if hi < 0.0 || lo >= self.dims[a] as f64 {
                return None;
            }
            Some((floor_index(lo), floor_index(hi).min(self.dims[a] - 1)))
        };
        let (Some((y0, y1)), Some((z0, z1))) = (range(1), range(2)) else {
            return true;
        };
        let gap = |a: usize, i: usize| -> f64 {
            let lo = i as f64 * self.cell;
            let hi = lo + self.cell;
            (lo - q[a]).max(q[a] - hi).max(0.0)
        };
        let (nx, ny) = (self.dims[0], self.dims[1]);
        const W: usize = 8;
        if y1 - y0 < W && z1 - z0 < W {
            // Squared y gaps; rows past `y1` get +inf, hence `rem = -inf`: outside.
            let mut gy2 = [f64::INFINITY; W];
            for (g, iy) in gy2.iter_mut().zip(y0..=y1) {
                let gy = gap(1, iy);
                *g = gy * gy;
            }
            let width = y1 - y0 + 1;
            let mut rz = [0.0f64; W];
            let mut mask = 0u64;
            for (kz, iz) in (z0..=z1).enumerate() {
                let gz = gap(2, iz);
                let r = r2 - gz * gz;
                rz[kz] = r;
                // `rows` skips a slab with `rz < 0`, then a row with `rz - gy^2 < 0` (NaN
                // passes both tests, as there).
                let inside: [bool; W] = std::array::from_fn(|k| {
                    let rem = r - gy2[k];
                    rem >= 0.0 || rem.is_nan()
                });
                let inside = (0..W).fold(0u64, |m, k| m | (u64::from(inside[k]) << k));
                let slab = if r < 0.0 { 0 } else { u64::MAX };
                mask |= (inside & slab & self.row_window(y0, iz, width)) << (W * kz);
            }
            while mask != 0 {
                let k = mask.trailing_zeros() as usize;
                mask &= mask - 1;
                let (kz, ky) = (k / W, k % W);
                let base = nx * ((y0 + ky) + ny * (z0 + kz));
                let (s, e) = self.row_slice(base, rz[kz] - gy2[ky], q[0]);
                if !list.push(s as usize, e as usize) {
                    return false;
                }
            }
            return true;
        }
        for iz in z0..=z1 {
            let gz = gap(2, iz);
            let rz = r2 - gz * gz;
            if rz < 0.0 {
                continue;
            }
            for iy in y0..=y1 {
                let base = nx * (iy + ny * iz);
                let gy = gap(1, iy);
                let rem = rz - gy * gy;
                // A row outside the ball or empty lists no chunk.
                if rem < 0.0 || self.starts[base] == self.starts[base + nx] {
                    continue;
                }
                let (s, e) = self.row_slice(base, rem, q[0]);
                if !list.push(s as usize, e as usize) {
                    return false;
                }
            }
        }
        true
    }

    /// The point range `s..e` of the row at `base` (the id of its cell `ix = 0`) that a ball
    /// with squared half-chord `rem` (not `< 0`) around x `qx` cuts, as [`Self::rows`] slices
    /// it; empty (`s == e`) for a chord that misses the grid, which is not branched on.
    #[inline(always)]
    fn row_slice(&self, base: usize, rem: f64, qx: f64) -> (u32, u32) {
        let nx = self.dims[0];
        // `dims < 1e12` (`rebuild`), so `nx - 1` and `nx` are exact in f64.
        let (top_x, nx_f) = ((nx - 1) as f64, nx as f64);
        // The row's cell starts and its end (`base + nx <= cells` as `iy < ny`, `iz < nz`).
        let row = &self.starts[base..=base + nx];
        // `rem >= 0` or NaN here (`-0` gives `h = -0`, the same bounds as `+0`).
        let h = rem.sqrt();
        let lo = (qx - h) * self.inv;
        let hi = (qx + h) * self.inv;
        // The rows that `rows` skips give an empty slice.
        let hit = !(hi < 0.0 || lo >= nx_f);
        let (x0, x1) = (clamped_index(lo, top_x), clamped_index(hi, top_x));
        let s = row[x0];
        (s, if hit { row[x1 + 1] } else { s })
    }

    /// Branch-free masked sums over points `s..e`, `LANES` at a time (portable).
    #[inline(always)]
    fn scan(&self, s: usize, e: usize, q: [f64; 3], r2: f64, out: &mut LaneSums) {
        let (xs, ys, zs) = (&self.rel.x[s..e], &self.rel.y[s..e], &self.rel.z[s..e]);
        // Local copy: the accumulators stay in registers for the whole slice.
        let mut sums = *out;
        let acc = &mut sums;
        let mut lane = |l: usize, x: f64, y: f64, z: f64| {
            let (dx, dy, dz) = (x - q[0], y - q[1], z - q[2]);
            let m = if dx * dx + dy * dy + dz * dz <= r2 {
                1.0
            } else {
                0.0
            };
            let (mx, my, mz) = (m * dx, m * dy, m * dz);
            acc.n += m as u64;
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
        *out = sums;
    }

    /// The radius query with AVX2 intrinsics: the same operations in the same order per lane as
    /// [`Self::scan`], so the sums agree bit for bit. (A mask `and` gives `+0` where the portable
    /// code multiplies by `0.0` and may give `-0`; the accumulators start at `+0`, and an IEEE sum
    /// is `-0` only if both terms are, so adding either zero leaves them unchanged. The tail of a
    /// row, fewer than `LANES` points, is one masked step: lane `l` takes tail point `l`, as in
    /// the portable code.)
    ///
    /// The rows' chunks are listed first ([`Self::ball_chunks`]) and scanned in one flat loop.
    /// Blocked for the sixteen ymm registers: the nine moment accumulators, `d` and the mask stay
    /// in registers (the query point and radius are memory operands), so no accumulator is
    /// spilled to the stack (a spilled one turns every step into a store-to-load round trip).
    /// For that the count is kept in a general register (a popcount of the mask, exact) and the
    /// live-lane mask of a chunk is one table load; the squares of the distance test are not
    /// kept for the moments (recomputing them is cheaper than the registers they would hold).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn sum_within_avx2(&self, q: [f64; 3], radius: f64, out: &mut LaneSums) {
        use std::arch::x86_64::*;
        let r2 = radius * radius;
        let mut list = ChunkList::new();
        if !self.ball_chunks(q, radius, &mut list) {
            // A query of more chunks than a list holds: the portable scan (same bits).
            self.rows(q, radius, |s, e| self.scan(s, e, q, r2, out));
            return;
        }
        let (xs, ys, zs) = (&self.rel.x, &self.rel.y, &self.rel.z);
        let n_points = xs.len();
        assert!(ys.len() == n_points && zs.len() == n_points);
        let ld = |v: &[f64; LANES]| unsafe { _mm256_loadu_pd(v.as_ptr()) };
        let mut count = out.n;
        let mut s1 = [ld(&out.s[0]), ld(&out.s[1]), ld(&out.s[2])];
        let mut s2 = [
            ld(&out.ss[0]),
            ld(&out.ss[1]),
            ld(&out.ss[2]),
            ld(&out.ss[3]),
            ld(&out.ss[4]),
            ld(&out.ss[5]),
        ];
        let (qx, qy, qz) = (
            _mm256_set1_pd(q[0]),
            _mm256_set1_pd(q[1]),
            _mm256_set1_pd(q[2]),
        );
        let rr = _mm256_set1_pd(r2);
        let (px, py, pz) = (xs.as_ptr(), ys.as_ptr(), zs.as_ptr());
        for (s, live) in list.chunks() {
            // SAFETY: the table row holds `LANES` i64.
            let live = unsafe { _mm256_loadu_si256(LIVE_LANES[live & 7].as_ptr().cast()) };
            assert!(s < n_points);
            // SAFETY: `s < n_points` and each array has `PAD >= LANES - 1` initialised slots
            // past its end (`rebuild`), so `s..s + LANES` is allocated and initialised.
            let (x, y, z) = unsafe {
                (
                    _mm256_loadu_pd(px.add(s)),
                    _mm256_loadu_pd(py.add(s)),
                    _mm256_loadu_pd(pz.add(s)),
                )
            };
            let dx = _mm256_sub_pd(x, qx);
            let dy = _mm256_sub_pd(y, qy);
            let dz = _mm256_sub_pd(z, qz);
            let d2 = _mm256_add_pd(
                _mm256_add_pd(_mm256_mul_pd(dx, dx), _mm256_mul_pd(dy, dy)),
                _mm256_mul_pd(dz, dz),
            );
            let m = _mm256_and_pd(
                _mm256_cmp_pd::<_CMP_LE_OQ>(d2, rr),
                _mm256_castsi256_pd(live),
            );
            count += u64::from(POPCOUNT[_mm256_movemask_pd(m) as usize & ((1 << LANES) - 1)]);
            let (mx, my, mz) = (
                _mm256_and_pd(m, dx),
                _mm256_and_pd(m, dy),
                _mm256_and_pd(m, dz),
            );
            s1[0] = _mm256_add_pd(s1[0], mx);
            s1[1] = _mm256_add_pd(s1[1], my);
            s1[2] = _mm256_add_pd(s1[2], mz);
            s2[0] = _mm256_add_pd(s2[0], _mm256_mul_pd(mx, dx));
            s2[1] = _mm256_add_pd(s2[1], _mm256_mul_pd(mx, dy));
            s2[2] = _mm256_add_pd(s2[2], _mm256_mul_pd(mx, dz));
            s2[3] = _mm256_add_pd(s2[3], _mm256_mul_pd(my, dy));
            s2[4] = _mm256_add_pd(s2[4], _mm256_mul_pd(my, dz));
            s2[5] = _mm256_add_pd(s2[5], _mm256_mul_pd(mz, dz));
        }
        let st = |v: &mut [f64; LANES], r: __m256d| unsafe { _mm256_storeu_pd(v.as_mut_ptr(), r) };
        out.n = count;
        for (v, r) in out.s.iter_mut().zip(s1) {
            st(v, r);
        }
        for (v, r) in out.ss.iter_mut().zip(s2) {
            st(v, r);
        }
    }

    /// [`Self::sum_within_avx2`] with AVX-512VL: the mask of each step is a mask register and
    /// the accumulators take masked adds (`acc = k ? acc + v : acc`), which saves the six `and`s
    /// of the AVX2 step; 32 vector registers hold every accumulator. The same bits: a lane that
    /// the AVX2 step adds `+-0` to is left unchanged here, which is the same value (the
    /// accumulators are never `-0`, see above), and a live lane adds the same product.
    /// Only built by compilers where these target features are stable (Rust 1.89; `build.rs`).
    #[cfg(all(target_arch = "x86_64", ndt_avx512))]
    // The AVX-512 intrinsics are stable since 1.89; `ndt_avx512` is only set by such compilers.
    #[allow(clippy::incompatible_msrv)]
    #[target_feature(enable = "avx2,avx512f,avx512vl")]
    unsafe fn sum_within_avx512(&self, q: [f64; 3], radius: f64, out: &mut LaneSums) {
        use std::arch::x86_64::*;
        let r2 = radius * radius;
        let (xs, ys, zs) = (&self.rel.x, &self.rel.y, &self.rel.z);
        let n_points = xs.len();
        assert!(ys.len() == n_points && zs.len() == n_points);
        let ld = |v: &[f64; LANES]| unsafe { _mm256_loadu_pd(v.as_ptr()) };
        let mut count = out.n;
        let mut s1 = [ld(&out.s[0]), ld(&out.s[1]), ld(&out.s[2])];
        let mut s2 = [
            ld(&out.ss[0]),
            ld(&out.ss[1]),
            ld(&out.ss[2]),
            ld(&out.ss[3]),
            ld(&out.ss[4]),
            ld(&out.ss[5]),
        ];
        let (qx, qy, qz) = (
            _mm256_set1_pd(q[0]),
            _mm256_set1_pd(q[1]),
            _mm256_set1_pd(q[2]),
        );
        let rr = _mm256_set1_pd(r2);
        let (px, py, pz) = (xs.as_ptr(), ys.as_ptr(), zs.as_ptr());
        let mut list = ChunkList::new();
        if !self.ball_chunks(q, radius, &mut list) {
            // A query of more chunks than a list holds: the portable scan (same bits).
            self.rows(q, radius, |s, e| self.scan(s, e, q, r2, out));
            return;
        }
        for (s, live) in list.chunks() {
            // Lanes `0..live` (1 to `LANES` live points).
            let live: __mmask8 = (1u8 << (live & 7)).wrapping_sub(1);
            assert!(s < n_points);
            // SAFETY: `s < n_points`; full loads stay inside the arrays' padding (`PAD`), the
            // masked loads touch only live lanes, i.e. points of the row's slice.
            let (x, y, z) = unsafe {
                if s + LANES <= n_points {
                    (
                        _mm256_loadu_pd(px.add(s)),
                        _mm256_loadu_pd(py.add(s)),
                        _mm256_loadu_pd(pz.add(s)),
                    )
                } else {
                    (
                        _mm256_maskz_loadu_pd(live, px.add(s)),
                        _mm256_maskz_loadu_pd(live, py.add(s)),
                        _mm256_maskz_loadu_pd(live, pz.add(s)),
                    )
                }
            };
            let dx = _mm256_sub_pd(x, qx);
            let dy = _mm256_sub_pd(y, qy);
            let dz = _mm256_sub_pd(z, qz);
            let d2 = _mm256_add_pd(
                _mm256_add_pd(_mm256_mul_pd(dx, dx), _mm256_mul_pd(dy, dy)),
                _mm256_mul_pd(dz, dz),
            );
            let k = _mm256_mask_cmp_pd_mask::<_CMP_LE_OQ>(live, d2, rr);
            count += u64::from(POPCOUNT[usize::from(k) & ((1 << LANES) - 1)]);
            s1[0] = _mm256_mask_add_pd(s1[0], k, s1[0], dx);
            s1[1] = _mm256_mask_add_pd(s1[1], k, s1[1], dy);
            s1[2] = _mm256_mask_add_pd(s1[2], k, s1[2], dz);
            s2[0] = _mm256_mask_add_pd(s2[0], k, s2[0], _mm256_mul_pd(dx, dx));
            s2[1] = _mm256_mask_add_pd(s2[1], k, s2[1], _mm256_mul_pd(dx, dy));
            s2[2] = _mm256_mask_add_pd(s2[2], k, s2[2], _mm256_mul_pd(dx, dz));
            s2[3] = _mm256_mask_add_pd(s2[3], k, s2[3], _mm256_mul_pd(dy, dy));
            s2[4] = _mm256_mask_add_pd(s2[4], k, s2[4], _mm256_mul_pd(dy, dz));
            s2[5] = _mm256_mask_add_pd(s2[5], k, s2[5], _mm256_mul_pd(dz, dz));
        }
        let st = |v: &mut [f64; LANES], r: __m256d| unsafe { _mm256_storeu_pd(v.as_mut_ptr(), r) };
        out.n = count;
        for (v, r) in out.s.iter_mut().zip(s1) {
            st(v, r);
        }
        for (v, r) in out.ss.iter_mut().zip(s2) {
            st(v, r);
        }
    }
}

/// The cell ids of the points in whole groups of four (the caller does the rest), appended to
/// `ids`: the scalar arithmetic of [`PointGrid::rebuild`] four lanes at a time (same subtraction
/// and product; truncating `min(v, dims - 1)` then `max(0)` equals `floor_index(v).min(dims - 1)`
/// for every finite `v`; the linear id fits `i32` because the cell count does). The coordinates
/// of four points come from three loads and a 3 x 4 transpose in registers (permutes, a blend
/// and two shuffles), not from gathers, which are slow on AMD cores.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn cell_ids_avx2(
    points: &[Point3<f64>],
    min: &[f64; 3],
    inv: f64,
    dims: [usize; 3],
    ids: &mut Vec<u32>,
) {
    use std::arch::x86_64::*;
    let chunks = points.len() / 4;
    ids.reserve(4 * chunks);
    let base: *const f64 = points.as_ptr().cast();
    // Point3<f64> is three contiguous f64 (nalgebra's repr(C) storage).
    const _: () = assert!(std::mem::size_of::<Point3<f64>>() == 24);
    let vinv = _mm256_set1_pd(inv);
    let zero = _mm_setzero_si128();
    let (nx, ny) = (
        _mm_set1_epi32(dims[0] as i32),
        _mm_set1_epi32(dims[1] as i32),
    );
    let axis = |v: __m256d, a: usize| {
        let v = _mm256_sub_pd(v, _mm256_set1_pd(min[a]));
        let t = _mm256_min_pd(_mm256_mul_pd(v, vinv), _mm256_set1_pd((dims[a] - 1) as f64));
        _mm_max_epi32(_mm256_cvttpd_epi32(t), zero)
    };
    let mut out = [0u32; 4];
    for c in 0..chunks {
        // SAFETY: chunk `c` covers points `4c..4c + 4` (12 f64), all inside the slice.
        let (a, b, d) = unsafe {
            let p = base.add(12 * c);
            (
                _mm256_loadu_pd(p),        // x0 y0 | z0 x1
                _mm256_loadu_pd(p.add(4)), // y1 z1 | x2 y2
                _mm256_loadu_pd(p.add(8)), // z2 x3 | y3 z3
            )
        };
        let p = _mm256_permute2f128_pd::<0x21>(a, b); // z0 x1 | y1 z1
        let q = _mm256_permute2f128_pd::<0x21>(b, d); // x2 y2 | z2 x3
        let l = _mm256_permute2f128_pd::<0x20>(a, q); // x0 y0 | x2 y2
        let m = _mm256_permute2f128_pd::<0x20>(p, d); // z0 x1 | z2 x3
        let n = _mm256_permute2f128_pd::<0x31>(p, d); // y1 z1 | y3 z3
        let x = _mm256_blend_pd::<0b1010>(l, m); // x0 x1 | x2 x3
        let y = _mm256_shuffle_pd::<0b0101>(l, n); // y0 y1 | y2 y3
        let z = _mm256_shuffle_pd::<0b1010>(m, n); // z0 z1 | z2 z3
        let (ix, iy, iz) = (axis(x, 0), axis(y, 1), axis(z, 2));
        let id = _mm_add_epi32(
            ix,
            _mm_mullo_epi32(nx, _mm_add_epi32(iy, _mm_mullo_epi32(ny, iz))),
        );
        // SAFETY: `out` holds four u32.
        unsafe { _mm_storeu_si128(out.as_mut_ptr().cast(), id) };
        ids.extend_from_slice(&out);
    }
}

/// `floor_index(v).min(top)` for every `v` (negatives and NaN to 0), given `top_f = top as f64`
/// exactly: `v` is clamped to `[0, top]` first (plain compares, which send NaN to 0), so the
/// conversion needs none of the saturating cast's range and NaN checks.
#[inline(always)]
fn clamped_index(v: f64, top_f: f64) -> usize {
    let t = if v > 0.0 { v } else { 0.0 };
    let t = if t < top_f { t } else { top_f };
    // SAFETY: `0 <= t <= top_f < 2^63` and finite, so the truncation fits an i64.
    unsafe { t.to_int_unchecked::<i64>() as usize }
}

/// `v as usize` (truncation, negatives and NaN to 0) by way of one signed conversion
/// instruction: x86-64 has no f64 -> u64 conversion before AVX-512, so `as usize` is a branchy
/// sequence. Equal to `v as usize` wherever the result is later clamped below `2^63`.
#[inline(always)]
fn floor_index(v: f64) -> usize {
    (v as i64).max(0) as usize
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;

    /// Points on a noisy plane plus a noisy pole, in metres (odd counts per cell, so chunk
    /// remainders of every length occur).
    fn cloud(n: usize) -> Vec<Point3<f64>> {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        (0..n)
            .map(|i| {
                if i % 5 == 0 {
                    Point3::new(
                        3.0 + rng.random_range(-0.1..0.1),
                        4.0 + rng.random_range(-0.1..0.1),
                        rng.random_range(0.0..6.0),
                    )
                } else {
                    Point3::new(
                        rng.random_range(0.0..8.0),
                        rng.random_range(0.0..8.0),
                        rng.random_range(-0.02..0.02),
                    )
                }
            })
            .collect()
    }

    fn bits(s: &LaneSums) -> Vec<u64> {
        let (n, m, ss) = s.reduce();
        let mut v = vec![n];
        v.extend(m.iter().chain(&ss).map(|x| x.to_bits()));
        v
    }

    /// Every level this CPU runs (a cross-level test compares them all), printed per test.
    fn levels(test: &str) -> Vec<Isa> {
        let levels = ndt_cpu::runnable();
        let names: Vec<&str> = levels.iter().map(|i| i.name()).collect();
        eprintln!("{test}: levels {names:?} ({})", ndt_cpu::describe());
        levels
    }

    #[test]
    fn cell_ids_are_the_scalar_ids_at_every_level() {
        let mut points = cloud(10_003);
        points.push(Point3::new(-0.3, 9.0, 7.0)); // beyond the frame: clamped like the scalar
        let frame = GridFrame::of(&points[..10_003]);
        for isa in levels("cell_ids_are_the_scalar_ids_at_every_level") {
            let grid = PointGrid::build(&points, &frame, 0.4, isa).expect("small grid");
            assert_eq!(grid.isa, isa);
            check_ids(&grid, &points, &frame);
        }
    }

    fn check_ids(grid: &PointGrid, points: &[Point3<f64>], frame: &GridFrame) {
        let m = frame.min;
        let index = |v: f64, a: usize| floor_index(v * grid.inv).min(grid.dims[a] - 1);
        let scalar: Vec<u32> = points
            .iter()
            .map(|p| {
                let (x, y, z) = (p.x - m[0], p.y - m[1], p.z - m[2]);
                let [nx, ny, _] = grid.dims;
                (index(x, 0) + nx * (index(y, 1) + ny * index(z, 2))) as u32
            })
            .collect();
        assert_eq!(grid.ids, scalar);
    }

    /// The portable scan's sums of one query, checked equal bit for bit to the dispatched query
    /// and to the query of every level in `levels`; the count.
    fn check_query(grid: &PointGrid, levels: &[Isa], q: [f64; 3], radius: f64) -> u64 {
        let mut portable = LaneSums::default();
        grid.rows(q, radius, |s, e| {
            grid.scan(s, e, q, radius * radius, &mut portable)
        });
        let mut dispatched = LaneSums::default();
        grid.sum_within(q, radius, &mut dispatched);
        assert_eq!(bits(&portable), bits(&dispatched), "query {q:?}");
        for &isa in levels {
            let mut at = LaneSums::default();
            grid.sum_within_at(isa, q, radius, &mut at);
            assert_eq!(bits(&portable), bits(&at), "{isa}: query {q:?}");
        }
        portable.reduce().0
    }

    #[test]
    fn row_bits_mark_exactly_the_rows_with_points() {
        let mut points = cloud(5_001);
        // Rows above the plane whose only point is in the last or the first x cell.
        let (x_lo, x_hi) = points.iter().fold((f64::MAX, f64::MIN), |(lo, hi), p| {
            (lo.min(p.x), hi.max(p.x))
        });
        points.extend([
            Point3::new(x_hi, 1.0, 3.0),
            Point3::new(x_hi, 7.0, 5.5),
            Point3::new(x_lo, 2.0, 4.0),
        ]);
        let frame = GridFrame::of(&points);
        let grid = PointGrid::build(&points, &frame, 0.4, Isa::Portable).expect("small grid");
        let [_, ny, nz] = grid.dims;
        let mut occupied = vec![false; ny * nz];
        for p in &points {
            let index =
                |v: f64, a: usize| ((v * (1.0 / 0.4)).floor() as usize).min(grid.dims[a] - 1);
            let (iy, iz) = (index(p.y - frame.min[1], 1), index(p.z - frame.min[2], 2));
            occupied[iy + ny * iz] = true;
        }
        assert!(occupied.iter().any(|o| !o), "some rows are empty");
        for iz in 0..nz {
            for iy in 0..ny {
                // Windows of every width that fits, starting at this row.
                for width in 1..=(ny - iy).min(8) {
                    let expected = (0..width)
                        .map(|k| u64::from(occupied[iy + k + ny * iz]) << k)
                        .sum::<u64>();
                    assert_eq!(grid.row_window(iy, iz, width), expected, "row {iy} {iz}");
                }
            }
        }
    }

    #[test]
    fn clamped_index_is_the_saturating_index() {
        let specials = [
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            -0.0,
            0.0,
            -0.5,
            0.5,
            1e300,
            -1e300,
            9.3e18,
        ];
        for top in [0usize, 1, 7, 49, 1 << 40] {
            let values = specials
                .iter()
                .copied()
                .chain((0..200).map(|i| i as f64 * 0.37 - 3.0))
                .chain([
                    top as f64 - 1e-9,
                    top as f64,
                    top as f64 + 0.5,
                    top as f64 + 1.0,
                ]);
            for v in values {
                assert_eq!(
                    clamped_index(v, top as f64),
                    floor_index(v).min(top),
                    "v {v} top {top}"
                );
            }
        }
    }

    #[test]
    fn crowded_rows_and_long_chunk_lists_give_the_same_bits() {
        // 30k points in a 1.2 m cube: rows of ~3000 points (the long-row path) and queries of
        // far more chunks than one list holds (flushes), plus sparse rows around.
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut points: Vec<Point3<f64>> = (0..30_000)
            .map(|_| {
                Point3::new(
                    rng.random_range(1.0..2.2),
                    rng.random_range(1.0..2.2),
                    rng.random_range(1.0..2.2),
                )
            })
            .collect();
        points.extend((0..501).map(|i| Point3::new(0.01 * i as f64, 0.0, 3.0)));
        // A dense pole: rows of ~100 points in one cell (more than `ROW_CHUNKS` chunks), queries
        // that still fit in one list.
        points.extend((0..1000).map(|_| {
            Point3::new(
                3.3 + rng.random_range(0.0..0.1),
                0.1 + rng.random_range(0.0..0.1),
                rng.random_range(0.0..4.0),
            )
        }));
        let frame = GridFrame::of(&points);
        let levels = levels("crowded_rows_and_long_chunk_lists_give_the_same_bits");
        let grid = PointGrid::build(&points, &frame, 0.4, ndt_cpu::detected()).expect("small grid");
        let mut total = 0;
        for i in 0..60 {
            let q = if i % 3 == 0 {
                [
                    3.35,
                    0.15 + rng.random_range(-0.5..0.5),
                    rng.random_range(0.0..4.0),
                ]
            } else {
                [
                    rng.random_range(0.0..3.5),
                    rng.random_range(0.0..2.5),
                    rng.random_range(0.5..3.5),
                ]
            };
            let n = check_query(&grid, &levels, q, 0.8);
            let brute = grid
                .rel
                .x
                .iter()
                .zip(&grid.rel.y)
                .zip(&grid.rel.z)
                .filter(|((x, y), z)| {
                    let d = [*x - q[0], *y - q[1], *z - q[2]];
                    d[0] * d[0] + d[1] * d[1] + d[2] * d[2] <= 0.64
                })
                .count();
            assert_eq!(n, brute as u64);
            total += n;
        }
        // The last point of the arrays (the end of the sorted order) and queries reaching it.
        for r in [0.01, 0.3, 0.8, 2.0] {
            let last = grid.rel.get(grid.rel.len() - 1);
            assert!(check_query(&grid, &levels, last, r) >= 1);
        }
        assert!(
            total > 50_000,
            "{total} hits: queries must reach the crowded cube"
        );
    }

    #[test]
    fn queries_agree_bit_for_bit_at_every_level() {
        let points = cloud(20_000);
        let frame = GridFrame::of(&points);
        let levels = levels("queries_agree_bit_for_bit_at_every_level");
        let grid = PointGrid::build(&points, &frame, 0.4, ndt_cpu::detected()).expect("small grid");
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let mut hits = 0;
        // 0.8: balls of 5 x 5 rows (the sampler's, one bit mask); 0.3: fewer rows; 1.7: 9 x 9
        // rows, wider than the mask (the row loop).
        for (i, radius) in (0..400).map(|i| (i, [0.8, 0.8, 0.3, 1.7][i % 4])) {
            let q = [
                rng.random_range(-0.5..8.5),
                rng.random_range(-0.5..8.5),
                rng.random_range(-0.5..6.5),
            ];
            let count = check_query(&grid, &levels, q, radius);
            // And all equal the brute-force count (also near the far faces of the box, where a
            // chord starting inside the last cell must still be scanned).
            let n = grid
                .rel
                .x
                .iter()
                .zip(&grid.rel.y)
                .zip(&grid.rel.z)
                .filter(|((x, y), z)| {
                    let d = [*x - q[0], *y - q[1], *z - q[2]];
                    d[0] * d[0] + d[1] * d[1] + d[2] * d[2] <= radius * radius
                })
                .count();
            assert_eq!(count, n as u64, "query {i}");
            hits += n;
        }
        assert!(hits > 10_000, "{hits} hits: queries must mostly hit points");
    }
}
