//! NDT cells from points: the sampling filter G (single-threaded, as the paper's 0.03 s is per
//! submap) on a 50k-point urban submap in metres and on a PointNetVLAD-style 4096-point cloud,
//! plus the classic voxel-grid NDT, the throughput across clouds on all cores and one
//! million-point cloud. The reusable
//! `Sampler` runs once per SIMD level this CPU has (`.../portable`, `.../avx2`, `.../avx512`;
//! the same cells at every level), the other cases at the process's level (`NDT_ISA` lowers it).
//!
//! `cargo bench -p ndt-benches --bench cells`

use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::{Criterion, criterion_group, criterion_main};
use ndt_benches::{pointnetvlad_cloud, tiled_urban, urban_submap};
use ndt_core::voxel_ndt;
use ndt_sample::{Isa, RadiusSearch, Sampler, SamplerConfig, sample_cells, sample_many};
use rayon::ThreadPool;

/// Times `iters` calls of `f` on the one-thread pool (timing inside the pool, so the hand-off to
/// the pool is not measured; rayon work inside `f` stays on that one thread).
fn on_one_thread<T>(pool: &ThreadPool, iters: u64, f: impl Fn() -> T + Send + Sync) -> Duration {
    pool.install(|| {
        let t0 = Instant::now();
        for _ in 0..iters {
            black_box(f());
        }
        t0.elapsed()
    })
}

fn cells(c: &mut Criterion) {
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("thread pool");
    let urban = urban_submap(1);
    let pnv = pointnetvlad_cloud(1);
    let paper = SamplerConfig::paper();
    let tree = SamplerConfig {
        radius_search: RadiusSearch::KdTree,
        ..SamplerConfig::paper()
    };
    let pnv_config = SamplerConfig::pointnetvlad();
    let mut g = c.benchmark_group("cells");
    g.sample_size(50);
    g.bench_function("sample_cells/urban_50k/2000/1thread", |b| {
        b.iter_custom(|n| on_one_thread(&one, n, || sample_cells(&urban, &paper).expect("samples")))
    });
    // The same conversion with an explicit reusable `Sampler` (what `sample_cells` does with its
    // per-thread scratch buffers), at every SIMD level this CPU runs.
    let mut sampler = Sampler::new(paper.clone()).expect("valid config");
    g.bench_function("sampler/urban_50k/2000/1thread", |b| {
        b.iter_custom(|n| {
            one.install(|| {
                let t0 = Instant::now();
                for _ in 0..n {
                    black_box(sampler.sample(&urban).expect("samples"));
                }
                t0.elapsed()
            })
        })
    });
    for isa in Isa::ALL {
        let mut sampler = Sampler::with_isa(paper.clone(), isa).expect("valid config");
        if sampler.isa() != isa {
            continue; // a level this CPU lacks (the sampler capped it)
        }
        g.bench_function(format!("sampler/urban_50k/2000/1thread/{isa}"), |b| {
            b.iter_custom(|n| {
                one.install(|| {
                    let t0 = Instant::now();
                    for _ in 0..n {
                        black_box(sampler.sample(&urban).expect("samples"));
                    }
                    t0.elapsed()
                })
            })
        });
    }
    g.bench_function("sample_cells/urban_50k/2000/1thread/kiddo", |b| {
        b.iter_custom(|n| on_one_thread(&one, n, || sample_cells(&urban, &tree).expect("samples")))
    });
    g.bench_function("sample_cells/pointnetvlad_4096/2000/1thread", |b| {
        b.iter_custom(|n| {
            on_one_thread(&one, n, || {
                sample_cells(&pnv, &pnv_config).expect("samples")
            })
        })
    });
    g.bench_function("voxel_ndt/urban_50k/0.8m/1thread", |b| {
        b.iter_custom(|n| on_one_thread(&one, n, || voxel_ndt(&urban, 0.8, 5).expect("cells")))
    });
    // Throughput across clouds on all cores (rayon's global pool).
    let many: Vec<_> = (0..16).map(urban_submap).collect();
    g.sample_size(10);
    g.bench_function("sample_many/16_urban_50k/all_threads", |b| {
        b.iter(|| sample_many(&many, &paper))
    });
    // One million points (20 tiled submaps over 400 m) on all cores: the wall-clock side of
    // `million_point_cloud_is_linear_and_exact` (`cargo xtask bench` holds it to 20 s).
    let million = tiled_urban(20, 1_000_000);
    g.bench_function("sample_cells/tiled_urban_1M/2000/all_threads", |b| {
        b.iter(|| sample_cells(&million, &paper).expect("samples"))
    });
    g.finish();
}

// Criterion's plot backend panics on machines without system fonts; the numbers are what
// matter here, so plots are off (the HTML report still lists every estimate).
criterion_group! {
    name = benches;
    config = Criterion::default().without_plots();
    targets = cells
}
criterion_main!(benches);
