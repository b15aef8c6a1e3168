//! Where the time of `sample_cells` goes, on the bench fixtures (single-threaded by default).
//!
//! `cargo run --release -p ndt-sample --example profile -- [urban [SEED]|urban-kd|pointnetvlad|big N|checksum] [threads]`

#[path = "../../../benches/lib.rs"]
#[allow(dead_code)]
mod fixtures;

use std::time::Instant;

use ndt_core::Cloud;
use ndt_sample::{SamplerConfig, StageTimes, sample_cells_timed};

/// CPU time of the calling thread (excludes the time other processes hold the core, so the
/// figure stays meaningful on a loaded machine).
fn thread_cpu_s() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid timespec to write.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 + 1e-9 * ts.tv_nsec as f64
}

fn report(name: &str, cloud: &Cloud, config: &SamplerConfig, reps: usize) {
    let mut best: Option<StageTimes> = None;
    let mut last = None;
    let (mut wall, mut cpu) = (Vec::with_capacity(reps), Vec::with_capacity(reps));
    for _ in 0..reps {
        let (t0, c0) = (Instant::now(), thread_cpu_s());
        let (s, t) = sample_cells_timed(cloud, config).expect("fixture samples");
        cpu.push(thread_cpu_s() - c0);
        wall.push(t0.elapsed().as_secs_f64());
        if best.is_none_or(|b| t.total() < b.total()) {
            best = Some(t);
        }
        last = Some(s);
    }
    let summary = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        (1e3 * v[0], 1e3 * v[v.len() / 2])
    };
    let ((wall_min, wall_med), (cpu_min, cpu_med)) = (summary(&mut wall), summary(&mut cpu));
    let (s, t) = (last.expect("reps >= 1"), best.expect("reps >= 1"));
    let ms = |d: std::time::Duration| d.as_secs_f64() * 1e3;
    println!(
        "{name}: {} points -> {} cells (seeds {}, usable {}, voxel {:.4}, passes {}, in window {})",
        cloud.len(),
        s.cells.len(),
        s.n_seeds,
        s.n_usable,
        s.voxel_size_m,
        s.voxel_iterations,
        s.seeds_in_window
    );
    println!(
        "  best of {reps}: total {:.3} ms = tree {:.3} + downsample {:.3} + estimate {:.3} + regularise {:.3} + prune {:.3}",
        ms(t.total()),
        ms(t.tree),
        ms(t.downsample),
        ms(t.estimate),
        ms(t.regularise),
        ms(t.prune)
    );
    println!(
        "  per call: wall min {wall_min:.3} ms, median {wall_med:.3} ms; thread CPU min {cpu_min:.3} ms, median {cpu_med:.3} ms ({})",
        ndt_cpu::describe()
    );
    let mut n: Vec<u32> = s.cells.iter().map(|c| c.n_points).collect();
    n.sort_unstable();
    println!(
        "  points per cell: min {} median {} max {}",
        n[0],
        n[n.len() / 2],
        n[n.len() - 1]
    );
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let what = args.first().map_or("urban", String::as_str);
    let threads: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(1);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("pool");
    pool.install(|| match what {
        "pointnetvlad" => report(
            "pointnetvlad",
            &fixtures::pointnetvlad_cloud(1),
            &SamplerConfig::pointnetvlad(),
            50,
        ),
        "radii" => {
            for seed in 0..3 {
                let cloud = fixtures::pointnetvlad_cloud(seed);
                for r in [0.035, 0.05, 0.07, 0.1] {
                    let c = SamplerConfig {
                        radius: r,
                        max_retries: 0,
                        ..SamplerConfig::pointnetvlad()
                    };
                    match ndt_sample::sample_cells(&cloud, &c) {
                        Ok(s) => {
                            let mut n: Vec<u32> = s.cells.iter().map(|c| c.n_points).collect();
                            n.sort_unstable();
                            println!(
                                "seed {seed} r {r}: usable {}/{} median {} p10 {}",
                                s.n_usable,
                                s.n_seeds,
                                n[n.len() / 2],
                                n[n.len() / 10]
                            );
                        }
                        Err(e) => println!("seed {seed} r {r}: {e}"),
                    }
                }
            }
        }
        "checksum" => checksum(),
        "urban-kd" => report(
            "urban (kiddo)",
            &fixtures::urban_submap(1),
            &SamplerConfig {
                radius_search: ndt_sample::RadiusSearch::KdTree,
                ..SamplerConfig::paper()
            },
            reps(),
        ),
        "big" => {
            let n: usize = args
                .get(1)
                .and_then(|s| s.parse().ok())
                .unwrap_or(10_000_000);
            let t0 = Instant::now();
            let cloud = big_cloud(n);
            println!(
                "generated {n} points in {:.2} s",
                t0.elapsed().as_secs_f64()
            );
            report("big", &cloud, &SamplerConfig::paper(), 1)
        }
        _ => {
            // `urban SEED`: the bench fixture of that seed (`cargo xtask bench` times seed 0).
            let seed: u64 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(1);
            report(
                &format!("urban {seed}"),
                &fixtures::urban_submap(seed),
                &SamplerConfig::paper(),
                reps(),
            )
        }
    });
}

