//! Quick timing of exact top-25 search (release): `cargo run --release -p ndt-index --example
//! search_timing -- [n_db] [n_queries]` on unit-norm random 256-d rows. For profiling; the
//! numbers to report come from the criterion bench `benches/search.rs`.

use std::time::Instant;

use rand::{Rng, SeedableRng};

fn main() {
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let n = args.first().copied().unwrap_or(10_000);
    let m = args.get(1).copied().unwrap_or(1000);
    let dim = 256;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let mut rows = |k: usize| -> Vec<f32> {
        (0..k * dim)
            .map(|_| rng.random_range(-1.0f32..1.0))
            .collect()
    };
    let db = rows(n);
    let q = rows(m);
    for _ in 0..5 {
        let t = Instant::now();
        let r = ndt_index::search_exact(&db, &q, dim, 25);
        let s = t.elapsed().as_secs_f64();
        println!(
            "n={n} m={m}: {:.1} ms ({:.1} GFLOP/s), first hit {:?}",
            s * 1e3,
            2.0 * n as f64 * m as f64 * dim as f64 / s / 1e9,
            r[0][0].index
        );
    }
}
