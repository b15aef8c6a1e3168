//! Step 3 of G: greedy removal of the most redundant cells (lowest symmetric KL) until `k` remain.
//!
//! Candidate pairs: cells whose seeds lie in the same 3x3x3 block of voxels of step 1 (the voxel
//! grid makes this a bounded, local neighbourhood of at most 26 cells). The greedy repeatedly
//! takes the alive pair of lowest key and removes one of its cells. A pair's key never changes
//! and a dead cell never returns, so that is a single scan of the pairs in key order that skips
//! every pair with a dead cell: the first alive pair in key order is always the global minimum.
//! The pairs are put in order a batch at a time (the smallest `b` by selection, then sorted;
//! `b` doubles while cells remain to remove), so only the prefix the scan reaches is sorted.
//! Cost `O(E)` for the selections plus `O(m log m)` for the `m` pairs scanned.
//!
//! Removal rule: of the pair, the cell with fewer points goes; on equal counts the one with the
//! larger index (later in voxel-key order). Pair order: `(kl, lower index, higher index)`, one
//! `u128` key per pair (pairs are distinct, so keys are), so ties are broken the same way on
//! every run.
//!
//! If every remaining pair is exhausted before `k` is reached (isolated cells), the candidate set
//! is rebuilt from the `FALLBACK_NEIGHBOURS` nearest alive cells by mean (kiddo) and the greedy
//! continues.

use kiddo::SquaredEuclidean;
use kiddo::immutable::float::kdtree::ImmutableKdTree;
use ndt_core::{GaussianCell, symmetric_kl};

use crate::downsample::{KEY_MAX, KeyTable, pack, unpack};

/// Nearest cells used as candidates when the voxel neighbourhood runs dry.
const FALLBACK_NEIGHBOURS: usize = 8;

/// Buffers of step 3, reused across calls.
#[derive(Default)]
pub(crate) struct PruneScratch {
    dense: Vec<u32>,
    edges: Vec<PairKey>,
    alive: Vec<bool>,
}

/// A candidate pair as one key, ordered like `(kl, lower index, higher index)`:
/// `kl bits << 64 | lower << 32 | higher` (kl >= 0, so its bits order like the value).
type PairKey = u128;

/// The key of the pair `{a, b}` with symmetric KL `kl`.
#[inline]
fn pair_key(kl: f64, a: u32, b: u32) -> PairKey {
    (u128::from(kl.to_bits()) << 64) | (u128::from(a.min(b)) << 32) | u128::from(a.max(b))
}

/// The two cells `(lower, higher)` of a pair key.
#[inline]
fn pair_cells(key: PairKey) -> (usize, usize) {
    ((key >> 32) as u32 as usize, key as u32 as usize)
}

/// Cell index by voxel: a dense array over the keys' bounding box when it is small, else a hash.
enum VoxelIndex {
    Dense {
        min: [u64; 3],
        dims: [u64; 3],
        index: Vec<u32>,
    },
    Hashed {
        table: KeyTable,
        index_of_slot: Vec<u32>,
    },
}

impl VoxelIndex {
    /// The index of `keys`; the dense form takes its array from `buf` (see [`Self::into_buffer`]).
    fn new(keys: &[u64], mut buf: Vec<u32>) -> Self {
        let mut min = [u64::MAX; 3];
        let mut max = [0u64; 3];
        for &k in keys {
            let v = unpack(k);
            for a in 0..3 {
                min[a] = min[a].min(v[a]);
                max[a] = max[a].max(v[a]);
            }
        }
        let dims = [
            max[0] - min[0] + 1,
            max[1] - min[1] + 1,
            max[2] - min[2] + 1,
        ];
        let volume = dims[0]
            .checked_mul(dims[1])
            .and_then(|v| v.checked_mul(dims[2]));
        if keys.is_empty() || volume.is_none_or(|v| v > 16 * keys.len() as u64 + (1 << 16)) {
            let mut table = KeyTable::for_keys(keys.len());
            let mut index_of_slot = vec![u32::MAX; table.capacity()];
            for (i, &k) in keys.iter().enumerate() {
                let (slot, _) = table.insert(k);
                index_of_slot[slot] = i as u32;
            }
            return VoxelIndex::Hashed {
                table,
                index_of_slot,
            };
        }
        buf.clear();
        buf.resize(volume.unwrap_or(0) as usize, u32::MAX);
        let mut index = buf;
        for (i, &k) in keys.iter().enumerate() {
            let v = unpack(k);
            let id = (v[0] - min[0]) + dims[0] * ((v[1] - min[1]) + dims[1] * (v[2] - min[2]));
            index[id as usize] = i as u32;
        }
        VoxelIndex::Dense { min, dims, index }
    }

