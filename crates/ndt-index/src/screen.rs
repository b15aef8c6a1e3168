//! Exact top-k search by screening: integer dot products over the 8-bit copy of the rows
//! ([`crate::quant`], [`crate::kernels`]) give, per (query, row), a lower and an upper bound on
//! the key `||x||^2 - 2 q.x`; a row is a candidate while its lower bound is at most the k-th
//! smallest upper bound seen so far (`tau`), so every row of the true top k (and every row tied
//! with it) stays a candidate. The candidates' distances are then recomputed exactly
//! ([`squared_distance`], f64) and sorted by (distance, index): the result is identical to
//! [`crate::brute_force`], whatever the kernel.
//!
//! Work is split into tasks of (query block, row range): many queries are split by query
//! blocks (each streams the rows once per block, in L2-sized chunks of groups); a few queries
//! (a single query especially) are split by row ranges as well, so every core scans a part of
//! the rows. Each task keeps its own candidates and `tau`; the per-query merge prunes the union
//! with the k-th smallest upper bound over all tasks (still an upper bound on the true k-th key),
//! so the result is independent of the split and of the thread count.

use std::ops::Range;

use rayon::prelude::*;

use crate::Neighbour;
use crate::exact::{brute_force, brute_force_all, distance_lanes, finish};
use crate::kernels::{Acc, Dots, Kernel, Portable};
use crate::quant::{GROUP, QuantRows, QueryCode};

/// A candidate row with its key bounds.
#[derive(Clone, Copy, Debug)]
struct Cand {
    lo: f32,
    hi: f32,
    index: u32,
}

/// Keeps the candidates whose lower bound is at most the k-th smallest upper bound; returns
/// that bound (infinite while fewer than `k` candidates).
fn prune(c: &mut Vec<Cand>, k: usize) -> f32 {
    if c.len() < k || k == 0 {
        return f32::INFINITY;
    }
    let (_, kth, _) = c.select_nth_unstable_by(k - 1, |a, b| a.hi.total_cmp(&b.hi));
    let tau = kth.hi;
    c.retain(|x| x.lo <= tau);
    tau
}

/// Bytes of row codes per chunk of groups that one query tile scans while the chunk stays in L2.
const CHUNK_BYTES: usize = 256 * 1024;
/// Rows per task at least, when the rows are split between tasks.
const MIN_SPLIT_ROWS: usize = 4096;

/// Exact top-`k` of every query row with the screening copy `quant` of `data` (`[n, dim]`),
/// on `kernel` (which must run on this CPU). `queries`: `[m, dim]`. Returns `m` lists of
/// `min(k, n)` neighbours sorted by (distance, index).
pub(crate) fn search(
    quant: &QuantRows,
    data: &[f32],
    queries: &[f32],
    k: usize,
    kernel: Kernel,
) -> Vec<Vec<Neighbour>> {
    let dim = quant.dim();
    let n = quant.rows();
    let m = queries.len().checked_div(dim).unwrap_or(0);
    let k = k.min(n);
    if m == 0 {
        return Vec::new();
    }
    if k == 0 {
        return vec![Vec::new(); m];
    }
    if !quant.usable() {
        return brute_force_all(data, dim, queries, k);
    }
    let codes: Vec<QueryCode> = if m >= 64 {
        queries
            .par_chunks_exact(dim)
            .map(|q| QueryCode::new(q, quant.chunks()))
            .collect()
    } else {
        queries
            .chunks_exact(dim)
            .map(|q| QueryCode::new(q, quant.chunks()))
            .collect()
    };
    let threads = rayon::current_num_threads().max(1);
    let mr = match kernel {
        Kernel::Portable => Portable::MR,
        #[cfg(target_arch = "x86_64")]
        Kernel::Avx2 => crate::kernels::Avx2::MR,
        #[cfg(target_arch = "x86_64")]
        Kernel::Avx512 => crate::kernels::Avx512::MR,
    };
    // Several query blocks per thread so that work stealing evens out busy cores; up to 256
    // queries per block so the rows are streamed from memory only m / 256 times.
    let q_block = m
        .div_ceil(4 * threads)
        .clamp(1, 256)
        .next_multiple_of(mr)
        .min(m);
    let q_blocks = m.div_ceil(q_block);
    let groups = quant.groups();
    let max_splits = (n / MIN_SPLIT_ROWS).max(1);
    let splits = (4 * threads).div_ceil(q_blocks).clamp(1, max_splits);
    let split_groups = groups.div_ceil(splits);
    let tasks: Vec<(usize, usize)> = (0..q_blocks)
        .flat_map(|b| (0..splits).map(move |s| (b, s)))
        .collect();
    let found: Vec<Vec<Vec<Cand>>> = tasks
        .par_iter()
        .map(|&(b, s)| {
            let qs = &codes[b * q_block..((b + 1) * q_block).min(m)];
            let g = (s * split_groups).min(groups)..((s + 1) * split_groups).min(groups);
            scan(kernel, quant, qs, g, k)
        })
        .collect();
    (0..m)
        .into_par_iter()
        .map(|i| {
            let q = &queries[i * dim..(i + 1) * dim];
            if !codes[i].usable {
                return brute_force(data, dim, q, k);
            }
            let (b, j) = (i / q_block, i % q_block);
            let mut c: Vec<Cand> = (0..splits)
                .flat_map(|s| found[b * splits + s][j].iter().copied())
                .collect();
            prune(&mut c, k);
            let exact = rerank(kernel, data, dim, q, &mut c);
            finish(exact, k)
        })
        .collect()
}

