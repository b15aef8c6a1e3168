//! `cargo xtask bench`: the end-to-end benchmark, written as JSON and CSV so runs can be
//! compared between commits.
//!
//! ```text
//! cargo xtask bench [--out FILE.json] [--quick]
//! ```
//!
//! Stages (all on the CPU, random network weights, synthetic inputs):
//! - `cells`: a 50k-point urban submap (`ndt_benches::urban_submap`) to the paper's 2000 cells
//!   (`SamplerConfig::paper`): median latency on one thread, median latency with all threads,
//!   and throughput over N different submaps with all threads (one submap per task); one
//!   million-point cloud (`ndt_benches::tiled_urban(20, 1_000_000)`) with all threads, held to
//!   [`MILLION_POINT_BUDGET_S`] (the run fails after writing its report if it takes longer).
//! - `network`: one eval forward per cloud (batch 1, and batch 8 divided by 8) for the `paper`
//!   and `small` configs, cells from the sampler.
//! - `search`: exact top-25 over 10k and 100k unit-length 256-d random descriptors, 1000 queries
//!   in one batch (per-query time) and single-query latency.
//! - `locate`: cells + paper network + top-25 search for one submap against a 10k-place database
//!   (what `ndt locate` does after reading the file), split per stage.
//!
//! Output: `--out` (default `target/bench/bench.json`) and the same path with `.csv`: the commit
//! (`git rev-parse HEAD`), date (UTC), machine (nproc, CPU model, load average at start and end)
//! and one row per measurement (`name`, `value`, `unit`). Medians of several repetitions after a
//! warm-up; `--quick` uses fewer repetitions and submaps (a smoke run, not for comparisons).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use ndt_benches::{tiled_urban, urban_submap};
use ndt_core::Cloud;
use ndt_index::{DescriptorDb, Descriptors, ExactIndex, PlaceMeta};
use ndt_net::{CellBatch, FrozenNet, NdtTransformer, NetConfig};
use ndt_pipeline::Localiser;
use ndt_sample::{SamplerConfig, sample_cells};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::Serialize;

/// Arguments of `cargo xtask bench`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Results JSON (a CSV with the same stem is written beside it).
    #[arg(
        long,
        value_name = "FILE.json",
        default_value = "target/bench/bench.json"
    )]
    pub out: PathBuf,
    /// Fewer repetitions and submaps: a quick smoke run.
    #[arg(long)]
    pub quick: bool,
}

/// Wall-clock budget of the million-point cloud to 2000 cells with all threads, seconds: a step
/// that is not linear in the points shows here (the test of the same cloud checks the work
/// counts and exactness, not time).
pub const MILLION_POINT_BUDGET_S: f64 = 20.0;

/// One measurement.
#[derive(Debug, Clone, Serialize)]
struct Row {
    name: String,
    value: f64,
    unit: &'static str,
}

/// The whole report.
#[derive(Debug, Serialize)]
struct Report {
    commit: Option<String>,
    date_utc: String,
    quick: bool,
    machine: Machine,
    results: Vec<Row>,
}

#[derive(Debug, Serialize)]
struct Machine {
    nproc: usize,
    cpu_model: Option<String>,
    /// The kernel level every SIMD path ran (`ndt_cpu::describe`; `NDT_ISA` lowers it).
    isa: String,
    load_average_start: Option<String>,
    load_average_end: Option<String>,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n == 0 {
        f64::NAN
    } else if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Median milliseconds of `reps` calls of `f` after one warm-up call.
fn time_ms<T>(reps: usize, mut f: impl FnMut() -> Result<T>) -> Result<f64> {
    f()?;
    let mut v = Vec::with_capacity(reps);
    for _ in 0..reps {
        let t = Instant::now();
        std::hint::black_box(f()?);
        v.push(t.elapsed().as_secs_f64() * 1e3);
    }
    Ok(median(v))
}

fn pool(threads: usize) -> Result<rayon::ThreadPool> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .context("building a rayon pool")
}

fn commit() -> Option<String> {
    let out = std::process::Command::new("git")
        .args(["rev-parse", "HEAD"])
        .output()
        .ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

fn cpu_model() -> Option<String> {
    let info = std::fs::read_to_string("/proc/cpuinfo").ok()?;
    info.lines()
        .find(|l| l.starts_with("model name"))
        .and_then(|l| l.split_once(':'))
        .map(|(_, v)| v.trim().to_string())
}

fn load_average() -> Option<String> {
    let s = std::fs::read_to_string("/proc/loadavg").ok()?;
    Some(s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
}

fn date_utc() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs() as i64)
        .unwrap_or(0);
    format_utc(secs)
}

/// `YYYY-MM-DDTHH:MM:SSZ` of Unix seconds.
fn format_utc(secs: i64) -> String {
    let (y, m, d) = ndt_synth::civil_from_days(secs.div_euclid(86_400));
    let s = secs.rem_euclid(86_400);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z",
        s / 3600,
        s / 60 % 60,
        s % 60
    )
}

