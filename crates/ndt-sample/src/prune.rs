//! Step 3 of G: greedy removal of the most redundant cells (lowest symmetric KL) until `k` remain.
//!
//! Candidate pairs: cells whose seeds lie in the same 3x3x3 block of voxels of step 1 (the voxel
//! grid makes this a bounded, local neighbourhood of at most 26 cells). Each cell keeps its best
//! (lowest-KL) alive partner; a binary min-heap holds each cell's best pair (one 16-byte key).
//! Popping the global minimum pair removes one of its cells; only the cells whose best partner was
//! the removed one recompute their best partner (a scan of their stored candidate KLs) and push a
//! new entry; stale entries are skipped (lazy deletion): an entry is stale exactly when one of its
//! two cells is dead (a cell's best changes only when its partner dies), so no version stamps are
//! needed. Cost `O(E + removals * deg * log n)`, no rescans.
//!
//! Removal rule: of the pair, the cell with fewer points goes; on equal counts the one with the
//! larger index (later in voxel-key order). Pair order in the heap: `(kl, lower index, higher
//! index)`, so ties are broken the same way on every run.
//!
//! If every remaining pair is exhausted before `k` is reached (isolated cells), the candidate set
//! is rebuilt from the `FALLBACK_NEIGHBOURS` nearest alive cells by mean (kiddo) and the greedy
//! continues.

use std::collections::BinaryHeap;

use kiddo::SquaredEuclidean;
use kiddo::immutable::float::kdtree::ImmutableKdTree;
use ndt_core::{GaussianCell, symmetric_kl};

use crate::downsample::{KEY_MAX, KeyTable, pack, unpack};

/// Nearest cells used as candidates when the voxel neighbourhood runs dry.
const FALLBACK_NEIGHBOURS: usize = 8;

/// Candidate pairs in compressed sparse rows: `neighbours[offsets[i]..offsets[i + 1]]` with KL.
#[derive(Default)]
struct Candidates {
    offsets: Vec<usize>,
    neighbours: Vec<(u32, f64)>,
}

impl Candidates {
    #[cfg(test)]
    fn from_edges(n: usize, edges: &[(u32, u32, f64)]) -> Self {
        let mut c = Self::default();
        c.fill(n, edges);
        c
    }

    /// Rebuilds the rows from `edges` (each row in edge order), reusing the buffers.
    fn fill(&mut self, n: usize, edges: &[(u32, u32, f64)]) {
        // Counts of row `i` at `offsets[i + 2]`; after the prefix sum `offsets[i + 1]` is the
        // start of row `i`, which the scatter advances to its end (= the start of row `i + 1`).
        let offsets = &mut self.offsets;
        offsets.clear();
        offsets.resize(n + 2, 0);
        for &(i, j, _) in edges {
            offsets[i as usize + 2] += 1;
            offsets[j as usize + 2] += 1;
        }
        let mut sum = 0;
        for v in &mut offsets[2..] {
            sum += *v;
            *v = sum;
        }
        self.neighbours.clear();
        self.neighbours.resize(2 * edges.len(), (0u32, 0.0f64));
        for &(i, j, kl) in edges {
            let slot = &mut offsets[i as usize + 1];
            self.neighbours[*slot] = (j, kl);
            *slot += 1;
            let slot = &mut offsets[j as usize + 1];
            self.neighbours[*slot] = (i, kl);
            *slot += 1;
        }
        offsets.truncate(n + 1);
    }

    fn of(&self, i: usize) -> &[(u32, f64)] {
        &self.neighbours[self.offsets[i]..self.offsets[i + 1]]
    }
}

/// Buffers of step 3, reused across calls.
#[derive(Default)]
pub(crate) struct PruneScratch {
    dense: Vec<u32>,
    edges: Vec<(u32, u32, f64)>,
    cands: Candidates,
    greedy: GreedyScratch,
    alive: Vec<bool>,
}