/// Exact top-`k` of one query `q` (`[dim]`) among the rows of the group ranges `ranges` of
/// `quant`, a screening copy of rows taken in an order: copy row `p` is row `ids[p]` of `data`
/// (`[n, dim]`). One running `tau` over every range, so the survivors are every row that can be
/// in the top `k` of the scanned rows; their distances are recomputed exactly against `data`
/// and sorted by (distance, row index). The approximate index ([`crate::ivf`]) calls it with
/// the ranges of the lists it probes. Ranges may overlap or touch: they are merged first, so
/// each group is scanned once (a row counted twice would tighten `tau` wrongly).
pub(crate) fn search_groups(
    quant: &QuantRows,
    ids: &[u32],
    data: &[f32],
    q: &[f32],
    ranges: &[Range<usize>],
    k: usize,
    kernel: Kernel,
) -> Vec<Neighbour> {
    let dim = quant.dim();
    let code = QueryCode::new(q, quant.chunks());
    if k == 0 {
        return Vec::new();
    }
    let ranges = &merge_ranges(ranges);
    if !quant.usable() || !code.usable {
        let rows = ranges
            .iter()
            .flat_map(|g| g.start * GROUP..(g.end * GROUP).min(quant.rows()))
            .map(|p| ids[p] as usize);
        let all: Vec<Neighbour> = rows
            .map(|index| Neighbour {
                index,
                squared_distance: crate::squared_distance(q, &data[index * dim..(index + 1) * dim]),
            })
            .collect();
        return finish(all, k);
    }
    let mut c = match kernel {
        Kernel::Portable => scan_ranges::<Portable>(quant, &code, ranges, k),
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `Kernel::Avx2` is only chosen for a CPU that runs AVX2 + FMA.
        Kernel::Avx2 => unsafe { x86::scan_ranges_avx2(quant, &code, ranges, k) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `Kernel::Avx512` is only chosen for a CPU that runs AVX-512 F/VL/DQ/BW.
        Kernel::Avx512 => unsafe { x86::scan_ranges_avx512(quant, &code, ranges, k) },
    };
    for x in &mut c {
        x.index = ids[x.index as usize];
    }
    let exact = rerank(kernel, data, dim, q, &mut c);
    finish(exact, k)
}

/// `ranges` sorted and merged: disjoint, increasing, none empty.
fn merge_ranges(ranges: &[Range<usize>]) -> Vec<Range<usize>> {
    let mut r: Vec<Range<usize>> = ranges.iter().filter(|g| !g.is_empty()).cloned().collect();
    r.sort_unstable_by_key(|g| g.start);
    let mut out: Vec<Range<usize>> = Vec::with_capacity(r.len());
    for g in r {
        match out.last_mut() {
            Some(last) if g.start <= last.end => last.end = last.end.max(g.end),
            _ => out.push(g),
        }
    }
    out
}

/// The candidates of one query among the groups of `ranges` with kernel `K`, pruned to `k`.
#[inline(always)]
fn scan_ranges<K: Dots>(
    quant: &QuantRows,
    q: &QueryCode,
    ranges: &[Range<usize>],
    k: usize,
) -> Vec<Cand> {
    let mut cands = Vec::new();
    let mut tau = f32::INFINITY;
    let mut limit = PRUNE_AT * k.max(4);
    let mut one = [Acc([0; GROUP]); 1];
    for groups in ranges {
        for g in groups.clone() {
            // SAFETY: `K` runs on this CPU (the caller's dispatch); codes have `2 * chunks`
            // entries.
            unsafe { K::dots::<1>(quant.group_codes(g), [&q.codes], &mut one) };
            collect(quant, g, q, &one[0], &mut tau, &mut cands, &mut limit, k);
        }
    }
    prune(&mut cands, k);
    cands
}

/// The exact distances of the candidates `c` to `q` (sorted by index first, so the rows are read
/// in memory order, each prefetched a few candidates ahead).
fn rerank(kernel: Kernel, data: &[f32], dim: usize, q: &[f32], c: &mut [Cand]) -> Vec<Neighbour> {
    c.sort_unstable_by_key(|c| c.index);
    match kernel {
        Kernel::Portable => distances(data, dim, q, c),
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `Kernel::Avx2` is only chosen for a CPU that runs AVX2 + FMA.
        Kernel::Avx2 => unsafe { x86::distances_avx2(data, dim, q, c) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `Kernel::Avx512` is only chosen for a CPU that runs AVX-512 F/VL/DQ/BW.
        Kernel::Avx512 => unsafe { x86::distances_avx512(data, dim, q, c) },
    }
}

/// [`crate::squared_distance`] of every candidate row (compiled per level: the same f64 operations,
/// so the same bits, at the level's vector width).
#[inline(always)]
fn distances(data: &[f32], dim: usize, q: &[f32], c: &[Cand]) -> Vec<Neighbour> {
    const AHEAD: usize = 4;
    let row = |j: usize| &data[j * dim..(j + 1) * dim];
    let prefetch = |j: usize| {
        #[cfg(target_arch = "x86_64")]
        for line in row(j).chunks(16) {
            // SAFETY: a prefetch hint of an address inside `data`; it reads nothing.
            unsafe {
                std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(
                    line.as_ptr() as *const i8
                )
            };
        }
        #[cfg(not(target_arch = "x86_64"))]
        let _ = j;
    };
    for x in c.iter().take(AHEAD) {
        prefetch(x.index as usize);
    }
    let mut out = Vec::with_capacity(c.len());
    for (i, x) in c.iter().enumerate() {
        if let Some(next) = c.get(i + AHEAD) {
            prefetch(next.index as usize);
        }
        let index = x.index as usize;
        out.push(Neighbour {
            index,
            squared_distance: distance_lanes(q, row(index)),
        });
    }
    out
}

/// The candidates of queries `qs` among the rows of `groups`, on `kernel`.
fn scan(
    kernel: Kernel,
    quant: &QuantRows,
    qs: &[QueryCode],
    groups: Range<usize>,
    k: usize,
) -> Vec<Vec<Cand>> {
    match kernel {
        Kernel::Portable => scan_tiles::<Portable, 4>(quant, qs, groups, k),
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `Kernel::Avx2` is only chosen for a CPU that runs AVX2 + FMA.
        Kernel::Avx2 => unsafe { x86::scan_avx2(quant, qs, groups, k) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `Kernel::Avx512` is only chosen for a CPU that runs AVX-512 F/VL/DQ/BW.
        Kernel::Avx512 => unsafe { x86::scan_avx512(quant, qs, groups, k) },
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::*;
    use crate::kernels::{Avx2, Avx512};

    /// # Safety
    /// The CPU must run AVX2 + FMA.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn scan_avx2(
        quant: &QuantRows,
        qs: &[QueryCode],
        groups: Range<usize>,
        k: usize,
    ) -> Vec<Vec<Cand>> {
        scan_tiles::<Avx2, 6>(quant, qs, groups, k)
    }

    /// # Safety
    /// The CPU must run AVX-512 F/VL/DQ/BW (and AVX2, FMA, BMI2).
    #[target_feature(enable = "avx512f,avx512vl,avx512dq,avx512bw,avx2,fma,bmi2")]
    pub(super) unsafe fn scan_avx512(
        quant: &QuantRows,
        qs: &[QueryCode],
        groups: Range<usize>,
        k: usize,
    ) -> Vec<Vec<Cand>> {
        scan_tiles::<Avx512, 8>(quant, qs, groups, k)
    }

    /// # Safety
    /// The CPU must run AVX2 + FMA.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn scan_ranges_avx2(
        quant: &QuantRows,
        q: &QueryCode,
        ranges: &[Range<usize>],
        k: usize,
    ) -> Vec<Cand> {
        scan_ranges::<Avx2>(quant, q, ranges, k)
    }

    /// # Safety
    /// The CPU must run AVX-512 F/VL/DQ/BW (and AVX2, FMA, BMI2).
    #[target_feature(enable = "avx512f,avx512vl,avx512dq,avx512bw,avx2,fma,bmi2")]
    pub(super) unsafe fn scan_ranges_avx512(
        quant: &QuantRows,
        q: &QueryCode,
        ranges: &[Range<usize>],
        k: usize,
    ) -> Vec<Cand> {
        scan_ranges::<Avx512>(quant, q, ranges, k)
    }

    /// # Safety
    /// The CPU must run AVX2 + FMA.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn distances_avx2(
        data: &[f32],
        dim: usize,
        q: &[f32],
        c: &[Cand],
    ) -> Vec<Neighbour> {
        distances(data, dim, q, c)
    }

    /// # Safety
    /// The CPU must run AVX-512 F/VL/DQ/BW (and AVX2, FMA, BMI2).
    #[target_feature(enable = "avx512f,avx512vl,avx512dq,avx512bw,avx2,fma,bmi2")]
    pub(super) unsafe fn distances_avx512(
        data: &[f32],
        dim: usize,
        q: &[f32],
        c: &[Cand],
    ) -> Vec<Neighbour> {
        distances(data, dim, q, c)
    }
}

/// Pushes the rows of group `g` whose lower key bound is at most `tau`. `acc`: the kernel's
/// sums for one query against the group.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn collect(
    quant: &QuantRows,
    g: usize,
    q: &QueryCode,
    acc: &Acc,
    tau: &mut f32,
    out: &mut Vec<Cand>,
    limit: &mut usize,
    k: usize,
) {
    let t = *tau;
    let meta = quant.group_meta(g);
    let slack = q.slack(meta.max_norm);
    let (ts, tn, tr) = (q.two_scale, q.two_norm, q.two_resid);
    let width = |r: usize| tn * meta.resid[r] + tr * meta.hat[r] + slack;
    let center = |r: usize| meta.norm2[r] - acc.0[r] as f32 * (ts * meta.scale[r]);
    // Element-wise over the group (vectorised), then one any-test: almost every group of
    // almost every query fails it once `tau` has settled.
    let mut lo = [0f32; GROUP];
    for (r, l) in lo.iter_mut().enumerate() {
        *l = center(r) - width(r);
    }
    let mut any = false;
    for &l in &lo {
        any |= l <= t;
    }
    if !any {
        return;
    }
    let base = (g * GROUP) as u32;
    for (r, &l) in lo.iter().enumerate().take(meta.valid as usize) {
        if l <= t {
            out.push(Cand {
                lo: l,
                hi: center(r) + width(r),
                index: base + r as u32,
            });
        }
    }
    if out.len() >= *limit {
        *tau = prune(out, k);
        // Amortised: the next prune waits until the list has doubled.
        *limit = (PRUNE_AT * k.max(4)).max(2 * out.len());
    }
}

