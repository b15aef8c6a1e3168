//! Quick timing of exact top-25 search (release): `cargo run --release -p ndt-index --example
//! search_timing -- [n_db] [n_queries]` on unit-norm random 256-d rows: building the screening
//! copy, a batch of queries, and single queries one at a time. For profiling; the numbers to
//! report come from the criterion bench `benches/search.rs`. A third argument `build`, `batch`
//! or `single` runs only that part (20 repeats), for `perf stat` on a busy machine.

use std::time::Instant;

use rand::{Rng, SeedableRng};

fn main() -> Result<(), ndt_index::IndexError> {
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let n = args.first().copied().unwrap_or(10_000);
    let m = args.get(1).copied().unwrap_or(1000);
    let mode = std::env::args().nth(3).unwrap_or_default();
    let dim = 256;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let mut rows = |k: usize| -> Vec<f32> {
        let mut v: Vec<f32> = (0..k * dim)
            .map(|_| rng.random_range(-1.0f32..1.0))
            .collect();
        for r in v.chunks_exact_mut(dim) {
            let s = r.iter().map(|x| x * x).sum::<f32>().sqrt();
            r.iter_mut().for_each(|x| *x /= s);
        }
        v
    };
    let db = rows(n);
    let q = rows(m);
    println!("{}", ndt_cpu::describe());
    if !mode.is_empty() {
        let index = ndt_index::ExactIndex::new(&db, dim)?;
        for _ in 0..20 {
            match mode.as_str() {
                "build" => drop(std::hint::black_box(ndt_index::ExactIndex::new(&db, dim)?)),
                "batch" => drop(std::hint::black_box(index.search(&q, 25)?)),
                "single" => {
                    for qi in q.chunks_exact(dim) {
                        std::hint::black_box(index.search(qi, 25)?);
                    }
                }
                _ => {}
            }
        }
        return Ok(());
    }
    let t = Instant::now();
    let index = ndt_index::ExactIndex::new(&db, dim)?;
    println!("build n={n}: {:.1} ms", t.elapsed().as_secs_f64() * 1e3);
    for _ in 0..5 {
        let t = Instant::now();
        let r = index.search(&q, 25)?;
        let s = t.elapsed().as_secs_f64();
        println!(
            "batch n={n} m={m}: {:.1} ms ({:.1} GOP/s), first hit {:?}",
            s * 1e3,
            2.0 * n as f64 * m as f64 * dim as f64 / s / 1e9,
            r[0][0].index
        );
    }
    for _ in 0..3 {
        let mut times: Vec<f64> = q
            .chunks_exact(dim)
            .take(200)
            .map(|qi| {
                let t = Instant::now();
                let r = index.search(qi, 25);
                let s = t.elapsed().as_secs_f64();
                std::hint::black_box(r.ok());
                s
            })
            .collect();
        times.sort_by(f64::total_cmp);
        println!(
            "single n={n}: median {:.3} ms, best {:.3} ms",
            times[times.len() / 2] * 1e3,
            times[0] * 1e3
        );
    }
    Ok(())
}
