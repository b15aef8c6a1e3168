//! NDT cells from points: the sampling filter G (single-threaded, as the paper's 0.03 s is per
//! submap) on a 50k-point urban submap in metres and on a PointNetVLAD-style 4096-point cloud,
//! plus the classic voxel-grid NDT.
//!
//! `cargo bench -p ndt-benches --bench cells`

use criterion::{Criterion, criterion_group, criterion_main};
use ndt_benches::{pointnetvlad_cloud, urban_submap};
use ndt_core::voxel_ndt;
use ndt_sample::{RadiusSearch, SamplerConfig, sample_cells, sample_many};

fn cells(c: &mut Criterion) {
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("thread pool");
    let urban = urban_submap(1);
    let pnv = pointnetvlad_cloud(1);
    let mut g = c.benchmark_group("cells");
    g.sample_size(50);
    one.install(|| {
        g.bench_function("sample_cells/urban_50k/2000/1thread", |b| {
            b.iter(|| sample_cells(&urban, &SamplerConfig::paper()).expect("samples"))
        });
        let tree = SamplerConfig {
            radius_search: RadiusSearch::KdTree,
            ..SamplerConfig::paper()
        };
        g.bench_function("sample_cells/urban_50k/2000/1thread/kiddo", |b| {
            b.iter(|| sample_cells(&urban, &tree).expect("samples"))
        });
        g.bench_function("sample_cells/pointnetvlad_4096/2000/1thread", |b| {
            b.iter(|| sample_cells(&pnv, &SamplerConfig::pointnetvlad()).expect("samples"))
        });
        g.bench_function("voxel_ndt/urban_50k/0.8m/1thread", |b| {
            b.iter(|| voxel_ndt(&urban, 0.8, 5).expect("cells"))
        });
    });
    // Throughput across clouds on all cores (rayon's global pool).
    let many: Vec<_> = (0..16).map(urban_submap).collect();
    g.sample_size(10);
    g.bench_function("sample_many/16_urban_50k/all_threads", |b| {
        b.iter(|| sample_many(&many, &SamplerConfig::paper()))
    });
    g.finish();
}

criterion_group!(benches, cells);
criterion_main!(benches);