/// A heap entry: a cell's best pair, ordered (as a min-heap) by the pair key packed in one
/// `u128` (`kl bits, lower index, higher index`). Entries with equal keys are one pair (pushed by
/// both of its cells): whichever pops first removes the victim and makes the other stale, so
/// their relative order cannot change the result.
#[derive(Clone, Copy, PartialEq, Eq)]
struct HeapEntry {
    key: u128,
}

impl HeapEntry {
    fn new((kl, a, b): PairKey) -> Self {
        let key = (u128::from(kl) << 64) | (u128::from(a) << 32) | u128::from(b);
        Self { key }
    }

    fn pair(&self) -> PairKey {
        (
            (self.key >> 64) as u64,
            (self.key >> 32) as u32,
            self.key as u32,
        )
    }
}

impl Ord for HeapEntry {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        other.key.cmp(&self.key) // reversed: BinaryHeap pops the smallest key
    }
}

impl PartialOrd for HeapEntry {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}

/// Buffers of [`greedy`].
#[derive(Default)]
struct GreedyScratch {
    best: Vec<Option<PairKey>>,
    heap: BinaryHeap<HeapEntry>,
}

/// Pair key ordered by (kl, lower index, higher index); kl >= 0 so its bits order like the value.
type PairKey = (u64, u32, u32);

#[cfg(test)]
fn pair_key(kl: f64, a: u32, b: u32) -> PairKey {
    (kl.to_bits(), a.min(b), a.max(b))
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
    edges: &mut Vec<(u32, u32, f64)>,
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
                if j != u32::MAX {
                    edges.push((i as u32, j, symmetric_kl(&gauss[i], &gauss[j as usize])));
                }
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
                edges.push((i as u32, j, symmetric_kl(&gauss[i], &gauss[j as usize])));
            }
        }
    }
    *dense = index.into_buffer();
}

/// Edges to the nearest alive cells by mean.
fn nearest_edges(alive: &[bool], gauss: &[GaussianCell]) -> Vec<(u32, u32, f64)> {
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
    let mut edges = Vec::new();
    for (a, &i) in ids.iter().enumerate() {
        for nn in tree.nearest_n::<SquaredEuclidean>(&coords[a], k) {
            let j = ids[nn.item as usize];
            if j > i {
                edges.push((i, j, symmetric_kl(&gauss[i as usize], &gauss[j as usize])));
            }
        }
    }
    edges.sort_unstable_by_key(|&(i, j, _)| (i, j));
    edges.dedup_by_key(|e| (e.0, e.1));
    edges
}

