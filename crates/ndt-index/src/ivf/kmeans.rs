//! Seeded k-means for the coarse quantiser of [`super::IvfIndex`]: Lloyd iterations over a
//! random sample of the rows, nearest centroids by batched f32 matrix products (the `gemm`
//! crate, as the portable exact search), means in f64 summed in row order, and empty clusters
//! re-seeded by splitting the largest one. Deterministic for a seed on a given CPU: every
//! parallel step writes its own slots and every sum runs in a fixed order (the matrix products'
//! rounding may differ between instruction sets, which can move a row near a boundary to the
//! other list; search results stay exact within the lists probed).

use rand::SeedableRng;
use rand::seq::index::sample;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::gemm_search::gram;

/// Rows per block of the nearest-centroid products (`[ROWS_PER_BLOCK, lists]` f32 scratch).
const ROWS_PER_BLOCK: usize = 256;

/// The squared norms of `centroids` (`[lists, dim]`).
pub(crate) fn norms(centroids: &[f32], dim: usize) -> Vec<f32> {
    centroids
        .chunks_exact(dim)
        .map(|c| c.iter().map(|x| x * x).sum())
        .collect()
}

/// The nearest centroid of every row of `rows` (`[n, dim]`) by the key `||c||^2 - 2 x.c`
/// (f32; ties to the lower centroid index), written into `out` (`[n]`).
pub(crate) fn assign(
    rows: &[f32],
    dim: usize,
    centroids: &[f32],
    c_norms: &[f32],
    out: &mut [u32],
) {
    let lists = c_norms.len();
    out.par_chunks_mut(ROWS_PER_BLOCK)
        .zip(rows.par_chunks(ROWS_PER_BLOCK * dim))
        .for_each_init(Vec::new, |scratch: &mut Vec<f32>, (out, block)| {
            let m = block.len() / dim;
            scratch.resize(m * lists, 0.0);
            gram(block, centroids, dim, scratch);
            for (o, dots) in out.iter_mut().zip(scratch.chunks_exact(lists)) {
                let mut best = (f32::INFINITY, 0u32);
                for (j, (&d, &cn)) in dots.iter().zip(c_norms).enumerate() {
                    let key = cn - 2.0 * d;
                    if key < best.0 {
                        best = (key, j as u32);
                    }
                }
                *o = best.1;
            }
        });
}

/// `lists` centroids (`[lists, dim]`) of `data` (`[n, dim]`, `n >= lists >= 1`) from `iterations`
/// Lloyd iterations over `train_rows` rows sampled with `seed` (all rows when `n` is smaller).
/// `progress(iteration)` is called after each iteration.
pub(crate) fn train(
    data: &[f32],
    dim: usize,
    lists: usize,
    train_rows: usize,
    iterations: usize,
    seed: u64,
    progress: &mut dyn FnMut(usize),
) -> Vec<f32> {
    let n = data.len() / dim;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let s = train_rows.clamp(lists, n);
    let mut picked = sample(&mut rng, n, s).into_vec();
    // The first `lists` picks (a uniform random subset) start the centroids; the sample is then
    // read in row order.
    let mut centroids: Vec<f32> = picked[..lists]
        .iter()
        .flat_map(|&i| data[i * dim..(i + 1) * dim].iter().copied())
        .collect();
    picked.sort_unstable();
    let mut sample_rows = Vec::with_capacity(s * dim);
    for &i in &picked {
        sample_rows.extend_from_slice(&data[i * dim..(i + 1) * dim]);
    }
    let mut owner = vec![0u32; s];
    for it in 0..iterations {
        let c_norms = norms(&centroids, dim);
        assign(&sample_rows, dim, &centroids, &c_norms, &mut owner);
        let members = members_of(&owner, lists);
        let mut means: Vec<Option<Vec<f32>>> = members
            .par_iter()
            .map(|rows| {
                if rows.is_empty() {
                    return None;
                }
                let mut sum = vec![0f64; dim];
                for &r in rows {
                    for (a, &x) in sum.iter_mut().zip(&sample_rows[r * dim..(r + 1) * dim]) {
                        *a += x as f64;
                    }
                }
                let inv = 1.0 / rows.len() as f64;
                Some(sum.iter().map(|&a| (a * inv) as f32).collect())
            })
            .collect();
        let mut sizes: Vec<usize> = members.iter().map(Vec::len).collect();
        split_empty(&mut means, &mut sizes, dim, &mut rng);
        centroids = means.into_iter().flatten().flatten().collect();
        progress(it + 1);
    }
    centroids
}

