//! Exact top-25 retrieval over 10k and 100k 256-d descriptors (unit-norm Gaussian rows, ChaCha8
//! seed 42): a batch of 1,000 queries and single queries, through [`DescriptorDb::search`] (the
//! database keeps its screening copy: norms and 8-bit codes) and the one-shot
//! `ndt_index::search_exact` (which builds that copy per call); the KD-tree backend at 10k
//! (100 queries) for comparison. Prints `ndt_cpu::describe()` first: run with `NDT_ISA=avx2` or
//! `NDT_ISA=portable` to time the lower kernels.
//!
//! `cargo bench -p ndt-benches --bench search`
//!
//! The same data is written once to `$NDT_SEARCH_BENCH_DIR` (default `/tmp/ndt-search-bench`) as
//! `database.npy` ([100000, 256] f32) and `queries.npy` ([1000, 256] f32), so
//! `benches/faiss_search.py` times faiss `IndexFlatL2` on identical inputs.

use std::path::PathBuf;

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use ndt_index::{Backend, DescriptorDb, Descriptors, PlaceMeta, search_exact};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const DIM: usize = 256;
const N_QUERIES: usize = 1000;
const K: usize = 25;
const SIZES: [usize; 2] = [10_000, 100_000];

/// `n` unit-norm rows of `DIM` Box-Muller normals.
fn unit_rows(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
    let mut v = Vec::with_capacity(n * DIM);
    for _ in 0..n {
        let row: Vec<f32> = (0..DIM)
            .map(|_| {
                let u1: f32 = rng.random::<f32>().max(1e-30);
                let u2: f32 = rng.random();
                (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
            })
            .collect();
        let norm = row.iter().map(|x| x * x).sum::<f32>().sqrt().max(1e-30);
        v.extend(row.iter().map(|x| x / norm));
    }
    v
}

fn dump(db: &[f32], queries: &[f32]) {
    let dir = std::env::var_os("NDT_SEARCH_BENCH_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("/tmp/ndt-search-bench"));
    let db_path = dir.join("database.npy");
    if db_path.exists() {
        return;
    }
    let write = |data: &[f32], name: &str| {
        let d = Descriptors::from_vec(data.to_vec(), DIM, name).expect("finite rows");
        d.write_npy(&dir.join(name)).expect("write bench data");
    };
    write(queries, "queries.npy");
    write(db, "database.npy");
}

fn places(n: usize) -> Vec<PlaceMeta> {
    (0..n)
        .map(|i| PlaceMeta {
            run: "r".into(),
            file: i.to_string(),
            timestamp: ndt_index::Timestamp::UNKNOWN,
            position: ndt_index::Position::default(),
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    eprintln!("search bench: {}", ndt_cpu::describe());
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let queries = unit_rows(&mut rng, N_QUERIES);
    let db = unit_rows(&mut rng, SIZES[1]);
    dump(&db, &queries);
    let q_all = Descriptors::from_vec(queries.clone(), DIM, "q").expect("finite");
    let singles: Vec<Descriptors> = queries
        .chunks_exact(DIM)
        .map(|q| Descriptors::from_vec(q.to_vec(), DIM, "q").expect("finite"))
        .collect();
    let mut g = c.benchmark_group("search_top25_256d");
    g.sample_size(10)
        .warm_up_time(std::time::Duration::from_secs(1))
        .measurement_time(std::time::Duration::from_secs(8));
    for n in SIZES {
        let sub = &db[..n * DIM];
        let kept = DescriptorDb::from_parts(
            Descriptors::from_vec(sub.to_vec(), DIM, "db").expect("finite"),
            places(n),
        )
        .expect("rows match");
        g.bench_with_input(BenchmarkId::new("batch_1000q_db", n), &n, |b, _| {
            b.iter(|| kept.search(&q_all, K, Backend::Exact).expect("search"))
        });
        g.bench_with_input(BenchmarkId::new("batch_1000q_one_shot", n), &n, |b, _| {
            b.iter(|| search_exact(sub, &queries, DIM, K))
        });
        let mut i = 0;
        g.bench_with_input(BenchmarkId::new("single_query_db", n), &n, |b, _| {
            b.iter(|| {
                i = (i + 1) % singles.len();
                kept.search(&singles[i], K, Backend::Exact).expect("search")
            })
        });
    }
    let n = SIZES[0];
    let kd = DescriptorDb::from_parts(
        Descriptors::from_vec(db[..n * DIM].to_vec(), DIM, "db").expect("finite"),
        places(n),
    )
    .expect("rows match");
    // 100 queries: at 256-d the KD-tree is ~100x slower than the scan (see checkpoint.md).
    let q = Descriptors::from_vec(queries[..100 * DIM].to_vec(), DIM, "q").expect("finite");
    kd.search(&q, K, Backend::KdTree).expect("build once");
    g.measurement_time(std::time::Duration::from_secs(20));
    g.bench_with_input(BenchmarkId::new("kdtree_100q", n), &n, |b, _| {
        b.iter(|| kd.search(&q, K, Backend::KdTree).expect("search"))
    });
    g.finish();
}

// Criterion's plot backend panics on machines without system fonts; the numbers are what
// matter here, so plots are off (the HTML report still lists every estimate).
criterion_group! {
    name = benches;
    config = Criterion::default().without_plots();
    targets = bench
}
criterion_main!(benches);