    /// The dense array back, for reuse.
    fn into_buffer(self) -> Vec<u32> {
        match self {
            VoxelIndex::Dense { index, .. } => index,
            VoxelIndex::Hashed { .. } => Vec::new(),
        }
    }

    #[inline]
    fn get(&self, v: [u64; 3]) -> Option<u32> {
        match self {
            VoxelIndex::Dense { min, dims, index } => {
                let mut r = [0u64; 3];
                for a in 0..3 {
                    r[a] = v[a].checked_sub(min[a]).filter(|&x| x < dims[a])?;
                }
                let i = index[(r[0] + dims[0] * (r[1] + dims[1] * r[2])) as usize];
                (i != u32::MAX).then_some(i)
            }
            VoxelIndex::Hashed {
                table,
                index_of_slot,
            } => {
                if v.iter().any(|&c| c > KEY_MAX) {
                    return None;
                }
                table
                    .find(pack(v[0], v[1], v[2]))
                    .map(|slot| index_of_slot[slot])
            }
        }
    }
}

/// The 13 offsets of the 3x3x3 neighbourhood that come after the centre in key order.
const FORWARD: [[i64; 3]; 13] = [
    [0, 0, 1],
    [0, 1, -1],
    [0, 1, 0],
    [0, 1, 1],
    [1, -1, -1],
    [1, -1, 0],
    [1, -1, 1],
    [1, 0, -1],
    [1, 0, 0],
    [1, 0, 1],
    [1, 1, -1],
    [1, 1, 0],
    [1, 1, 1],
];

/// Edges between cells in neighbouring voxels (each unordered pair once, `i < j`) into `edges`.
fn voxel_edges(
    keys: &[u64],
    gauss: &[GaussianCell],
    edges: &mut Vec<PairKey>,
    dense: &mut Vec<u32>,
) {
    let index = VoxelIndex::new(keys, std::mem::take(dense));
    edges.clear();
    if let VoxelIndex::Dense {
        min,
        dims,
        index: ids,
    } = &index
    {
        // Linear offsets of the forward neighbours; bounds are checked only on the box faces.
        let offset = |d: [i64; 3]| d[0] + dims[0] as i64 * (d[1] + dims[1] as i64 * d[2]);
        let offsets = FORWARD.map(offset);
        for (i, &k) in keys.iter().enumerate() {
            let v = unpack(k);
            let r = [v[0] - min[0], v[1] - min[1], v[2] - min[2]];
            let id = offset([r[0] as i64, r[1] as i64, r[2] as i64]);
            let interior = (0..3).all(|a| r[a] >= 1 && r[a] + 2 <= dims[a]);
            // The occupied neighbours first, compacted without a branch per neighbour (about
            // half of them are empty, in no pattern a predictor learns), then their KL.
            let mut partners = [0u32; FORWARD.len()];
            let mut found = 0;
            for (d, off) in FORWARD.iter().zip(offsets) {
                if !interior
                    && (0..3).any(|a| {
                        let c = r[a] as i64 + d[a];
                        c < 0 || c >= dims[a] as i64
                    })
                {
                    continue;
                }
                let j = ids[(id + off) as usize];
                partners[found] = j;
                found += usize::from(j != u32::MAX);
            }
            for &j in &partners[..found] {
                let kl = symmetric_kl(&gauss[i], &gauss[j as usize]);
                edges.push(pair_key(kl, i as u32, j));
            }
        }
        *dense = index.into_buffer();
        return;
    }
    for (i, &k) in keys.iter().enumerate() {
        let v = unpack(k);
        for d in FORWARD {
            let (Some(x), Some(y), Some(z)) = (
                v[0].checked_add_signed(d[0]),
                v[1].checked_add_signed(d[1]),
                v[2].checked_add_signed(d[2]),
            ) else {
                continue;
            };
            if let Some(j) = index.get([x, y, z]) {
                let kl = symmetric_kl(&gauss[i], &gauss[j as usize]);
                edges.push(pair_key(kl, i as u32, j));
            }
        }
    }
    *dense = index.into_buffer();
}