/// The sample rows of each centroid, in row order.
fn members_of(owner: &[u32], lists: usize) -> Vec<Vec<usize>> {
    let mut members = vec![Vec::new(); lists];
    for (r, &o) in owner.iter().enumerate() {
        members[o as usize].push(r);
    }
    members
}

/// Gives every empty cluster (in index order) half of the currently largest one: the empty
/// centroid and the large one become the large one's centroid moved by `+-eps` along a seeded
/// random direction (sizes halved), as faiss splits clusters.
fn split_empty(
    means: &mut [Option<Vec<f32>>],
    sizes: &mut [usize],
    dim: usize,
    rng: &mut ChaCha8Rng,
) {
    use rand::Rng;
    for j in 0..means.len() {
        if means[j].is_some() {
            continue;
        }
        let big = (0..sizes.len())
            .max_by_key(|&i| (sizes[i], std::cmp::Reverse(i)))
            .expect("at least one cluster");
        let Some(base) = means[big].clone() else {
            // Every cluster empty cannot happen (the sample has rows); keep a zero centroid.
            means[j] = Some(vec![0.0; dim]);
            continue;
        };
        let scale = base.iter().fold(0f32, |a, &x| a.max(x.abs())).max(1e-6) * 1e-3;
        let dir: Vec<f32> = (0..dim).map(|_| rng.random_range(-1.0f32..1.0)).collect();
        means[big] = Some(
            base.iter()
                .zip(&dir)
                .map(|(&b, &d)| b + scale * d)
                .collect(),
        );
        means[j] = Some(
            base.iter()
                .zip(&dir)
                .map(|(&b, &d)| b - scale * d)
                .collect(),
        );
        sizes[j] = sizes[big] / 2;
        sizes[big] -= sizes[j];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Three well-separated blobs: k-means with 3 lists puts one centroid near each blob's
    /// mean (checked against the means computed here), and assignment sends every row to its
    /// own blob's centroid (checked against a brute-force nearest centroid in f64).
    #[test]
    fn finds_separated_blobs_and_assigns_by_brute_force() {
        let dim = 8;
        let mut r = ndt_testkit::Lcg::from_state(5);
        let centres = [[0.0f32; 8], [10.0; 8], [-10.0; 8]];
        let mut data = Vec::new();
        for i in 0..300 {
            let c = &centres[i % 3];
            for &x in c {
                data.push(x + (r.unit_f32() - 0.5));
            }
        }
        let cents = train(&data, dim, 3, 300, 10, 1, &mut |_| {});
        for c in &centres {
            let near = cents
                .chunks_exact(dim)
                .any(|m| m.iter().zip(c).all(|(&a, &b)| (a - b).abs() < 0.2));
            assert!(near, "no centroid near {c:?}: {cents:?}");
        }
        let mut owner = vec![0u32; 300];
        assign(&data, dim, &cents, &norms(&cents, dim), &mut owner);
        for (i, &o) in owner.iter().enumerate() {
            let x = &data[i * dim..(i + 1) * dim];
            let best = (0..3)
                .min_by(|&a, &b| {
                    let d = |j: usize| crate::squared_distance(x, &cents[j * dim..(j + 1) * dim]);
                    d(a).total_cmp(&d(b))
                })
                .unwrap();
            assert_eq!(o as usize, best, "row {i}");
        }
    }

    /// More lists than distinct rows: empty clusters are split from the largest, so every
    /// centroid is finite and the result is the same for the same seed.
    #[test]
    fn empty_clusters_are_split_and_the_seed_decides() {
        let dim = 4;
        // 10 rows, only 2 distinct: at least 4 of the 6 clusters come out empty.
        let data: Vec<f32> = (0..40).map(|i| ((i / dim) % 2) as f32).collect();
        let a = train(&data, dim, 6, 10, 5, 3, &mut |_| {});
        let b = train(&data, dim, 6, 10, 5, 3, &mut |_| {});
        assert_eq!(a, b);
        assert_eq!(a.len(), 6 * dim);
        assert!(a.iter().all(|x| x.is_finite()));
    }
}
