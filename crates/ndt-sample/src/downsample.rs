//! Step 1 of G: voxel-grid downsampling to about `k * c` seeds, by searching the voxel size.
//!
//! Voxel keys are integers relative to the cloud's bounding-box minimum, packed in a `u64`
//! (21 bits per axis), and counted in a small open-addressing table. A count pass stops as soon as
//! it exceeds a cap (a few times the target), so a too-fine voxel size costs no more memory or
//! time than a good one; each pass is `O(points)` with no sort. The search is a safeguarded secant
//! in `(ln size, ln count)` (the count of a surface-like cloud falls roughly like `size^-2`; the
//! local exponent is re-estimated from the last two evaluations). The bucket grid of step 2 gives
//! an exact count at its cell size for free, so the search typically needs 2-3 passes.

use nalgebra::Point3;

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
    #[inline]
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
    /// Coordinates of `points` relative to `min`.
    pub(crate) fn relative(&self, points: &[Point3<f64>]) -> Coords {
        Coords {
            x: points.iter().map(|p| p.x - self.min[0]).collect(),
            y: points.iter().map(|p| p.y - self.min[1]).collect(),
            z: points.iter().map(|p| p.z - self.min[2]).collect(),
        }
    }

    pub(crate) fn of(points: &[Point3<f64>]) -> Self {
        let mut min = [f64::INFINITY; 3];
        let mut max = [f64::NEG_INFINITY; 3];
        for p in points {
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

impl KeyTable {
    /// A table that holds `n` keys at load factor <= 1/2.
    pub(crate) fn for_keys(n: usize) -> Self {
        let cap = (2 * n.max(8)).next_power_of_two();
        Self {
            keys: vec![EMPTY; cap],
            shift: 64 - cap.trailing_zeros(),
            mask: cap - 1,
            len: 0,
        }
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

    /// Key stored in `slot` (or `u64::MAX` if empty).
    pub(crate) fn key_at(&self, slot: usize) -> u64 {
        self.keys[slot]
    }
}

/// Occupied voxels at `size`, or `cap + 1` as soon as more than `cap` are found. Points in a
/// spatially coherent order (as the bucket grid leaves them) mostly repeat the previous key, which
/// skips the table.
fn count_voxels(rel: &Coords, size: f64, cap: usize) -> usize {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU reports AVX2.
        return unsafe { count_voxels_avx2(rel, size, cap) };
    }
    count_voxels_portable(rel, size, cap)
}

/// [`count_voxels`] for any target.
fn count_voxels_portable(rel: &Coords, size: f64, cap: usize) -> usize {
    let inv = 1.0 / size;
    let mut table = KeyTable::for_keys(cap + 1);
    let mut last = u64::MAX;
    for ((&x, &y), &z) in rel.x.iter().zip(&rel.y).zip(&rel.z) {
        let key = GridFrame::key(&[x, y, z], inv);
        if key == last {
            continue;
        }
        last = key;
        let (_, new) = table.insert(key);
        if new && table.len() > cap {
            return cap + 1;
        }
    }
    table.len()
}

/// [`count_voxels`] with the keys of four points computed at once (AVX2). The keys equal
/// [`GridFrame::key`] for every input: clamping to `KEY_MAX` in f64 first (NaN passes through
/// `min(KEY_MAX, v)` and truncates to `i32::MIN`) and then to 0 in i32 gives the same indices as
/// the saturating scalar conversion followed by `max(0)` and `min(KEY_MAX)`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn count_voxels_avx2(rel: &Coords, size: f64, cap: usize) -> usize {
    use std::arch::x86_64::*;
    let inv = 1.0 / size;
    let mut table = KeyTable::for_keys(cap + 1);
    let mut last = u64::MAX;
    let n = rel.len();
    assert!(rel.y.len() == n && rel.z.len() == n);
    let (px, py, pz) = (rel.x.as_ptr(), rel.y.as_ptr(), rel.z.as_ptr());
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
        // SAFETY: `keys` holds four u64.
        unsafe { _mm256_storeu_si256(keys.as_mut_ptr().cast(), k) };
        for &key in &keys {
            if key == last {
                continue;
            }
            last = key;
            let (_, new) = table.insert(key);
            if new && table.len() > cap {
                return cap + 1;
            }
        }
    }
    for i in 4 * chunks..n {
        let key = GridFrame::key(&rel.get(i), inv);
        if key == last {
            continue;
        }
        last = key;
        let (_, new) = table.insert(key);
        if new && table.len() > cap {
            return cap + 1;
        }
    }
    table.len()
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
/// taken; if no count reaches `at_least`, [`NotEnoughVoxels`]. `first` is the first size to try,
/// with its exact count when the caller already has it (the bucket grid's occupied cells, same
/// anchor), which then costs no pass.
pub(crate) fn downsample(
    rel: &Coords,
    frame: &GridFrame,
    target: f64,
    tolerance: f64,
    at_least: usize,
    max_iterations: usize,
    first: Option<(f64, Option<usize>)>,
) -> Result<Seeds, NotEnoughVoxels> {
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
    let mut pending = None;
    if let Some((fs, fc)) = first.filter(|&(fs, _)| fs.is_finite() && fs >= s_min && fs <= s_max) {
        s = fs;
        // A known count is reported like a capped pass would report it.
        pending = fc.map(|c| (fs, c.min(cap + 1)));
    }
    let mut last_slope = 2.0;
    while iterations < max_iterations {
        let c = match pending.take() {
            Some((ks, kc)) => {
                s = ks;
                kc
            }
            None => {
                iterations += 1;
                count_voxels(rel, s, cap)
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
        if next == s {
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
    let known = seen
        .iter()
        .find(|&&(s, c)| s == voxel_size && c <= cap)
        .map(|&(_, c)| c);
    let n = known.unwrap_or_else(|| count_voxels(rel, voxel_size, rel.len()));
    let (centroids, keys) = voxel_centroids(rel, frame, voxel_size, n);
    Ok(Seeds {
        centroids,
        keys,
        voxel_size,
        iterations,
        in_window: chosen.is_some(),
    })
}

/// Centroids of the `n` occupied voxels at `size`, sorted by packed key.
fn voxel_centroids(
    rel: &Coords,
    frame: &GridFrame,
    size: f64,
    n: usize,
) -> (Vec<Point3<f64>>, Vec<u64>) {
    let inv = 1.0 / size;
    let mut table = KeyTable::for_keys(n);
    // Sums relative to the bounding-box minimum keep the centroid accurate far from the origin.
    let mut sums = vec![[0.0f64; 4]; table.capacity()];
    for i in 0..rel.len() {
        let p = rel.get(i);
        let (slot, _) = table.insert(GridFrame::key(&p, inv));
        let s = &mut sums[slot];
        s[0] += p[0];
        s[1] += p[1];
        s[2] += p[2];
        s[3] += 1.0;
    }
    let mut out: Vec<(u64, Point3<f64>)> = (0..table.capacity())
        .filter(|&slot| table.key_at(slot) != EMPTY)
        .map(|slot| {
            let s = sums[slot];
            let c = Point3::new(
                frame.min[0] + s[0] / s[3],
                frame.min[1] + s[1] / s[3],
                frame.min[2] + s[2] / s[3],
            );
            (table.key_at(slot), c)
        })
        .collect();
    out.sort_unstable_by_key(|&(k, _)| k);
    out.into_iter().map(|(k, c)| (c, k)).unzip()
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;

    #[test]
    fn avx2_voxel_count_equals_portable() {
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
        for size in [0.01, 0.05, 0.2, 1.0] {
            for cap in [50, 100_000] {
                let n = rel.len() - (cap % 3);
                let part = Coords {
                    x: rel.x[..n].to_vec(),
                    y: rel.y[..n].to_vec(),
                    z: rel.z[..n].to_vec(),
                };
                assert_eq!(
                    count_voxels(&part, size, cap),
                    count_voxels_portable(&part, size, cap),
                    "size {size} cap {cap}"
                );
            }
        }
        assert!(count_voxels_portable(&rel, 0.01, 100_000) > 1000);
    }
}