/// Edges to the nearest alive cells by mean.
fn nearest_edges(alive: &[bool], gauss: &[GaussianCell], edges: &mut Vec<PairKey>) {
    let ids: Vec<u32> = (0..gauss.len() as u32)
        .filter(|&i| alive[i as usize])
        .collect();
    let coords: Vec<[f64; 3]> = ids
        .iter()
        .map(|&i| {
            let m = gauss[i as usize].mean;
            [m.x, m.y, m.z]
        })
        .collect();
    let tree: ImmutableKdTree<f64, u32, 3, 32> = ImmutableKdTree::new_from_slice(&coords);
    let k =
        std::num::NonZero::new(FALLBACK_NEIGHBOURS + 1).unwrap_or(std::num::NonZero::<usize>::MIN);
    edges.clear();
    for (a, &i) in ids.iter().enumerate() {
        for nn in tree.nearest_n::<SquaredEuclidean>(&coords[a], k) {
            let j = ids[nn.item as usize];
            if j > i {
                edges.push(pair_key(
                    symmetric_kl(&gauss[i as usize], &gauss[j as usize]),
                    i,
                    j,
                ));
            }
        }
    }
    // A pair found from both of its cells has the same KL, hence the same key.
    edges.sort_unstable();
    edges.dedup();
}

/// Pairs sorted by the first batch of [`greedy`] beyond `2 (alive - keep)`, twice the pairs that
/// would do if every scanned pair removed a cell (on the bench submaps, 966 removals among 15.7k
/// pairs, the first batch is enough; later batches double).
const FIRST_BATCH_EXTRA: usize = 64;

/// Greedy pruning on one candidate set (`edges`, distinct keys, any order; reordered): removes
/// the victim of each pair of two alive cells in key order; returns when `alive_count == keep`
/// or the pairs are exhausted.
fn greedy(
    edges: &mut [PairKey],
    n_points: &[u32],
    alive: &mut [bool],
    alive_count: &mut usize,
    keep: usize,
) {
    let mut rest = edges;
    let mut batch = 2 * alive_count.saturating_sub(keep) + FIRST_BATCH_EXTRA;
    while *alive_count > keep && !rest.is_empty() {
        let take = batch.min(rest.len());
        if take < rest.len() {
            // The `take` smallest keys first (keys are distinct, so exactly those), any order.
            rest.select_nth_unstable(take);
        }
        let (head, tail) = rest.split_at_mut(take);
        head.sort_unstable();
        for &key in head.iter() {
            let (a, b) = pair_cells(key);
            // The first pair of two alive cells in key order is the alive pair of lowest key.
            if !(alive[a] && alive[b]) {
                continue;
            }
            let victim = if n_points[a] < n_points[b] {
                a
            } else if n_points[b] < n_points[a] {
                b
            } else {
                a.max(b)
            };
            alive[victim] = false;
            *alive_count -= 1;
            if *alive_count == keep {
                return;
            }
        }
        rest = tail;
        batch = batch.saturating_mul(2);
    }
}

/// Indices (ascending) of the `keep` cells that survive pruning. `keys` are the packed voxel keys
/// of the cells' seeds, ascending.
pub(crate) fn prune(
    keys: &[u64],
    gauss: &[GaussianCell],
    n_points: &[u32],
    keep: usize,
    scratch: &mut PruneScratch,
) -> Vec<usize> {
    let n = gauss.len();
    let PruneScratch {
        dense,
        edges,
        alive,
    } = scratch;
    alive.clear();
    alive.resize(n, true);
    let mut alive_count = n;
    if n > keep {
        voxel_edges(keys, gauss, edges, dense);
        greedy(edges, n_points, alive, &mut alive_count, keep);
    }
    while alive_count > keep {
        nearest_edges(alive, gauss, edges);
        let before = alive_count;
        greedy(edges, n_points, alive, &mut alive_count, keep);
        if alive_count == before {
            break; // unreachable with keep >= 1: two alive cells always form a pair
        }
    }
    (0..n).filter(|&i| alive[i]).collect()
}