/// The network's `[n_cells, 12]` f32 rows of a cloud.
fn cell_batch(cloud: &Cloud, n_cells: usize, clouds: usize) -> Result<CellBatch> {
    let mut cfg = SamplerConfig::paper();
    cfg.n_cells = n_cells;
    let sampled = sample_cells(cloud, &cfg)?;
    let mut batch = CellBatch::with_capacity(n_cells, clouds);
    for _ in 0..clouds {
        batch.push(&sampled.cells)?;
    }
    Ok(batch)
}

/// `n` unit-length `dim`-d random rows (NetVLAD descriptors are L2-normalised).
fn random_descriptors(n: usize, dim: usize, seed: u64) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut v = Vec::with_capacity(n * dim);
    for _ in 0..n {
        let row: Vec<f32> = (0..dim).map(|_| rng.random::<f32>() - 0.5).collect();
        let norm = row.iter().map(|x| x * x).sum::<f32>().sqrt().max(1e-12);
        v.extend(row.iter().map(|x| x / norm));
    }
    v
}

struct Bench {
    rows: Vec<Row>,
}

impl Bench {
    fn push(&mut self, name: &str, value: f64, unit: &'static str) {
        eprintln!("  {name:<44} {value:>12.3} {unit}");
        self.rows.push(Row {
            name: name.to_string(),
            value,
            unit,
        });
    }
}