/// FNV-1a of every output bit (cells, seeds, voxel size, counts) on several fixtures and configs,
/// to check that a speed change keeps the output identical.
fn checksum() {
    let kd = SamplerConfig {
        radius_search: ndt_sample::RadiusSearch::KdTree,
        ..SamplerConfig::paper()
    };
    let mut runs: Vec<(String, Cloud, SamplerConfig)> = Vec::new();
    for seed in [1, 3, 5, 7] {
        runs.push((
            format!("urban {seed}"),
            fixtures::urban_submap(seed),
            SamplerConfig::paper(),
        ));
    }
    runs.push(("urban 5 kd".into(), fixtures::urban_submap(5), kd));
    for seed in 0..3 {
        runs.push((
            format!("pnv {seed}"),
            fixtures::pointnetvlad_cloud(seed),
            SamplerConfig::pointnetvlad(),
        ));
    }
    runs.push((
        "big 1M".into(),
        big_cloud(1_000_000),
        SamplerConfig::paper(),
    ));
    for (name, cloud, config) in &runs {
        let s = ndt_sample::sample_cells(cloud, config).expect("fixture samples");
        let mut h = 0xcbf2_9ce4_8422_2325u64;
        let mut eat = |v: u64| {
            for b in v.to_le_bytes() {
                h = (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
            }
        };
        for c in &s.cells {
            c.to_row12().iter().for_each(|v| eat(v.to_bits()));
            eat(u64::from(c.n_points));
        }
        s.seeds
            .iter()
            .for_each(|p| p.iter().for_each(|v| eat(v.to_bits())));
        eat(s.voxel_size_m.to_bits());
        eat(s.n_seeds as u64);
        eat(s.n_usable as u64);
        println!(
            "{name}: {h:016x} (voxel {:.5}, seeds {}, usable {}, passes {})",
            s.voxel_size_m, s.n_seeds, s.n_usable, s.voxel_iterations
        );
    }
}

/// Repetitions of the urban run: `PROFILE_REPS` (default 50).
fn reps() -> usize {
    std::env::var("PROFILE_REPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(50)
        .max(1)
}

/// Tiles urban submaps along the street until `n` points.
fn big_cloud(n: usize) -> Cloud {
    let mut pts = Vec::with_capacity(n);
    let mut tile = 0u64;
    while pts.len() < n {
        let c = fixtures::urban_submap(tile);
        let dx = 20.0 * tile as f64;
        pts.extend(
            c.points()
                .iter()
                .take(n - pts.len())
                .map(|p| ndt_core::nalgebra::Point3::new(p.x + dx, p.y, p.z)),
        );
        tile += 1;
    }
    Cloud::new(pts).expect("finite")
}
