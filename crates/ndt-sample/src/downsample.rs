//! Step 1 of G: voxel-grid downsampling to about `k * c` seeds, by searching the voxel size.
//!
//! Voxel keys are integers relative to the cloud's bounding-box minimum, packed in a `u64`
//! (21 bits per axis). A pass numbers the occupied voxels in a dense array over the bounding box
//! when that is small (a few times the target count), otherwise in an open-addressing table, and
//! accumulates the voxel sums in the same sweep, so the pass that lands in the window also gives
//! the seeds ([`VoxelPass`]). A pass stops as soon as it exceeds a cap (a few times the target),
//! so a too-fine voxel size costs no more memory or time than a good one; each pass is
//! `O(points)` with no sort. The search is a safeguarded secant in `(ln size, ln count)` (the count
//! of a surface-like cloud falls roughly like `size^-2`; the local exponent is re-estimated from
//! the last two evaluations). The bucket grid of step 2 gives exact counts at its cell size and at
//! twice that for free, so the search typically needs 1-3 passes.

use nalgebra::Point3;
use ndt_cpu::Isa;

/// Bits per axis of a packed voxel key.
const KEY_BITS: u32 = 21;
/// Largest voxel index per axis.
pub(crate) const KEY_MAX: u64 = (1 << KEY_BITS) - 1;

/// Packs voxel indices (each `<= KEY_MAX`) as `ix << 42 | iy << 21 | iz`, so that key order is the
/// lexicographic order of `(ix, iy, iz)`.
#[inline]
pub(crate) fn pack(ix: u64, iy: u64, iz: u64) -> u64 {
    (ix << (2 * KEY_BITS)) | (iy << KEY_BITS) | iz
}

/// Unpacks [`pack`].
#[inline]
pub(crate) fn unpack(key: u64) -> [u64; 3] {
    [
        key >> (2 * KEY_BITS),
        (key >> KEY_BITS) & KEY_MAX,
        key & KEY_MAX,
    ]
}

/// Point coordinates as three arrays (structure of arrays), relative to a frame minimum.
#[derive(Debug, Clone, Default)]
pub(crate) struct Coords {
    /// x of every point.
    pub x: Vec<f64>,
    /// y of every point.
    pub y: Vec<f64>,
    /// z of every point.
    pub z: Vec<f64>,
}

impl Coords {
    /// Number of points.
    pub(crate) fn len(&self) -> usize {
        self.x.len()
    }

    /// Point `i`.
    #[cfg(test)]
    pub(crate) fn get(&self, i: usize) -> [f64; 3] {
        [self.x[i], self.y[i], self.z[i]]
    }
}

/// A voxel grid anchored at the bounding-box minimum of a cloud.
#[derive(Debug, Clone, Copy)]
pub(crate) struct GridFrame {
    /// Bounding-box minimum.
    pub min: [f64; 3],
    /// Bounding-box extent per axis.
    pub extent: [f64; 3],
}

impl GridFrame {
    /// Coordinates of `points` relative to `min`, into `out` (reusing its memory).
    pub(crate) fn relative_into(&self, points: &[Point3<f64>], out: &mut Coords) {
        for (a, v) in [&mut out.x, &mut out.y, &mut out.z].into_iter().enumerate() {
            v.clear();
            v.extend(points.iter().map(|p| p[a] - self.min[a]));
        }
    }

    /// The bounding box of finite `points`.
    pub(crate) fn of(points: &[Point3<f64>]) -> Self {
        // Four points per step into twelve independent lanes (vectorisable, no chain through
        // one accumulator); min and max are exact, so the order does not matter.
        let mut lo = [f64::INFINITY; 12];
        let mut hi = [f64::NEG_INFINITY; 12];
        let chunks = points.chunks_exact(4);
        let rest = chunks.remainder();
        for c in chunks {
            for (l, p) in c.iter().enumerate() {
                for a in 0..3 {
                    let v = p[a];
                    let i = 3 * l + a;
                    lo[i] = if v < lo[i] { v } else { lo[i] };
                    hi[i] = if v > hi[i] { v } else { hi[i] };
                }
            }
        }
        let mut min = [f64::INFINITY; 3];
        let mut max = [f64::NEG_INFINITY; 3];
        for (i, (&l, &h)) in lo.iter().zip(&hi).enumerate() {
            min[i % 3] = min[i % 3].min(l);
            max[i % 3] = max[i % 3].max(h);
        }
        for p in rest {
            for a in 0..3 {
                min[a] = min[a].min(p[a]);
                max[a] = max[a].max(p[a]);
            }
        }
        Self {
            min,
            extent: [max[0] - min[0], max[1] - min[1], max[2] - min[2]],
        }
    }

    /// Largest extent.
    pub(crate) fn max_extent(&self) -> f64 {
        self.extent[0].max(self.extent[1]).max(self.extent[2])
    }

    /// Smallest voxel size whose indices fit in [`KEY_BITS`] bits.
    pub(crate) fn min_voxel_size(&self) -> f64 {
        (self.max_extent() / (KEY_MAX - 1) as f64).max(f64::MIN_POSITIVE * 1e10)
    }

    /// Packed voxel key of a point given relative to `min`.
    #[inline]
    pub(crate) fn key(rel: &[f64; 3], inv_size: f64) -> u64 {
        // Non-negative by construction; `as` saturates and the min() guards the top edge.
        // i32 conversion is one instruction; indices never exceed 2^21 (the search keeps
        // extent / size below that), and rel >= 0.
        let ix = (((rel[0] * inv_size) as i32).max(0) as u64).min(KEY_MAX);
        let iy = (((rel[1] * inv_size) as i32).max(0) as u64).min(KEY_MAX);
        let iz = (((rel[2] * inv_size) as i32).max(0) as u64).min(KEY_MAX);
        pack(ix, iy, iz)
    }
}

/// Open-addressing set / map of packed voxel keys (linear probing, Fibonacci hashing).
pub(crate) struct KeyTable {
    keys: Vec<u64>,
    shift: u32,
    mask: usize,
    len: usize,
}

const EMPTY: u64 = u64::MAX;

impl Default for KeyTable {
    fn default() -> Self {
        Self::for_keys(0)
    }
}