/// Candidates per query, in units of `k`, at which a list is pruned (and `tau` tightened).
const PRUNE_AT: usize = 4;

/// The candidates of `qs` among `groups` with kernel `K`, `MR` queries per tile (the tail tile
/// is padded with zero codes whose results are dropped; a lone query runs a one-query tile).
#[inline(always)]
fn scan_tiles<K: Dots, const MR: usize>(
    quant: &QuantRows,
    qs: &[QueryCode],
    groups: Range<usize>,
    k: usize,
) -> Vec<Vec<Cand>> {
    let mq = qs.len();
    let chunks = quant.chunks();
    let per_chunk = (CHUNK_BYTES / (chunks * crate::quant::BLOCK_BYTES).max(1)).max(1);
    let zero = vec![0i16; chunks * crate::quant::LANE_DIMS];
    let mut cands: Vec<Vec<Cand>> = (0..mq).map(|_| Vec::new()).collect();
    let mut tau = vec![f32::INFINITY; mq];
    let mut limit = vec![PRUNE_AT * k.max(4); mq];
    let mut acc = [Acc([0; GROUP]); MR];
    let mut one = [Acc([0; GROUP]); 1];
    let mut g0 = groups.start;
    while g0 < groups.end {
        let g1 = (g0 + per_chunk).min(groups.end);
        let mut t0 = 0;
        while t0 < mq {
            let t = (mq - t0).min(MR);
            if t == 1 {
                let q = &qs[t0];
                if q.usable {
                    for g in g0..g1 {
                        // SAFETY: `K` runs on this CPU (the caller's dispatch); codes have
                        // `4 * chunks` entries.
                        unsafe { K::dots::<1>(quant.group_codes(g), [&q.codes], &mut one) };
                        collect(
                            quant,
                            g,
                            q,
                            &one[0],
                            &mut tau[t0],
                            &mut cands[t0],
                            &mut limit[t0],
                            k,
                        );
                    }
                }
            } else {
                let tile: [&[i16]; MR] = std::array::from_fn(|i| {
                    qs.get(t0 + i)
                        .filter(|q| q.usable)
                        .map_or(zero.as_slice(), |q| q.codes.as_slice())
                });
                for g in g0..g1 {
                    // SAFETY: as above.
                    unsafe { K::dots::<MR>(quant.group_codes(g), tile, &mut acc) };
                    for i in 0..t {
                        let q = &qs[t0 + i];
                        if q.usable {
                            collect(
                                quant,
                                g,
                                q,
                                &acc[i],
                                &mut tau[t0 + i],
                                &mut cands[t0 + i],
                                &mut limit[t0 + i],
                                k,
                            );
                        }
                    }
                }
            }
            t0 += t;
        }
        g0 = g1;
    }
    for c in &mut cands {
        prune(c, k);
    }
    cands
}