#[cfg(test)]
mod tests {
    use nalgebra::{Matrix3, Vector3};
    use ndt_core::{GaussianCell, NdtCell, Regularisation, symmetric_kl};

    use super::*;
    use crate::downsample::pack;

    /// The definition, with its own candidate pairs (every two cells whose voxels touch, by
    /// brute force): rescan every alive pair after each removal and remove the victim of the
    /// lowest `(kl, lower index, higher index)`.
    fn rescan_greedy(
        keys: &[u64],
        gauss: &[GaussianCell],
        n_points: &[u32],
        keep: usize,
    ) -> Vec<usize> {
        let mut edges = Vec::new();
        for i in 0..keys.len() {
            for j in i + 1..keys.len() {
                let (u, v) = (unpack(keys[i]), unpack(keys[j]));
                if (0..3).all(|a| u[a].abs_diff(v[a]) <= 1) {
                    edges.push((symmetric_kl(&gauss[i], &gauss[j]).to_bits(), i, j));
                }
            }
        }
        let mut alive = vec![true; gauss.len()];
        let mut count = gauss.len();
        while count > keep {
            let Some(&(_, a, b)) = edges.iter().filter(|e| alive[e.1] && alive[e.2]).min() else {
                break;
            };
            let victim = match n_points[a].cmp(&n_points[b]) {
                std::cmp::Ordering::Less => a,
                std::cmp::Ordering::Greater => b,
                std::cmp::Ordering::Equal => a.max(b),
            };
            alive[victim] = false;
            count -= 1;
        }
        (0..gauss.len()).filter(|&i| alive[i]).collect()
    }

    /// xorshift in [0, 1).
    fn uniform(state: &mut u64) -> f64 {
        *state ^= *state << 13;
        *state ^= *state >> 7;
        *state ^= *state << 17;
        (*state >> 11) as f64 / (1u64 << 53) as f64
    }

    /// A 12 x 12 x 2 block of voxels, ~70% occupied; random cells, or with `ties` one
    /// covariance for all and means on the voxel lattice (many pairs of exactly equal KL).
    fn block(seed: u64, ties: bool) -> (Vec<u64>, Vec<GaussianCell>, Vec<u32>) {
        let mut state = seed;
        let mut next = || uniform(&mut state);
        let mut keys = Vec::new();
        let mut gauss = Vec::new();
        let mut n_points = Vec::new();
        for x in 0..12u64 {
            for y in 0..12u64 {
                for z in 0..2u64 {
                    if next() < 0.3 {
                        continue;
                    }
                    keys.push(pack(x, y, z));
                    let a = Matrix3::new(
                        next(),
                        next(),
                        next(),
                        0.0,
                        next(),
                        next(),
                        0.0,
                        0.0,
                        next(),
                    );
                    let (x, y, z) = (x as f64, y as f64, z as f64);
                    let cell = if ties {
                        NdtCell {
                            mean: Vector3::new(x, y, z),
                            cov: Matrix3::new(0.3, 0.1, 0.0, 0.1, 0.2, 0.0, 0.0, 0.0, 0.1),
                            n_points: 5 + (next() * 2.0) as u32,
                        }
                    } else {
                        NdtCell {
                            mean: Vector3::new(x + next(), y + next(), z + next()),
                            cov: a * a.transpose() * 0.3,
                            n_points: 5 + (next() * 4.0) as u32, // many ties
                        }
                    };
                    n_points.push(cell.n_points);
                    gauss.push(GaussianCell::new(&cell, &Regularisation::default()).unwrap());
                }
            }
        }
        (keys, gauss, n_points)
    }

    /// Every pair of cells whose voxels touch, with its KL, by brute force (sorted keys).
    fn touching_pairs(keys: &[u64], gauss: &[GaussianCell]) -> Vec<PairKey> {
        let mut pairs = Vec::new();
        for i in 0..keys.len() {
            for j in i + 1..keys.len() {
                let (u, v) = (unpack(keys[i]), unpack(keys[j]));
                if (0..3).all(|a| u[a].abs_diff(v[a]) <= 1) {
                    let kl = symmetric_kl(&gauss[i], &gauss[j]);
                    pairs.push(pair_key(kl, i as u32, j as u32));
                }
            }
        }
        pairs.sort_unstable();
        pairs
    }