impl KeyTable {
    /// A table that holds `n` keys at load factor <= 1/2.
    pub(crate) fn for_keys(n: usize) -> Self {
        let mut table = Self {
            keys: Vec::new(),
            shift: 64,
            mask: 0,
            len: 0,
        };
        table.reset(n);
        table
    }

    /// Empties the table and sizes it for `n` keys at load factor <= 1/2 (reusing its memory).
    pub(crate) fn reset(&mut self, n: usize) {
        let cap = (2 * n.max(8)).next_power_of_two();
        self.keys.clear();
        self.keys.resize(cap, EMPTY);
        self.shift = 64 - cap.trailing_zeros();
        self.mask = cap - 1;
        self.len = 0;
    }

    pub(crate) fn len(&self) -> usize {
        self.len
    }

    /// Slot of `key`, inserting it if absent; the flag says whether it was inserted.
    #[inline]
    pub(crate) fn insert(&mut self, key: u64) -> (usize, bool) {
        let mut i = (key.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> self.shift) as usize;
        loop {
            let k = self.keys[i];
            if k == key {
                return (i, false);
            }
            if k == EMPTY {
                self.keys[i] = key;
                self.len += 1;
                return (i, true);
            }
            i = (i + 1) & self.mask;
        }
    }

    /// Slot of `key` if present.
    #[inline]
    pub(crate) fn find(&self, key: u64) -> Option<usize> {
        let mut i = (key.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> self.shift) as usize;
        loop {
            let k = self.keys[i];
            if k == key {
                return Some(i);
            }
            if k == EMPTY {
                return None;
            }
            i = (i + 1) & self.mask;
        }
    }

    /// Number of slots.
    pub(crate) fn capacity(&self) -> usize {
        self.keys.len()
    }
}

/// Scratch of step 1, reused across calls: the key table and the per-voxel sums of the last
/// count pass.
///
/// A pass computes every point's voxel key and, in the same sweep, the voxel sums for the
/// centroids, so the pass whose count lands in the window also gives the seeds. Voxels are
/// numbered in order of first appearance (`keys`, `sums`); the table maps a key to that number.
/// Sums are added point by point in input order, the same order and hence the same bits as a
/// separate centroid pass. Points in a spatially coherent order (as the bucket grid leaves them)
/// mostly repeat the previous key, which skips the table (the running sums stay in registers).
#[derive(Default)]
pub(crate) struct VoxelPass {
    table: KeyTable,
    /// Voxel number of the key in each table slot.
    number_of_slot: Vec<u32>,
    /// Key of each voxel, by number.
    keys: Vec<u64>,
    /// `[sum x, sum y, sum z, n]` of each voxel (relative coordinates), by number.
    sums: Vec<[f64; 4]>,
    /// Voxel number of each voxel of the bounding box (dense passes), `u32::MAX` if empty.
    dense: Vec<u32>,
    /// Voxel size of the last pass if it completed (its sums are then those of every point).
    complete: Option<f64>,
    /// Count-only dense passes: the dense voxel id of every point, in input order.
    ids: Vec<u32>,
    /// Count-only dense passes: 1 for each occupied voxel of the bounding box.
    seen: Vec<u8>,
    /// Voxel size and dims of the last count-only pass (`ids` and `seen` are then its own).
    counted: Option<(f64, [usize; 3])>,
}

impl VoxelPass {
    /// Dims of the dense voxel array at `size` if it is small enough for a dense pass.
    fn dense_dims(rel: &Coords, extent: &[f64; 3], size: f64, cap: usize) -> Option<[usize; 3]> {
        let inv = 1.0 / size;
        let dims = extent.map(|e| (e * inv).floor() + 1.0);
        let volume = dims[0] * dims[1] * dims[2];
        (volume.is_finite()
            && volume <= (4 * cap.min(rel.len()) + (1 << 16)) as f64
            && volume < i32::MAX as f64)
            .then(|| dims.map(|d| d as usize))
    }

    /// What [`Self::run`] returns (occupied voxels at `size`, or `cap + 1` if more than `cap`),
    /// for the search: at level AVX2 with a dense array, a count-only pass that keeps every
    /// point's voxel id so that [`Self::finish`] can add the sums if this size is chosen;
    /// otherwise a full pass. `isa` must be supported by the CPU (see [`downsample`]).
    fn count(&mut self, rel: &Coords, extent: &[f64; 3], size: f64, cap: usize, isa: Isa) -> usize {
        #[cfg(target_arch = "x86_64")]
        if let Some(dims) = Self::dense_dims(rel, extent, size, cap)
            && isa >= Isa::Avx2
        {
            // SAFETY: `isa` is supported, and level AVX2 means the CPU has AVX2.
            let n = unsafe { self.count_dense_avx2(rel, size, dims) };
            return n.min(cap + 1);
        }
        self.run(rel, extent, size, cap, isa)
    }

    /// Makes the last pass at `size` complete (sums of every voxel): from the count-only pass's
    /// voxel ids if it was at `size`, else by a full pass.
    fn finish(&mut self, rel: &Coords, extent: &[f64; 3], size: f64, isa: Isa) {
        if self.complete == Some(size) {
            return;
        }
        match self.counted {
            Some((s, dims)) if s == size => self.sums_from_ids(rel, size, dims),
            _ => {
                self.run(rel, extent, size, rel.len(), isa);
            }
        }
    }