#[cfg(test)]
mod tests {
    //! Every kernel this CPU runs against the brute force, on the same inputs.

    use super::*;
    use crate::brute_force;

    /// The tests' LCG, uniform in `[-1, 1)` from 24 bits.
    struct Lcg(ndt_testkit::Lcg);

    impl Lcg {
        fn unit(&mut self) -> f32 {
            self.0.unit_f32() * 2.0 - 1.0
        }
    }

    /// Searches `data` for `queries` on every runnable level (and with 1 and 3 threads) and
    /// checks each result against the brute force; returns the levels run.
    fn check(data: &[f32], dim: usize, queries: &[f32], k: usize) -> Vec<&'static str> {
        let want: Vec<Vec<Neighbour>> = queries
            .chunks_exact(dim)
            .map(|q| brute_force(data, dim, q, k))
            .collect();
        let quant = QuantRows::build(data, dim);
        let mut ran = Vec::new();
        for level in ndt_cpu::runnable() {
            let kernel = Kernel::for_isa(level);
            for threads in [1, 3] {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .expect("thread pool");
                let got = pool.install(|| search(&quant, data, queries, k, kernel));
                // Bit patterns, so that NaN distances (a NaN query) compare too.
                let bits = |v: &[Vec<Neighbour>]| -> Vec<Vec<(usize, u64)>> {
                    v.iter()
                        .map(|l| {
                            l.iter()
                                .map(|n| (n.index, n.squared_distance.to_bits()))
                                .collect()
                        })
                        .collect()
                };
                assert_eq!(
                    bits(&got),
                    bits(&want),
                    "{kernel:?}, {threads} threads, dim {dim}, k {k}"
                );
            }
            ran.push(level.name());
        }
        ran
    }

    #[test]
    fn every_level_matches_brute_force_on_random_ties_duplicates_and_large_norms() {
        let mut rng = Lcg(ndt_testkit::Lcg::from_state(3));
        let mut ran = Vec::new();
        for &dim in &[1usize, 3, 5, 16, 17, 31, 33, 100, 256] {
            for &n in &[0usize, 1, 15, 16, 17, 300, 9000] {
                if n * dim > 600_000 {
                    continue;
                }
                let coarse = (n + dim) % 2 == 0;
                let mut data: Vec<f32> = (0..n * dim)
                    .map(|_| {
                        let v = rng.unit();
                        if coarse { (v * 2.0).round() * 0.5 } else { v }
                    })
                    .collect();
                // Exact duplicates, near duplicates and rows with large norms.
                for r in (0..n).step_by(7) {
                    let src = (r * 31) % n;
                    for c in 0..dim {
                        data[r * dim + c] =
                            data[src * dim + c] + if r % 2 == 0 { 0.0 } else { 1e-6 };
                    }
                }
                for r in (3..n).step_by(50) {
                    for c in 0..dim {
                        data[r * dim + c] *= 1e6;
                    }
                }
                let m = 9;
                let mut qs: Vec<f32> = (0..m * dim).map(|_| rng.unit()).collect();
                if n > 0 {
                    qs[..dim].copy_from_slice(&data[(n / 2) * dim..(n / 2 + 1) * dim]);
                }
                for k in [1, 5, 25, n + 3] {
                    assert_eq!(
                        check(&data, dim, &qs[..dim], k).len(),
                        ndt_cpu::runnable().len()
                    );
                    ran = check(&data, dim, &qs, k);
                }
            }
        }
        eprintln!(
            "ndt-index screen vs brute force: levels {ran:?} ({})",
            ndt_cpu::describe()
        );
        assert_eq!(ran.len(), ndt_cpu::runnable().len());
    }

    /// Near ties below the quantisation step: rows `q + e_j` with perturbations far smaller than
    /// the 8-bit step, in random order, so the codes cannot order them; plus rows whose codes
    /// equal the query's exactly but whose values differ. Only a sound margin keeps every one of
    /// the true top k.
    #[test]
    fn near_ties_below_the_quantisation_step_are_resolved_exactly() {
        let dim = 48;
        let mut rng = Lcg(ndt_testkit::Lcg::from_state(11));
        let q: Vec<f32> = (0..dim).map(|_| rng.unit()).collect();
        let mut data = Vec::new();
        for j in 0..4000usize {
            let eps = ((j * 7919) % 4000) as f32 * 1e-7;
            for (c, &v) in q.iter().enumerate() {
                let sign = if (j + c) % 3 == 0 { -1.0 } else { 1.0 };
                data.push(v + sign * eps * (1.0 + c as f32 * 0.01));
            }
        }
        // Far rows and one exact copy.
        for _ in 0..2000 {
            data.extend((0..dim).map(|_| rng.unit() * 3.0));
        }
        data.extend_from_slice(&q);
        let mut ran = Vec::new();
        for k in [1, 2, 25, 100, 3999] {
            ran = check(&data, dim, &q, k);
        }
        eprintln!("ndt-index near ties: levels {ran:?}");
        assert_eq!(ran.len(), ndt_cpu::runnable().len());
    }

    /// The key bounds hold for every (query, row) pair on every level, including rows with one
    /// dominant component (large quantisation error for the rest), mixed scales in one group,
    /// tiny and subnormal values.
    #[test]
    fn key_bounds_contain_the_exact_key_on_every_level() {
        let dim = 37;
        let mut rng = Lcg(ndt_testkit::Lcg::from_state(5));
        let mut data = Vec::new();
        for r in 0..64usize {
            let scale = [1e-30f32, 1e-3, 1.0, 1e4, 1e-41][r % 5];
            for c in 0..dim {
                let v = rng.unit() * scale;
                data.push(if r % 3 == 0 && c == r % dim {
                    1e3 * scale.max(1e-3)
                } else {
                    v
                });
            }
        }
        let quant = QuantRows::build(&data, dim);
        assert!(quant.usable());
        let mut ran = Vec::new();
        for level in ndt_cpu::runnable() {
            let kernel = Kernel::for_isa(level);
            for t in 0..20 {
                let qv: Vec<f32> = (0..dim)
                    .map(|_| rng.unit() * [1.0f32, 1e-3, 1e3, 1e-38][t % 4])
                    .collect();
                let code = QueryCode::new(&qv, quant.chunks());
                for g in 0..quant.groups() {
                    let mut cands = Vec::new();
                    let (mut tau, mut limit) = (f32::INFINITY, usize::MAX);
                    let mut acc = [Acc([0; GROUP]); 1];
                    // SAFETY: `kernel` runs on this CPU; codes have `2 * chunks` entries.
                    unsafe {
                        match kernel {
                            Kernel::Portable => {
                                Portable::dots(quant.group_codes(g), [&code.codes], &mut acc)
                            }
                            #[cfg(target_arch = "x86_64")]
                            Kernel::Avx2 => crate::kernels::Avx2::dots(
                                quant.group_codes(g),
                                [&code.codes],
                                &mut acc,
                            ),
                            #[cfg(target_arch = "x86_64")]
                            Kernel::Avx512 => crate::kernels::Avx512::dots(
                                quant.group_codes(g),
                                [&code.codes],
                                &mut acc,
                            ),
                        }
                    }
                    collect(
                        &quant, g, &code, &acc[0], &mut tau, &mut cands, &mut limit, 1,
                    );
                    assert_eq!(cands.len(), quant.group_meta(g).valid as usize);
                    for c in cands {
                        let x = &data[c.index as usize * dim..(c.index as usize + 1) * dim];
                        let key: f64 = x
                            .iter()
                            .zip(&qv)
                            .map(|(&a, &b)| a as f64 * a as f64 - 2.0 * a as f64 * b as f64)
                            .sum();
                        assert!(
                            c.lo as f64 <= key && key <= c.hi as f64,
                            "{kernel:?} row {}: {} <= {key} <= {}",
                            c.index,
                            c.lo,
                            c.hi
                        );
                    }
                }
            }
            ran.push(level.name());
        }
        eprintln!("ndt-index key bounds: levels {ran:?}");
        assert_eq!(ran.len(), ndt_cpu::runnable().len());
    }

    #[test]
    fn unscreenable_inputs_fall_back_to_the_brute_force() {
        let dim = 4;
        let data = vec![1.0, 2.0, 3.0, 4.0, 1e30, 0.0, 0.0, 0.0, 0.5, 0.5, 0.5, 0.5];
        let q = [1e20f32, 0.0, 0.0, 1.0, 0.4, 0.5, 0.5, 0.5];
        let ran = check(&data, dim, &q, 2);
        assert_eq!(ran.len(), ndt_cpu::runnable().len());
        let ok = vec![1.0, 2.0, 3.0, 4.0, 0.5, 0.5, 0.5, 0.5];
        check(&ok, dim, &q, 2);
        check(&ok, dim, &[f32::NAN, 0.0, 0.0, 0.0], 1);
    }
}
