//! `cargo xtask prepare-synthetic`: generates the synthetic city benchmark (ndt-data `synth`) in
//! the Oxford layouts, with a progress bar, and optionally renders the figure.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use ndt_data::synth::{self, LidarKind, Outputs, Progress, SynthConfig};

/// Arguments of `cargo xtask prepare-synthetic`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Preset: tiny (tests), small (the demo), oxford (44 runs, real-benchmark sized).
    #[arg(long, default_value = "small")]
    preset: String,
    /// Seed of every random stream (same seed and preset: byte-identical output).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
    /// Comma-separated outputs: raw, benchmark, dense (default: the preset's).
    #[arg(long, value_delimiter = ',')]
    outputs: Option<Vec<String>>,
    /// Lidar: lms (Oxford LMS-151 push-broom) or velodyne32 (raw output: KITTI sequences).
    #[arg(long, default_value = "lms")]
    lidar: String,
    /// Number of runs (overrides the preset).
    #[arg(long)]
    runs: Option<usize>,
    /// A JSON SynthConfig to use instead of the preset (seed, outputs and lidar flags still apply).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Also render the figure (bird's-eye view, two trajectories, one submap) to this PNG.
    #[arg(long)]
    figure: Option<PathBuf>,
    /// Only render the figure (no benchmark is written).
    #[arg(long)]
    figure_only: bool,
    /// After generating, evaluate the non-learned baselines (ring-height histogram, bird's-eye
    /// occupancy) on the benchmark test sets with the official protocol (every run evaluated).
    #[arg(long)]
    baseline: bool,
    /// Only evaluate the baselines on an existing `--out` folder.
    #[arg(long)]
    baseline_only: bool,
}

fn config(args: &Args) -> anyhow::Result<SynthConfig> {
    let mut cfg = match &args.config {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            serde_json::from_str(&text).with_context(|| format!("parsing {}", p.display()))?
        }
        None => SynthConfig::preset(&args.preset, args.seed)?,
    };
    cfg.seed = args.seed;
    if let Some(list) = &args.outputs {
        let mut o = Outputs {
            raw: false,
            benchmark: false,
            dense: false,
        };
        for name in list {
            match name.trim() {
                "raw" => o.raw = true,
                "benchmark" => o.benchmark = true,
                "dense" => o.dense = true,
                other => anyhow::bail!("unknown output {other:?} (expected raw, benchmark, dense)"),
            }
        }
        cfg.outputs = o;
    }
    cfg.sensor.lidar = match args.lidar.as_str() {
        "lms" => LidarKind::Lms,
        "velodyne32" => LidarKind::Velodyne32,
        other => anyhow::bail!("unknown lidar {other:?} (expected lms or velodyne32)"),
    };
    if let Some(n) = args.runs {
        cfg.runs.n_runs = n;
    }
    cfg.validate()?;
    Ok(cfg)
}

/// Runs `cargo xtask prepare-synthetic`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let cfg = config(&args)?;
    let t0 = Instant::now();
    if args.baseline_only {
        return baseline(&args.out);
    }
    if !args.figure_only {
        let bar = indicatif::ProgressBar::new(cfg.runs.n_runs as u64 * 1000);
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "{elapsed_precise} [{bar:40}] {percent:>3}% {msg}",
            )
            .context("progress style")?
            .progress_chars("=> "),
        );
        let progress = |p: Progress| {
            let (lo, span) = if p.stage == "scans" {
                (0.0, 700.0)
            } else {
                (700.0, 150.0)
            };
            let frac = p.done as f64 / p.total.max(1) as f64;
            let pos = p.run as f64 * 1000.0 + lo + span * frac;
            bar.set_position((pos as u64).max(bar.position()));
            bar.set_message(format!(
                "run {}/{}: {} {}/{}",
                p.run + 1,
                p.n_runs,
                p.stage,
                p.done,
                p.total
            ));
        };
        let summary = synth::generate(&cfg, &args.out, &progress).with_context(|| {
            format!(
                "generating the {} preset in {}",
                cfg.preset,
                args.out.display()
            )
        })?;
        bar.finish_and_clear();
        println!(
            "{:<20} {:>7} {:>10} {:>6} {:>6} {:>7} {:>7}",
            "run", "scans", "points", "train", "test", "dropped", "detour"
        );
        for r in &summary.runs {
            println!(
                "{:<20} {:>7} {:>10} {:>6} {:>6} {:>7} {:>7}",
                r.name, r.scans, r.points, r.train_submaps, r.test_submaps, r.dropped, r.detour
            );
        }
        println!(
            "preset {} seed {}: {} runs, {} scans, {} training + {} test submaps, route {:.0} m, {} city primitives, {:.1} s -> {}",
            cfg.preset,
            cfg.seed,
            summary.runs.len(),
            summary.scans(),
            summary.train_submaps(),
            summary.test_submaps(),
            summary.route_m,
            summary.city_primitives,
            summary.seconds,
            args.out.display()
        );
    }
    if args.baseline && !args.figure_only {
        baseline(&args.out)?;
    }
    if let Some(fig) = &args.figure {
        synth::render_figure(&cfg, fig).with_context(|| format!("rendering {}", fig.display()))?;
        println!(
            "figure -> {} ({:.1} s in all)",
            fig.display(),
            t0.elapsed().as_secs_f64()
        );
    } else if args.figure_only {
        anyhow::bail!("--figure-only needs --figure PATH");
    }
    Ok(())
}