/// Greedy pruning on one candidate set; returns when `alive_count == keep` or no pair is left.
fn greedy(
    cands: &Candidates,
    n_points: &[u32],
    alive: &mut [bool],
    alive_count: &mut usize,
    keep: usize,
    scratch: &mut GreedyScratch,
) {
    let n = alive.len();
    // For a fixed `i`, `pair_key(kl, i, j)` orders like `(kl bits, j)`: on equal KL, partners
    // `j < i` give `(j, i)` and come first in `j` order, then partners `j > i` give `(i, j)`, again
    // in `j` order. So the minimum is found on `(bits, j)` and turned into the pair key once.
    let best_of = |i: usize, alive: &[bool]| -> Option<PairKey> {
        let mut best: Option<(u64, u32)> = None;
        for &(j, kl) in cands.of(i) {
            if alive[j as usize] {
                let key = (kl.to_bits(), j);
                if best.is_none_or(|b| key < b) {
                    best = Some(key);
                }
            }
        }
        best.map(|(bits, j)| (bits, (i as u32).min(j), (i as u32).max(j)))
    };
    let GreedyScratch { best, heap } = scratch;
    best.clear();
    best.resize(n, None);
    // All first entries at once, heapified in O(n) (in the reused buffer).
    let mut entries = std::mem::take(heap).into_vec();
    entries.clear();
    for i in 0..n {
        if alive[i] {
            best[i] = best_of(i, alive);
            if let Some(key) = best[i] {
                entries.push(HeapEntry::new(key));
            }
        }
    }
    *heap = BinaryHeap::from(entries);
    while *alive_count > keep {
        let Some(entry) = heap.pop() else {
            return;
        };
        let (_, a, b) = entry.pair();
        let (a, b) = (a as usize, b as usize);
        // A pair with a dead cell is a stale entry; a pair of two alive cells is the best pair
        // of both (their bests only change when a partner dies), hence the global minimum.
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
        for &(u, _) in cands.of(victim) {
            let u = u as usize;
            if alive[u]
                && best[u].is_some_and(|(_, x, y)| x as usize == victim || y as usize == victim)
            {
                best[u] = best_of(u, alive);
                if let Some(key) = best[u] {
                    heap.push(HeapEntry::new(key));
                }
            }
        }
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
        cands,
        greedy: greedy_scratch,
        alive,
    } = scratch;
    alive.clear();
    alive.resize(n, true);
    let mut alive_count = n;
    if n > keep {
        voxel_edges(keys, gauss, edges, dense);
        cands.fill(n, edges);
        greedy(
            cands,
            n_points,
            alive,
            &mut alive_count,
            keep,
            greedy_scratch,
        );
    }
    while alive_count > keep {
        cands.fill(n, &nearest_edges(alive, gauss));
        let before = alive_count;
        greedy(
            cands,
            n_points,
            alive,
            &mut alive_count,
            keep,
            greedy_scratch,
        );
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

    /// The definition: rescan every alive candidate pair after each removal.
    fn rescan_greedy(
        keys: &[u64],
        gauss: &[GaussianCell],
        n_points: &[u32],
        keep: usize,
    ) -> Vec<usize> {
        let mut edges = Vec::new();
        voxel_edges(keys, gauss, &mut edges, &mut Vec::new());
        let mut alive = vec![true; gauss.len()];
        let mut count = gauss.len();
        while count > keep {
            let Some(&(a, b, _)) = edges
                .iter()
                .filter(|e| alive[e.0 as usize] && alive[e.1 as usize])
                .min_by_key(|e| pair_key(e.2, e.0, e.1))
            else {
                break;
            };
            let (a, b) = (a as usize, b as usize);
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

    #[test]
    fn heap_greedy_equals_rescanning_greedy() {
        let mut state = 0x9e37_79b9_u64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        // A 12 x 12 x 2 block of voxels, ~70% occupied, random cells.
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
                    let cell = NdtCell {
                        mean: Vector3::new(x as f64 + next(), y as f64 + next(), z as f64 + next()),
                        cov: a * a.transpose() * 0.3,
                        n_points: 5 + (next() * 4.0) as u32, // many ties
                    };
                    n_points.push(cell.n_points);
                    gauss.push(GaussianCell::new(&cell, &Regularisation::default()).unwrap());
                }
            }
        }
        let n = gauss.len();
        for keep in [n - 1, n * 2 / 3, n / 3, 5] {
            let mut scratch = PruneScratch::default();
            assert_eq!(
                prune(&keys, &gauss, &n_points, keep, &mut scratch).len(),
                keep
            );
            let fast: Vec<usize> = {
                let mut edges = Vec::new();
                voxel_edges(&keys, &gauss, &mut edges, &mut Vec::new());
                let cands = Candidates::from_edges(n, &edges);
                let mut alive = vec![true; n];
                let mut count = n;
                let mut g = GreedyScratch::default();
                greedy(&cands, &n_points, &mut alive, &mut count, keep, &mut g);
                (0..n).filter(|&i| alive[i]).collect()
            };
            assert_eq!(
                fast,
                rescan_greedy(&keys, &gauss, &n_points, keep),
                "keep {keep}"
            );
        }
        // Sanity: KL is finite on these cells.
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