    /// The voxel ids (as [`Self::run_dense_avx2`] computes them) of every point into `ids`, the
    /// occupied voxels flagged in `seen`; returns their number. No sums, no numbering: one byte
    /// store per point, no branch.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn count_dense_avx2(&mut self, rel: &Coords, size: f64, dims: [usize; 3]) -> usize {
        use std::arch::x86_64::*;
        let inv = 1.0 / size;
        self.complete = None;
        self.counted = None;
        let volume = dims[0] * dims[1] * dims[2];
        self.seen.clear();
        self.seen.resize(volume, 0);
        let n = rel.len();
        assert!(rel.y.len() == n && rel.z.len() == n);
        let (xs, ys, zs) = (&rel.x[..n], &rel.y[..n], &rel.z[..n]);
        let vinv = _mm256_set1_pd(inv);
        let zero = _mm_setzero_si128();
        let top = dims.map(|d| _mm256_set1_pd((d - 1) as f64));
        let index = |v: __m256d, a: usize| {
            let t = _mm256_min_pd(_mm256_mul_pd(v, vinv), top[a]);
            _mm_max_epi32(_mm256_cvttpd_epi32(t), zero)
        };
        let (nx, ny) = (
            _mm_set1_epi32(dims[0] as i32),
            _mm_set1_epi32(dims[1] as i32),
        );
        self.ids.clear();
        self.ids.reserve(n);
        let chunks = n / 4;
        let mut four = [0u32; 4];
        let seen = &mut self.seen[..];
        for c in 0..chunks {
            let i = 4 * c;
            // SAFETY: `i + 4 <= n` for each array.
            let (vx, vy, vz) = unsafe {
                (
                    _mm256_loadu_pd(xs.as_ptr().add(i)),
                    _mm256_loadu_pd(ys.as_ptr().add(i)),
                    _mm256_loadu_pd(zs.as_ptr().add(i)),
                )
            };
            let id = _mm_add_epi32(
                index(vx, 0),
                _mm_mullo_epi32(
                    nx,
                    _mm_add_epi32(index(vy, 1), _mm_mullo_epi32(ny, index(vz, 2))),
                ),
            );
            // SAFETY: `four` holds four u32.
            unsafe { _mm_storeu_si128(four.as_mut_ptr().cast(), id) };
            for &v in &four {
                seen[v as usize] = 1;
            }
            self.ids.extend_from_slice(&four);
        }
        let index = |v: f64, a: usize| ((v * inv) as i64).max(0).min(dims[a] as i64 - 1) as usize;
        for i in 4 * chunks..n {
            let id = index(xs[i], 0) + dims[0] * (index(ys[i], 1) + dims[1] * index(zs[i], 2));
            seen[id] = 1;
            self.ids.push(id as u32);
        }
        self.counted = Some((size, dims));
        seen.iter().map(|&b| b as usize).sum()
    }

    /// The voxel sums of the count-only pass at `size` (whose ids and flags are kept): voxels
    /// numbered in key order, each voxel's points added one by one in input order (the same
    /// additions as [`Self::run_dense`], so the same sums and, after the key sort of
    /// [`Self::centroids`], the same seeds).
    fn sums_from_ids(&mut self, rel: &Coords, size: f64, dims: [usize; 3]) {
        self.keys.clear();
        self.sums.clear();
        self.dense.clear();
        self.dense.resize(self.seen.len(), u32::MAX);
        // Numbered in key order (x, then y, then z), so the key sort of `centroids` finds them
        // sorted already.
        let [nx, ny, nz] = dims;
        for ix in 0..nx {
            for iy in 0..ny {
                for iz in 0..nz {
                    let id = ix + nx * (iy + ny * iz);
                    if self.seen[id] != 0 {
                        self.dense[id] = self.keys.len() as u32;
                        self.keys.push(pack(ix as u64, iy as u64, iz as u64));
                    }
                }
            }
        }
        self.sums.resize(self.keys.len(), [0.0; 4]);
        let n = rel.len();
        assert!(self.ids.len() == n && rel.y.len() == n && rel.z.len() == n);
        for (i, &id) in self.ids.iter().enumerate() {
            let s = &mut self.sums[self.dense[id as usize] as usize];
            s[0] += rel.x[i];
            s[1] += rel.y[i];
            s[2] += rel.z[i];
            s[3] += 1.0;
        }
        self.complete = Some(size);
    }

    /// Occupied voxels at `size`, or `cap + 1` as soon as more than `cap` are found; `extent` is
    /// the bounding box of `rel` (from 0). `isa` must be supported by the CPU.
    fn run(&mut self, rel: &Coords, extent: &[f64; 3], size: f64, cap: usize, isa: Isa) -> usize {
        let inv = 1.0 / size;
        let dims = extent.map(|e| (e * inv).floor() + 1.0);
        let volume = dims[0] * dims[1] * dims[2];
        if volume.is_finite()
            && volume <= (4 * cap.min(rel.len()) + (1 << 16)) as f64
            && volume < i32::MAX as f64
        {
            let dims = dims.map(|d| d as usize);
            #[cfg(target_arch = "x86_64")]
            if isa >= Isa::Avx2 {
                // SAFETY: `isa` is supported, and level AVX2 means the CPU has AVX2.
                return unsafe { self.run_dense_avx2(rel, size, cap, dims) };
            }
            return self.run_dense(rel, size, cap, dims);
        }
        #[cfg(target_arch = "x86_64")]
        if isa >= Isa::Avx2 {
            // SAFETY: as above.
            return unsafe { self.run_avx2(rel, size, cap) };
        }
        self.run_portable(rel, size, cap)
    }

    /// [`Self::run`] with a dense array of voxel numbers over the `dims` voxels of the bounding
    /// box instead of the hash table (when that array is small). Same voxels, same numbering,
    /// same sums: voxel indices are `floor(x / size)` as in [`GridFrame::key`] (no clamp applies
    /// since `x <= extent`), and each voxel's sums are added point by point in input order.
    fn run_dense(&mut self, rel: &Coords, size: f64, cap: usize, dims: [usize; 3]) -> usize {
        let inv = 1.0 / size;
        self.keys.clear();
        self.sums.clear();
        self.complete = None;
        self.dense.clear();
        self.dense.resize(dims[0] * dims[1] * dims[2], u32::MAX);
        let index = |v: f64, a: usize| ((v * inv) as i64).max(0).min(dims[a] as i64 - 1) as usize;
        for ((&x, &y), &z) in rel.x.iter().zip(&rel.y).zip(&rel.z) {
            let (ix, iy, iz) = (index(x, 0), index(y, 1), index(z, 2));
            let slot = &mut self.dense[ix + dims[0] * (iy + dims[1] * iz)];
            if *slot == u32::MAX {
                if self.keys.len() >= cap {
                    return cap + 1;
                }
                *slot = self.keys.len() as u32;
                self.keys.push(pack(ix as u64, iy as u64, iz as u64));
                self.sums.push([0.0; 4]);
            }
            let s = &mut self.sums[*slot as usize];
            s[0] += x;
            s[1] += y;
            s[2] += z;
            s[3] += 1.0;
        }
        self.complete = Some(size);
        self.keys.len()
    }

    /// [`Self::run_dense`] with the voxel indices of four points computed at once and each point
    /// added as one `[x, y, z, 1]` vector: the same indices (truncating `min(v, dims - 1)` then
    /// `max(0)` equals the scalar clamps for every finite `v`, and the linear index fits `i32`
    /// because the volume does) and the same four scalar additions per point.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn run_dense_avx2(
        &mut self,
        rel: &Coords,
        size: f64,
        cap: usize,
        dims: [usize; 3],
    ) -> usize {
        use std::arch::x86_64::*;
        let inv = 1.0 / size;
        self.keys.clear();
        self.sums.clear();
        self.complete = None;
        self.dense.clear();
        self.dense.resize(dims[0] * dims[1] * dims[2], u32::MAX);
        let n = rel.len();
        assert!(rel.y.len() == n && rel.z.len() == n);
        let (xs, ys, zs) = (&rel.x[..n], &rel.y[..n], &rel.z[..n]);
        let vinv = _mm256_set1_pd(inv);
        let zero = _mm_setzero_si128();
        let top = dims.map(|d| _mm256_set1_pd((d - 1) as f64));
        let index = |v: __m256d, a: usize| {
            let t = _mm256_min_pd(_mm256_mul_pd(v, vinv), top[a]);
            _mm_max_epi32(_mm256_cvttpd_epi32(t), zero)
        };
        let (nx, ny) = (
            _mm_set1_epi32(dims[0] as i32),
            _mm_set1_epi32(dims[1] as i32),
        );
        let one = _mm256_set1_pd(1.0);
        let mut ids = [0i32; 4];
        let mut ixyz = [[0i32; 4]; 3];
        let chunks = n / 4;
        for c in 0..chunks {
            let i = 4 * c;
            // SAFETY: `i + 4 <= n` for each array.
            let (vx, vy, vz) = unsafe {
                (
                    _mm256_loadu_pd(xs.as_ptr().add(i)),
                    _mm256_loadu_pd(ys.as_ptr().add(i)),
                    _mm256_loadu_pd(zs.as_ptr().add(i)),
                )
            };
            let (ix, iy, iz) = (index(vx, 0), index(vy, 1), index(vz, 2));
            let id = _mm_add_epi32(
                ix,
                _mm_mullo_epi32(nx, _mm_add_epi32(iy, _mm_mullo_epi32(ny, iz))),
            );
            // SAFETY: each array holds four i32.
            unsafe { _mm_storeu_si128(ids.as_mut_ptr().cast(), id) };
            // [x, y, z, 1] of each of the four points (4x4 transpose).
            let xy_lo = _mm256_unpacklo_pd(vx, vy); // x0 y0 x2 y2
            let xy_hi = _mm256_unpackhi_pd(vx, vy); // x1 y1 x3 y3
            let z1_lo = _mm256_unpacklo_pd(vz, one); // z0 1 z2 1
            let z1_hi = _mm256_unpackhi_pd(vz, one); // z1 1 z3 1
            let pts = [
                _mm256_permute2f128_pd::<0x20>(xy_lo, z1_lo),
                _mm256_permute2f128_pd::<0x20>(xy_hi, z1_hi),
                _mm256_permute2f128_pd::<0x31>(xy_lo, z1_lo),
                _mm256_permute2f128_pd::<0x31>(xy_hi, z1_hi),
            ];
            let mut stored = false;
            for (l, p) in pts.into_iter().enumerate() {
                let slot = &mut self.dense[ids[l] as usize];
                if *slot == u32::MAX {
                    if self.keys.len() >= cap {
                        return cap + 1;
                    }
                    if !stored {
                        // SAFETY: each array holds four i32.
                        unsafe {
                            _mm_storeu_si128(ixyz[0].as_mut_ptr().cast(), ix);
                            _mm_storeu_si128(ixyz[1].as_mut_ptr().cast(), iy);
                            _mm_storeu_si128(ixyz[2].as_mut_ptr().cast(), iz);
                        }
                        stored = true;
                    }
                    *slot = self.keys.len() as u32;
                    self.keys.push(pack(
                        ixyz[0][l] as u64,
                        ixyz[1][l] as u64,
                        ixyz[2][l] as u64,
                    ));
                    self.sums.push([0.0; 4]);
                }
                let s = &mut self.sums[*slot as usize];
                // SAFETY: `s` is four f64.
                unsafe {
                    _mm256_storeu_pd(
                        s.as_mut_ptr(),
                        _mm256_add_pd(_mm256_loadu_pd(s.as_ptr()), p),
                    )
                };
            }
        }
        let index = |v: f64, a: usize| ((v * inv) as i64).max(0).min(dims[a] as i64 - 1) as usize;
        for i in 4 * chunks..n {
            let (x, y, z) = (xs[i], ys[i], zs[i]);
            let (ix, iy, iz) = (index(x, 0), index(y, 1), index(z, 2));
            let slot = &mut self.dense[ix + dims[0] * (iy + dims[1] * iz)];
            if *slot == u32::MAX {
                if self.keys.len() >= cap {
                    return cap + 1;
                }
                *slot = self.keys.len() as u32;
                self.keys.push(pack(ix as u64, iy as u64, iz as u64));
                self.sums.push([0.0; 4]);
            }
            let s = &mut self.sums[*slot as usize];
            s[0] += x;
            s[1] += y;
            s[2] += z;
            s[3] += 1.0;
        }
        self.complete = Some(size);
        self.keys.len()
    }

    /// Empties the pass; the table starts small (and grows) so that a pass costs memory in
    /// proportion to the voxels it finds.
    fn start(&mut self, n_points: usize, cap: usize) {
        self.table.reset(cap.min(n_points).min(4096));
        self.number_of_slot.clear();
        self.number_of_slot.resize(self.table.capacity(), 0);
        self.keys.clear();
        self.sums.clear();
        self.complete = None;
    }

    /// Voxel number of `key`, adding it if new; `None` once more than `cap` voxels are found.
    #[inline]
    fn number(&mut self, key: u64, cap: usize) -> Option<usize> {
        let (slot, new) = self.table.insert(key);
        if !new {
            return Some(self.number_of_slot[slot] as usize);
        }
        let number = self.keys.len();
        if number >= cap {
            return None;
        }
        self.number_of_slot[slot] = number as u32;
        self.keys.push(key);
        self.sums.push([0.0; 4]);
        if 2 * self.table.len() > self.table.capacity() {
            self.grow();
        }
        Some(number)
    }

    /// Doubles the table and re-inserts the keys in voxel-number order (deterministic).
    #[cold]
    fn grow(&mut self) {
        self.table.reset(2 * self.table.capacity());
        self.number_of_slot.clear();
        self.number_of_slot.resize(self.table.capacity(), 0);
        for (number, &key) in self.keys.iter().enumerate() {
            let (slot, _) = self.table.insert(key);
            self.number_of_slot[slot] = number as u32;
        }
    }

    /// The hash-table pass at level `isa` (supported by the CPU): AVX2 keys from level AVX2 up.
    #[cfg(test)]
    fn run_hashed(&mut self, rel: &Coords, size: f64, cap: usize, isa: Isa) -> usize {
        #[cfg(target_arch = "x86_64")]
        if isa >= Isa::Avx2 {
            // SAFETY: `isa` is supported, and level AVX2 means the CPU has AVX2.
            return unsafe { self.run_avx2(rel, size, cap) };
        }
        let _ = isa;
        self.run_portable(rel, size, cap)
    }

    /// [`Self::run`] for any target.
    fn run_portable(&mut self, rel: &Coords, size: f64, cap: usize) -> usize {
        let inv = 1.0 / size;
        self.start(rel.len(), cap);
        let mut last = u64::MAX;
        let mut current = usize::MAX;
        let mut acc = [0.0f64; 4];
        for ((&x, &y), &z) in rel.x.iter().zip(&rel.y).zip(&rel.z) {
            let key = GridFrame::key(&[x, y, z], inv);
            if key != last {
                if current != usize::MAX {
                    self.sums[current] = acc;
                }
                last = key;
                let Some(number) = self.number(key, cap) else {
                    return cap + 1;
                };
                current = number;
                acc = self.sums[current];
            }
            acc[0] += x;
            acc[1] += y;
            acc[2] += z;
            acc[3] += 1.0;
        }
        if current != usize::MAX {
            self.sums[current] = acc;
        }
        self.complete = Some(size);
        self.keys.len()
    }

    /// [`Self::run`] with the keys of four points computed at once (AVX2). The keys equal
    /// [`GridFrame::key`] for every input: clamping to `KEY_MAX` in f64 first (NaN passes through
    /// `min(KEY_MAX, v)` and truncates to `i32::MIN`) and then to 0 in i32 gives the same indices
    /// as the saturating scalar conversion followed by `max(0)` and `min(KEY_MAX)`. The sums are
    /// the portable ones (same scalar additions in the same order).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn run_avx2(&mut self, rel: &Coords, size: f64, cap: usize) -> usize {
        use std::arch::x86_64::*;
        let inv = 1.0 / size;
        self.start(rel.len(), cap);
        let n = rel.len();
        assert!(rel.y.len() == n && rel.z.len() == n);
        let (xs, ys, zs) = (&rel.x[..n], &rel.y[..n], &rel.z[..n]);
        let (px, py, pz) = (xs.as_ptr(), ys.as_ptr(), zs.as_ptr());
        let vinv = _mm256_set1_pd(inv);
        let vmax = _mm256_set1_pd(KEY_MAX as f64);
        let zero = _mm_setzero_si128();
        let index = |p: *const f64| {
            // SAFETY: the caller passes `p + 4 <= end` of a coordinate array.
            let v = _mm256_mul_pd(unsafe { _mm256_loadu_pd(p) }, vinv);
            let i = _mm_max_epi32(_mm256_cvttpd_epi32(_mm256_min_pd(vmax, v)), zero);
            _mm256_cvtepi32_epi64(i)
        };
        let mut keys = [0u64; 4];
        let mut last = u64::MAX;
        let mut current = usize::MAX;
        let mut acc = [0.0f64; 4];
        let chunks = n / 4;
        for c in 0..chunks {
            let i = 4 * c;
            // SAFETY: `i + 4 <= n` for each array.
            let (ix, iy, iz) = unsafe { (index(px.add(i)), index(py.add(i)), index(pz.add(i))) };
            let k = _mm256_or_si256(
                _mm256_or_si256(
                    _mm256_slli_epi64::<{ 2 * KEY_BITS as i32 }>(ix),
                    _mm256_slli_epi64::<{ KEY_BITS as i32 }>(iy),
                ),
                iz,
            );
            let same = _mm256_movemask_pd(_mm256_castsi256_pd(_mm256_cmpeq_epi64(
                k,
                _mm256_set1_epi64x(last as i64),
            )));
            if same == 0b1111 {
                // The common case: all four in the current voxel. The same scalar additions
                // in the same order as one point at a time; `n` counts exactly in f64.
                for l in i..i + 4 {
                    acc[0] += xs[l];
                    acc[1] += ys[l];
                    acc[2] += zs[l];
                }
                acc[3] += 4.0;
                continue;
            }
            // SAFETY: `keys` holds four u64.
            unsafe { _mm256_storeu_si256(keys.as_mut_ptr().cast(), k) };
            for (l, &key) in keys.iter().enumerate() {
                if key != last {
                    if current != usize::MAX {
                        self.sums[current] = acc;
                    }
                    last = key;
                    let Some(number) = self.number(key, cap) else {
                        return cap + 1;
                    };
                    current = number;
                    acc = self.sums[current];
                }
                acc[0] += xs[i + l];
                acc[1] += ys[i + l];
                acc[2] += zs[i + l];
                acc[3] += 1.0;
            }
        }
        for i in 4 * chunks..n {
            let key = GridFrame::key(&[xs[i], ys[i], zs[i]], inv);
            if key != last {
                if current != usize::MAX {
                    self.sums[current] = acc;
                }
                last = key;
                let Some(number) = self.number(key, cap) else {
                    return cap + 1;
                };
                current = number;
                acc = self.sums[current];
            }
            acc[0] += xs[i];
            acc[1] += ys[i];
            acc[2] += zs[i];
            acc[3] += 1.0;
        }
        if current != usize::MAX {
            self.sums[current] = acc;
        }
        self.complete = Some(size);
        self.keys.len()
    }

    /// Centroids (absolute) and keys of the voxels of the last complete pass, sorted by key.
    fn centroids(&self, frame: &GridFrame) -> (Vec<Point3<f64>>, Vec<u64>) {
        let mut order: Vec<(u64, u32)> = self
            .keys
            .iter()
            .enumerate()
            .map(|(number, &k)| (k, number as u32))
            .collect();
        order.sort_unstable_by_key(|&(k, _)| k);
        order
            .into_iter()
            .map(|(k, number)| {
                let s = self.sums[number as usize];
                let c = Point3::new(
                    frame.min[0] + s[0] / s[3],
                    frame.min[1] + s[1] / s[3],
                    frame.min[2] + s[2] / s[3],
                );
                (c, k)
            })
            .unzip()
    }
}