/// Evaluates the non-learned baselines of `ndt_data::synth::baseline` on the test sets
/// (`pointcloud_20m`) of every run under `out/benchmark_datasets/oxford`, official protocol.
fn baseline(out: &std::path::Path) -> anyhow::Result<()> {
    use ndt_data::sets::Place;
    use rayon::prelude::*;
    let t0 = Instant::now();
    let root = out.join("benchmark_datasets");
    let oxford = root.join("oxford");
    let mut names: Vec<String> = std::fs::read_dir(&oxford)
        .with_context(|| format!("reading {}", oxford.display()))?
        .filter_map(|e| e.ok())
        .filter(|e| e.path().is_dir())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    let mut runs = Vec::new();
    for run in &names {
        let csv = oxford.join(run).join(synth::TEST_CSV);
        let text =
            std::fs::read_to_string(&csv).with_context(|| format!("reading {}", csv.display()))?;
        let mut places = Vec::new();
        for (i, line) in text.lines().enumerate().skip(1) {
            let f: Vec<&str> = line.split(',').collect();
            anyhow::ensure!(
                f.len() == 3,
                "{}:{}: expected 3 fields",
                csv.display(),
                i + 1
            );
            places.push(Place {
                file: format!("oxford/{run}/{}/{}.bin", synth::TEST_DIR, f[0]),
                northing: f[1].parse()?,
                easting: f[2].parse()?,
            });
        }
        runs.push(ndt_data::oxford::RunPlaces {
            run: run.clone(),
            places,
        });
    }
    let sets = ndt_data::oxford::eval_sets(&runs, &ndt_data::oxford::EvalOptions::default());
    let files: Vec<&Place> = runs.iter().flat_map(|r| r.places.iter()).collect();
    let clouds: Vec<ndt_core::Cloud> = files
        .par_iter()
        .map(|p| {
            let path = root.join(&p.file);
            ndt_data::cloud_io::read_pointnetvlad_bin(&path)
        })
        .collect::<Result<_, _>>()?;
    let index: std::collections::BTreeMap<&str, usize> = files
        .iter()
        .enumerate()
        .map(|(i, p)| (p.file.as_str(), i))
        .collect();
    type Describe = fn(&ndt_core::Cloud) -> Vec<f32>;
    let methods: [(&str, Describe); 2] = [
        ("ring-height histogram (20x8)", |p| {
            synth::baseline::ring_height_descriptor(p.points(), 20, 8)
        }),
        ("bird's-eye occupancy (32x32)", |p| {
            synth::baseline::bev_occupancy_descriptor(p.points(), 32)
        }),
    ];
    let n_queries: usize = sets.queries.iter().map(Vec::len).sum();
    println!(
        "baseline: {} runs, {} database submaps, {} queries inside the test regions",
        sets.databases.len(),
        files.len(),
        n_queries
    );
    for (name, describe) in methods {
        let desc: Vec<Vec<f32>> = clouds.par_iter().map(describe).collect();
        let dim = desc.first().map_or(0, Vec::len);
        let matrix = |places: Vec<&Place>| -> anyhow::Result<ndt_index::Descriptors> {
            let mut flat = Vec::with_capacity(places.len() * dim);
            for p in places {
                flat.extend_from_slice(&desc[index[p.file.as_str()]]);
            }
            Ok(ndt_index::Descriptors::from_vec(flat, dim, name)?)
        };
        let database = sets
            .databases
            .iter()
            .map(|d| matrix(d.iter().collect()))
            .collect::<anyhow::Result<Vec<_>>>()?;
        let queries = sets
            .queries
            .iter()
            .map(|q| matrix(q.iter().map(|e| &e.place).collect()))
            .collect::<anyhow::Result<Vec<_>>>()?;
        let results = ndt_eval::evaluate(&sets, &ndt_eval::RunDescriptors { database, queries })?;
        println!(
            "baseline {name}: average Recall@1 {:.2}%, Recall@1% {:.2}%",
            results
                .average_recall_at_n
                .first()
                .copied()
                .unwrap_or(f64::NAN),
            results.average_recall_at_1_percent
        );
    }
    println!("baseline evaluated in {:.1} s", t0.elapsed().as_secs_f64());
    Ok(())
}