/// Runs `cargo xtask bench`.
pub fn run(args: Args) -> Result<()> {
    // The CSV goes beside the JSON: an --out that is already the CSV path would be overwritten.
    if args.out.with_extension("csv") == args.out {
        anyhow::bail!(
            "--out {}: the CSV is written to the same path with `.csv`; give a .json path",
            args.out.display()
        );
    }
    let nproc = std::thread::available_parallelism().map_or(1, |n| n.get());
    let load_start = load_average();
    let (reps, n_submaps) = if args.quick { (2, 2) } else { (7, 8) };
    eprintln!(
        "cargo xtask bench: {nproc} threads, load average {}; {}",
        load_start.as_deref().unwrap_or("?"),
        ndt_cpu::describe()
    );
    let mut b = Bench { rows: Vec::new() };

    // Cells.
    let submaps: Vec<Cloud> = (0..n_submaps as u64).map(urban_submap).collect();
    let paper = SamplerConfig::paper();
    b.push("cells/points_per_submap", submaps[0].len() as f64, "points");
    let one = pool(1)?;
    let ms = one.install(|| time_ms(reps, || Ok(sample_cells(&submaps[0], &paper)?)))?;
    b.push("cells/latency_1_thread", ms, "ms");
    let all = pool(nproc)?;
    let ms = all.install(|| time_ms(reps, || Ok(sample_cells(&submaps[0], &paper)?)))?;
    b.push(&format!("cells/latency_{nproc}_threads"), ms, "ms");
    let ms = all.install(|| {
        time_ms(reps.min(3), || {
            submaps
                .par_iter()
                .map(|c| Ok(sample_cells(c, &paper)?))
                .collect::<Result<Vec<_>>>()
        })
    })?;
    b.push(
        &format!("cells/per_submap_{nproc}_threads_over_{n_submaps}"),
        ms / n_submaps as f64,
        "ms",
    );
    let million = tiled_urban(20, 1_000_000);
    let ms = all.install(|| time_ms(reps.min(2), || Ok(sample_cells(&million, &paper)?)))?;
    b.push(&format!("cells/million_points_{nproc}_threads"), ms, "ms");
    let mut over_budget = Vec::new();
    if ms > MILLION_POINT_BUDGET_S * 1e3 {
        over_budget.push(format!(
            "one million points to 2000 cells took {:.1} s, over the {MILLION_POINT_BUDGET_S} s budget",
            ms / 1e3
        ));
    }

    // Network.
    let device = candle_core::Device::Cpu;
    let mut paper_net = None;
    for (name, cfg) in [("paper", NetConfig::paper()), ("small", NetConfig::small())] {
        // The inference model: weights packed once for this CPU's kernels.
        let net = FrozenNet::new(&NdtTransformer::new(cfg.clone(), &device)?)?;
        let one = cell_batch(&submaps[0], cfg.n_cells, 1)?;
        let ms = time_ms(reps, || Ok(net.describe(&one)?))?;
        b.push(&format!("network/{name}/batch_1_per_cloud"), ms, "ms");
        let batch = cell_batch(&submaps[0], cfg.n_cells, 8)?;
        let ms = time_ms(reps.min(3), || Ok(net.describe(&batch)?))?;
        b.push(&format!("network/{name}/batch_8_per_cloud"), ms / 8.0, "ms");
        if name == "paper" {
            paper_net = Some(net);
        }
    }
    let paper_net = paper_net.context("paper network")?;

    // Search.
    let dim = 256;
    let k = 25;
    let n_queries = 1000;
    let queries = random_descriptors(n_queries, dim, 1);
    let mut db_10k = Vec::new();
    for n in [10_000usize, 100_000] {
        let db = random_descriptors(n, dim, 2);
        // The database keeps its screening copy (norms, 8-bit codes), as `DescriptorDb` does.
        let index = ExactIndex::new(&db, dim)?;
        let ms = time_ms(reps.min(3), || Ok(index.search(&queries, k)?))?;
        b.push(
            &format!("search/top{k}_{}k_batch_{n_queries}_per_query", n / 1000),
            ms / n_queries as f64,
            "ms",
        );
        let mut i = 0;
        let ms = time_ms(reps * 3, || {
            i = (i + 1) % n_queries;
            Ok(index.search(&queries[i * dim..(i + 1) * dim], k)?)
        })?;
        b.push(
            &format!("search/top{k}_{}k_single_query", n / 1000),
            ms,
            "ms",
        );
        if n == 10_000 {
            db_10k = db;
        }
    }

    // Locate: cells + network + search, one submap against 10k places (what `ndt locate`
    // does after reading the file: the pipeline's `Localiser`).
    let localiser = Localiser::with_base_sampler(paper_net, SamplerConfig::paper())?;
    let places = (0..10_000)
        .map(|i| PlaceMeta {
            run: "bench".into(),
            file: format!("{i}.bin"),
            timestamp: ndt_index::Timestamp::from_micros(i),
            position: ndt_index::Position::new(i as f64, 0.0),
        })
        .collect();
    let db = DescriptorDb::from_parts(Descriptors::from_vec(db_10k, dim, "bench")?, places)?;
    let (mut c_ms, mut n_ms, mut s_ms, mut t_ms) = (vec![], vec![], vec![], vec![]);
    for r in 0..=reps {
        let cloud = &submaps[r % submaps.len()];
        let t0 = Instant::now();
        let cells = localiser.cells(cloud)?;
        let t1 = Instant::now();
        let d = localiser.describe_one(&cells)?;
        let t2 = Instant::now();
        let hits = localiser.search(&db, &d, k, None)?;
        let t3 = Instant::now();
        std::hint::black_box(hits);
        if r > 0 {
            c_ms.push((t1 - t0).as_secs_f64() * 1e3);
            n_ms.push((t2 - t1).as_secs_f64() * 1e3);
            s_ms.push((t3 - t2).as_secs_f64() * 1e3);
            t_ms.push((t3 - t0).as_secs_f64() * 1e3);
        }
    }
    b.push("locate/10k/cells", median(c_ms), "ms");
    b.push("locate/10k/network", median(n_ms), "ms");
    b.push("locate/10k/search", median(s_ms), "ms");
    b.push("locate/10k/total", median(t_ms), "ms");

    let report = Report {
        commit: commit(),
        date_utc: date_utc(),
        quick: args.quick,
        machine: Machine {
            nproc,
            cpu_model: cpu_model(),
            isa: ndt_cpu::describe(),
            load_average_start: load_start,
            load_average_end: load_average(),
        },
        results: b.rows,
    };
    let json = serde_json::to_string_pretty(&report)?;
    ndt_fs::write(&args.out, format!("{json}\n").as_bytes())?;
    let csv_path = args.out.with_extension("csv");
    let mut csv = String::from("commit,date_utc,quick,nproc,name,value,unit\n");
    for r in &report.results {
        csv.push_str(&format!(
            "{},{},{},{},{},{},{}\n",
            report.commit.as_deref().unwrap_or(""),
            report.date_utc,
            report.quick,
            nproc,
            r.name,
            r.value,
            r.unit
        ));
    }
    ndt_fs::write(&csv_path, csv.as_bytes())?;
    eprintln!(
        "wrote {} and {} (load average at the end {})",
        args.out.display(),
        csv_path.display(),
        report.machine.load_average_end.as_deref().unwrap_or("?")
    );
    anyhow::ensure!(over_budget.is_empty(), "{}", over_budget.join("; "));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_and_dates() {
        assert_eq!(median(vec![3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(vec![4.0, 1.0, 3.0, 2.0]), 2.5);
        assert!(median(vec![]).is_nan());
        assert_eq!(format_utc(0), "1970-01-01T00:00:00Z");
        // 2000-03-01 is day 11017 (after the leap day of 2000).
        assert_eq!(format_utc(11_017 * 86_400 + 3_723), "2000-03-01T01:02:03Z");
    }

    #[test]
    fn random_descriptors_are_unit_rows() {
        let v = random_descriptors(5, 16, 3);
        assert_eq!(v.len(), 80);
        for row in v.chunks_exact(16) {
            let n: f32 = row.iter().map(|x| x * x).sum();
            assert!((n - 1.0).abs() < 1e-5);
        }
        assert_eq!(v, random_descriptors(5, 16, 3));
    }
}