    #[test]
    fn voxel_edges_are_the_touching_pairs() {
        // The dense voxel index (a compact block, its faces included) and the hashed one (the
        // same block spread out: every other voxel far apart along x, so the box is huge).
        let (keys, gauss, _) = block(3, false);
        let spread: Vec<u64> = keys
            .iter()
            .map(|&k| {
                let [x, y, z] = unpack(k);
                pack(x * 1000 + 5, y, z)
            })
            .collect();
        // A 6 x 6 x 6 block, ~70 % occupied: cells inside the box, off its faces.
        let mut state = 5u64;
        let cube: Vec<u64> = (0..216u64)
            .filter(|_| uniform(&mut state) >= 0.3)
            .map(|i| pack(i / 36, (i / 6) % 6, i % 6))
            .collect();
        assert!(cube.len() <= gauss.len());
        for keys in [keys, spread, cube] {
            let gauss = &gauss[..keys.len()];
            let mut edges = Vec::new();
            voxel_edges(&keys, gauss, &mut edges, &mut Vec::new());
            edges.sort_unstable();
            let expected = touching_pairs(&keys, gauss);
            assert!(expected.len() > keys.len());
            assert_eq!(edges, expected);
        }
    }

    #[test]
    fn sorted_scan_greedy_equals_rescanning_greedy() {
        for (seed, ties) in [
            (0x9e37_79b9, false),
            (7, false),
            (0x9e37_79b9, true),
            (11, true),
        ] {
            let (keys, gauss, n_points) = block(seed, ties);
            let n = gauss.len();
            // Down to 5 cells: the scan runs past several batches.
            for keep in [n, n - 1, n * 2 / 3, n / 3, 5] {
                let mut scratch = PruneScratch::default();
                let kept = prune(&keys, &gauss, &n_points, keep, &mut scratch);
                assert_eq!(kept.len(), keep);
                let fast: Vec<usize> = {
                    let mut edges = Vec::new();
                    voxel_edges(&keys, &gauss, &mut edges, &mut Vec::new());
                    let mut alive = vec![true; n];
                    let mut count = n;
                    greedy(&mut edges, &n_points, &mut alive, &mut count, keep);
                    (0..n).filter(|&i| alive[i]).collect()
                };
                let reference = rescan_greedy(&keys, &gauss, &n_points, keep);
                assert_eq!(fast, reference, "seed {seed} ties {ties} keep {keep}");
                // No fallback was needed, so `prune` is the voxel greedy itself.
                if reference.len() == keep {
                    assert_eq!(kept, reference, "seed {seed} ties {ties} keep {keep}");
                }
            }
            if ties {
                let mut edges = Vec::new();
                voxel_edges(&keys, &gauss, &mut edges, &mut Vec::new());
                let mut kls: Vec<u64> = edges.iter().map(|&k| (k >> 64) as u64).collect();
                kls.sort_unstable();
                kls.dedup();
                assert!(
                    kls.len() * 4 < edges.len(),
                    "ties: {} KLs, {} pairs",
                    kls.len(),
                    edges.len()
                );
            }
        }
        // Sanity: KL is finite on these cells.
        let (_, gauss, _) = block(1, false);
        assert!(symmetric_kl(&gauss[0], &gauss[1]).is_finite());
    }

    #[test]
    fn isolated_cells_fall_back_to_nearest_neighbours() {
        // Cells far apart in voxel space: no voxel-neighbour pairs at all.
        let reg = Regularisation::default();
        let mut keys = Vec::new();
        let mut gauss = Vec::new();
        for i in 0..10u64 {
            keys.push(pack(3 * i, 0, 0));
            let cell = NdtCell {
                mean: Vector3::new(3.0 * i as f64, 0.0, 0.0),
                cov: Matrix3::identity() * (1.0 + i as f64),
                n_points: 10,
            };
            gauss.push(GaussianCell::new(&cell, &reg).unwrap());
        }
        let kept = prune(&keys, &gauss, &[10; 10], 4, &mut PruneScratch::default());
        assert_eq!(kept.len(), 4);
    }
}