/// The seeds of step 1.
#[derive(Debug, Clone)]
pub(crate) struct Seeds {
    /// Centroid of the points of each occupied voxel, sorted by voxel key.
    pub centroids: Vec<Point3<f64>>,
    /// Packed voxel key of each seed (ascending).
    pub keys: Vec<u64>,
    /// The voxel size chosen.
    pub voxel_size: f64,
    /// Count passes made by the search.
    pub iterations: usize,
    /// Whether the count landed inside the tolerance window.
    pub in_window: bool,
}

/// Outcome of the voxel size search when even the finest grid has too few voxels.
#[derive(Debug, Clone, Copy)]
pub(crate) struct NotEnoughVoxels {
    /// Most occupied voxels seen.
    pub max_seeds: usize,
    /// At which size.
    pub voxel_size: f64,
}

/// Searches the voxel size so that the occupied-voxel count lands in `[lo, hi]`, then returns the
/// voxel centroids.
///
/// If the window cannot be hit (the count jumps over it, or the cloud has too few distinct
/// voxels), the evaluated size whose count is closest to `target` among counts `>= at_least` is
/// taken; if no count reaches `at_least`, [`NotEnoughVoxels`]. `known` are the first sizes to
/// evaluate, each with its exact count when the caller already has it (the bucket grid's occupied
/// cells at its cell size and at twice that, same anchor), which then costs no pass. The passes
/// run the kernels of level `isa` (capped at what the CPU runs); every level gives the same
/// seeds, bit for bit.
#[allow(clippy::too_many_arguments)]
pub(crate) fn downsample(
    pass: &mut VoxelPass,
    rel: &Coords,
    frame: &GridFrame,
    target: f64,
    tolerance: f64,
    at_least: usize,
    max_iterations: usize,
    known: &[(f64, Option<usize>)],
    isa: Isa,
) -> Result<Seeds, NotEnoughVoxels> {
    let isa = isa.min(ndt_cpu::detected());
    // The pass may hold the sums or ids of an earlier cloud: never reuse them.
    pass.complete = None;
    pass.counted = None;
    let lo = (target * (1.0 - tolerance)).ceil().max(1.0) as usize;
    let hi = ((target * (1.0 + tolerance)).floor() as usize).max(lo);
    let cap = 4 * hi;
    let s_min = frame.min_voxel_size();
    let s_max = (frame.max_extent() * 2.0).max(s_min * 2.0);
    // Initial guess: a surface of the two largest extents covered by `target` square voxels.
    let mut e = frame.extent;
    e.sort_by(|a, b| b.total_cmp(a));
    let area = (e[0] * e[1]).max(e[0] * e[0] * 1e-6);
    let mut s = (area / target).sqrt().clamp(s_min, s_max);

    // (size, count) with count > hi (too fine) and count < lo (too coarse).
    let mut fine: Option<(f64, usize)> = None;
    let mut coarse: Option<(f64, usize)> = None;
    let mut seen: Vec<(f64, usize)> = Vec::new();
    let mut chosen = None;
    let mut iterations = 0;
    // Sizes to evaluate first, popped from the end.
    let mut pending: Vec<(f64, Option<usize>)> = known
        .iter()
        .rev()
        .filter(|&&(ks, _)| ks.is_finite() && ks >= s_min && ks <= s_max)
        .copied()
        .collect();
    let mut last_slope = 2.0;
    while iterations < max_iterations {
        let c = match pending.pop() {
            // A known count is reported like a capped pass would report it.
            Some((ks, Some(kc))) => {
                s = ks;
                kc.min(cap + 1)
            }
            Some((ks, None)) => {
                s = ks;
                iterations += 1;
                pass.count(rel, &frame.extent, s, cap, isa)
            }
            None => {
                iterations += 1;
                pass.count(rel, &frame.extent, s, cap, isa)
            }
        };
        // Local exponent of count ~ size^-slope from the previous evaluation (uncapped only).
        if let Some(&(ps, pc)) = seen.last()
            && pc <= cap
            && c <= cap
            && (s / ps).ln().abs() > 1e-6
        {
            let slope = -((c.max(1) as f64).ln() - (pc.max(1) as f64).ln()) / (s / ps).ln();
            if slope.is_finite() {
                last_slope = slope.clamp(0.5, 3.0);
            }
        }
        seen.push((s, c));
        if (lo..=hi).contains(&c) {
            chosen = Some(s);
            break;
        }
        if c > hi {
            if fine.is_none_or(|(fs, _)| s > fs) {
                fine = Some((s, c));
            }
        } else if coarse.is_none_or(|(cs, _)| s < cs) {
            coarse = Some((s, c));
        }
        let next = match (fine, coarse) {
            (Some((fs, fc)), Some((cs, cc))) => {
                if cs / fs < 1.0 + 1e-12 {
                    break;
                }
                let (lf, lc) = (fs.ln(), cs.ln());
                let (nf, nc) = ((fc as f64).ln(), (cc.max(1) as f64).ln());
                let t = if nf > nc {
                    (nf - target.ln()) / (nf - nc)
                } else {
                    0.5
                };
                (lf + t.clamp(0.02, 0.98) * (lc - lf)).exp()
            }
            _ => {
                // One-sided: count ~ size^-slope (2 for surfaces until measured); a capped count
                // is a lower bound, so step at least by 2x.
                let ratio = (c.max(1) as f64 / target).powf(1.0 / last_slope);
                let ratio = if c > cap { ratio.max(2.0) } else { ratio };
                (s * ratio).clamp(s_min, s_max)
            }
        };
        if next == s && pending.is_empty() {
            break;
        }
        s = next;
    }
    let voxel_size = match chosen {
        Some(s) => s,
        None => {
            let exact = seen.iter().filter(|&&(_, c)| c >= at_least && c <= cap);
            let best = exact
                .min_by(|a, b| {
                    let da = (a.1 as f64 - target).abs();
                    let db = (b.1 as f64 - target).abs();
                    da.total_cmp(&db).then(b.0.total_cmp(&a.0))
                })
                .copied()
                .or_else(|| {
                    // Only capped (too fine) counts reach `at_least`: the coarsest of them.
                    seen.iter()
                        .filter(|&&(_, c)| c > cap)
                        .max_by(|a, b| a.0.total_cmp(&b.0))
                        .copied()
                });
            match best {
                Some((s, _)) => s,
                None => {
                    let (voxel_size, max_seeds) = seen
                        .iter()
                        .copied()
                        .max_by(|a, b| a.1.cmp(&b.1).then(b.0.total_cmp(&a.0)))
                        .unwrap_or((s, 0));
                    return Err(NotEnoughVoxels {
                        max_seeds,
                        voxel_size,
                    });
                }
            }
        }
    };
    pass.finish(rel, &frame.extent, voxel_size, isa);
    let (centroids, keys) = pass.centroids(frame);
    Ok(Seeds {
        centroids,
        keys,
        voxel_size,
        iterations,
        in_window: chosen.is_some(),
    })
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;

    /// Every level this CPU runs (a cross-level test compares them all), printed once per test.
    fn levels(test: &str) -> Vec<Isa> {
        let levels = ndt_cpu::runnable();
        let names: Vec<&str> = levels.iter().map(|i| i.name()).collect();
        eprintln!("{test}: levels {names:?} ({})", ndt_cpu::describe());
        levels
    }

    #[test]
    fn voxel_pass_is_the_same_at_every_level() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        // Mostly a spatially coherent walk (repeated keys), some wild values (negative, beyond
        // KEY_MAX voxels) that exercise the clamps; lengths not a multiple of four.
        let mut rel = Coords::default();
        let mut p = [5.0f64; 3];
        for i in 0..10_003 {
            for v in &mut p {
                *v = (*v + rng.random_range(-0.05..0.05)).abs();
            }
            let q = if i % 97 == 0 {
                [rng.random_range(-1e3..1e7), -0.3, 3e9]
            } else {
                p
            };
            rel.x.push(q[0]);
            rel.y.push(q[1]);
            rel.z.push(q[2]);
        }
        let frame = GridFrame {
            min: [0.0; 3],
            extent: [1.0; 3],
        };
        let (mut a, mut b) = (VoxelPass::default(), VoxelPass::default());
        for isa in levels("voxel_pass_is_the_same_at_every_level") {
            for size in [0.01, 0.05, 0.2, 1.0] {
                for cap in [50, 100_000] {
                    let n = rel.len() - (cap % 3);
                    let part = Coords {
                        x: rel.x[..n].to_vec(),
                        y: rel.y[..n].to_vec(),
                        z: rel.z[..n].to_vec(),
                    };
                    let count = a.run_hashed(&part, size, cap, isa);
                    assert_eq!(
                        count,
                        b.run_portable(&part, size, cap),
                        "{isa}: size {size} cap {cap}"
                    );
                    assert_eq!(a.complete, b.complete);
                    if a.complete.is_some() {
                        let bits = |(c, k): (Vec<Point3<f64>>, Vec<u64>)| {
                            let mut v = k;
                            v.extend(c.iter().flat_map(|p| p.iter().map(|x| x.to_bits())));
                            v
                        };
                        assert_eq!(bits(a.centroids(&frame)), bits(b.centroids(&frame)));
                    }
                }
            }
        }
        assert!(b.run_portable(&rel, 0.01, 100_000) > 1000);
    }

    #[test]
    fn a_reused_pass_never_serves_an_earlier_clouds_seeds() {
        // Cloud a: its own pass at 0.4 lands in the window. Cloud b: its known count at 0.4 is
        // in the window, so no search pass runs; its seeds must still be its own.
        let cloud = |dx: f64| {
            let mut rel = Coords::default();
            for i in 0..150 {
                for (x, y) in [(0.05, 0.1), (0.1, 0.25)] {
                    rel.x.push(i as f64 + x + dx);
                    rel.y.push(y);
                    rel.z.push(0.1);
                }
            }
            rel
        };
        let (a, b) = (cloud(0.0), cloud(0.05));
        let frame = GridFrame {
            min: [0.0; 3],
            extent: [150.0, 0.3, 0.2],
        };
        let mut pass = VoxelPass::default();
        let isa = ndt_cpu::isa();
        let sa = downsample(
            &mut pass,
            &a,
            &frame,
            150.0,
            0.05,
            100,
            10,
            &[(0.4, None)],
            isa,
        )
        .expect("enough voxels");
        let sb = downsample(
            &mut pass,
            &b,
            &frame,
            150.0,
            0.05,
            100,
            10,
            &[(0.4, Some(150))],
            isa,
        )
        .expect("enough voxels");
        let fresh = downsample(
            &mut VoxelPass::default(),
            &b,
            &frame,
            150.0,
            0.05,
            100,
            10,
            &[(0.4, Some(150))],
            isa,
        )
        .expect("enough voxels");
        assert_eq!((sa.voxel_size, sb.voxel_size), (0.4, 0.4));
        assert_ne!(sa.centroids, sb.centroids);
        assert_eq!(sb.centroids, fresh.centroids);
        assert!(
            (sb.centroids[0].x - 0.125).abs() < 1e-12,
            "{:?}",
            sb.centroids[0]
        );
    }

    #[test]
    fn dense_pass_equals_hashed_pass() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut rel = Coords::default();
        let mut p = [1.0f64; 3];
        for _ in 0..30_001 {
            for v in &mut p {
                *v = (*v + rng.random_range(-0.05..0.05)).clamp(0.0, 4.0);
            }
            rel.x.push(p[0]);
            rel.y.push(p[1]);
            rel.z.push(p[2]);
        }
        // The exact bounding box, as the sampler's frame gives it.
        let extent = [0, 1, 2].map(|a| {
            let v = [&rel.x, &rel.y, &rel.z][a];
            v.iter().copied().fold(0.0, f64::max)
        });
        let frame = GridFrame {
            min: [0.0; 3],
            extent,
        };
        let (mut dense, mut hashed) = (VoxelPass::default(), VoxelPass::default());
        let levels = levels("dense_pass_equals_hashed_pass");
        for size in [0.013, 0.05, 0.2, 0.7] {
            for cap in [100, 1_000_000] {
                let dims = extent.map(|e| ((e / size).floor() + 1.0) as usize);
                let count = dense.run_dense(&rel, size, cap, dims);
                for &isa in &levels {
                    // The dense pass of this level (whatever the volume).
                    let mut simd = VoxelPass::default();
                    #[cfg(target_arch = "x86_64")]
                    let simd_count = if isa >= Isa::Avx2 {
                        // SAFETY: `isa` is runnable, and level AVX2 means the CPU has AVX2.
                        unsafe { simd.run_dense_avx2(&rel, size, cap, dims) }
                    } else {
                        simd.run_dense(&rel, size, cap, dims)
                    };
                    #[cfg(not(target_arch = "x86_64"))]
                    let simd_count = simd.run_dense(&rel, size, cap, dims);
                    assert_eq!(count, simd_count, "{isa}");
                    assert_eq!((&simd.keys, simd.complete), (&dense.keys, dense.complete));
                    let bits = |v: &[[f64; 4]]| {
                        v.iter().flatten().map(|x| x.to_bits()).collect::<Vec<_>>()
                    };
                    assert_eq!(bits(&simd.sums), bits(&dense.sums), "{isa}");
                }
                for &isa in &levels {
                    assert_eq!(
                        count,
                        hashed.run_hashed(&rel, size, cap, isa),
                        "{isa}: size {size}"
                    );
                }
                assert_eq!(dense.complete, hashed.complete);
                if dense.complete.is_some() {
                    let (ca, ka) = dense.centroids(&frame);
                    let (cb, kb) = hashed.centroids(&frame);
                    assert_eq!(ka, kb);
                    assert!(ca.iter().zip(&cb).all(|(a, b)| {
                        a.coords
                            .iter()
                            .zip(b.coords.iter())
                            .all(|(x, y)| x.to_bits() == y.to_bits())
                    }));
                }
            }
        }
    }

    #[test]
    fn count_then_finish_equals_a_full_pass() {
        // A coherent walk (the sampler's sorted order) plus a uniform scatter.
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let mut rel = Coords::default();
        let mut p = [1.0f64; 3];
        for i in 0..20_003 {
            for v in &mut p {
                *v = (*v + rng.random_range(-0.05..0.05)).clamp(0.0, 4.0);
            }
            let q = if i % 3 == 0 {
                [0, 1, 2].map(|_| rng.random_range(0.0..4.0))
            } else {
                p
            };
            rel.x.push(q[0]);
            rel.y.push(q[1]);
            rel.z.push(q[2]);
        }
        let extent = [0, 1, 2].map(|a| {
            let v = [&rel.x, &rel.y, &rel.z][a];
            v.iter().copied().fold(0.0, f64::max)
        });
        let frame = GridFrame {
            min: [0.5, -1.0, 2.0],
            extent,
        };
        let bits = |(c, k): (Vec<Point3<f64>>, Vec<u64>)| {
            let mut v = k;
            v.extend(c.iter().flat_map(|p| p.iter().map(|x| x.to_bits())));
            v
        };
        for isa in levels("count_then_finish_equals_a_full_pass") {
            let mut dense_counts = 0;
            for size in [0.011, 0.05, 0.2, 0.7, 5.0] {
                for cap in [100, 1_000_000] {
                    let (mut a, mut b) = (VoxelPass::default(), VoxelPass::default());
                    let count = a.count(&rel, &extent, size, cap, isa);
                    assert_eq!(
                        count,
                        b.run(&rel, &extent, size, cap, Isa::Portable),
                        "{isa}: size {size} cap {cap}"
                    );
                    dense_counts += usize::from(a.counted.is_some());
                    a.finish(&rel, &extent, size, isa);
                    b.finish(&rel, &extent, size, Isa::Portable);
                    assert_eq!(a.complete, Some(size));
                    assert_eq!(
                        bits(a.centroids(&frame)),
                        bits(b.centroids(&frame)),
                        "{isa}"
                    );
                }
            }
            // The count-only passes are the AVX2 kernel's; the portable level runs full passes.
            if isa >= Isa::Avx2 {
                assert!(dense_counts >= 6, "{isa}: {dense_counts} count-only passes");
            } else {
                assert_eq!(dense_counts, 0, "{isa}: count-only passes");
            }
        }
    }

    #[test]
    fn pass_sums_equal_a_plain_grouping() {
        // The centroid of every voxel equals the mean of its points (plain BTreeMap grouping).
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut rel = Coords::default();
        for _ in 0..20_000 {
            rel.x.push(rng.random_range(0.0..10.0));
            rel.y.push(rng.random_range(0.0..10.0));
            rel.z.push(rng.random_range(0.0..1.0));
        }
        let frame = GridFrame {
            min: [1.0, 2.0, 3.0],
            extent: [10.0, 10.0, 1.0],
        };
        let mut pass = VoxelPass::default();
        let n = pass.run(&rel, &frame.extent, 0.3, rel.len(), ndt_cpu::isa());
        let (centroids, keys) = pass.centroids(&frame);
        let mut groups = std::collections::BTreeMap::<u64, (f64, f64, f64, f64)>::new();
        for i in 0..rel.len() {
            let g = groups
                .entry(GridFrame::key(&rel.get(i), 1.0 / 0.3))
                .or_default();
            g.0 += rel.x[i];
            g.1 += rel.y[i];
            g.2 += rel.z[i];
            g.3 += 1.0;
        }
        assert_eq!(n, groups.len());
        assert_eq!(keys, groups.keys().copied().collect::<Vec<_>>());
        for (c, g) in centroids.iter().zip(groups.values()) {
            assert_eq!(c.x, 1.0 + g.0 / g.3);
            assert_eq!(c.y, 2.0 + g.1 / g.3);
            assert_eq!(c.z, 3.0 + g.2 / g.3);
        }
    }
}
