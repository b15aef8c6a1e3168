//! `ndt synth` and `cargo xtask prepare-synthetic`: generates the synthetic city benchmark
//! (`ndt_synth`) with a progress bar, optionally renders its figure and evaluates the
//! non-learned baselines.
//!
//! ```text
//! ndt synth --out DIR [--preset tiny|small|oxford|oxford-eval] [--seed 0] [--outputs raw,benchmark,dense]
//!           [--lidar lms|velodyne32] [--runs N] [--config SYNTH.json] [--figure PNG]
//!           [--figure-only] [--baseline] [--baseline-only]
//! ```
//!
//! Outputs (`ndt_synth` documents the layouts): `benchmark` = the PointNetVLAD/Oxford
//! benchmark folders (`benchmark_datasets/oxford/<run>/...`, what `ndt prepare-oxford`
//! and the demo read), `raw` = the raw scans; with `--lidar velodyne32` the raw output is a
//! KITTI-odometry sequence per run (`kitti/sequences/NN/velodyne/*.bin`, `poses.txt`,
//! `times.txt`), the input of `ndt loop-closure`. `dense` = dense submaps in metres.
//!
//! Glue only: the city, the sensor, the layouts and the baselines live in `ndt_synth`.

mod baseline;

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use ndt_synth::{LidarKind, Output, Outputs, Preset, Progress, SynthConfig};

/// Arguments of `ndt synth` and `cargo xtask prepare-synthetic`.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// Preset: tiny (tests), small (the demo), oxford (44 runs, real-benchmark sized).
    #[arg(long, value_enum, default_value_t = Preset::Small)]
    pub preset: Preset,
    /// Seed of every random stream (same seed and preset: byte-identical output).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Comma-separated outputs: raw, benchmark, dense (default: the preset's).
    #[arg(long, value_enum, value_delimiter = ',')]
    pub outputs: Option<Vec<Output>>,
    /// Lidar: lms (Oxford LMS-151 push-broom) or velodyne32 (raw output: KITTI sequences).
    #[arg(long, value_enum, default_value_t = LidarKind::Lms)]
    pub lidar: LidarKind,
    /// Number of runs (overrides the preset).
    #[arg(long)]
    pub runs: Option<usize>,
    /// A JSON SynthConfig to use instead of the preset (seed, outputs and lidar flags still apply).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Also render the figure (bird's-eye view, two trajectories, one submap) to this PNG.
    #[arg(long)]
    pub figure: Option<PathBuf>,
    /// Only render the figure (no benchmark is written).
    #[arg(long)]
    pub figure_only: bool,
    /// After generating, evaluate the non-learned baselines (ring-height histogram, bird's-eye
    /// occupancy) on the benchmark test sets with the official protocol (every run evaluated).
    #[arg(long)]
    pub baseline: bool,
    /// Only evaluate the baselines on an existing `--out` folder.
    #[arg(long)]
    pub baseline_only: bool,
}

/// The generator config of `args`: the preset (or `--config`) with the flags applied.
pub fn config(args: &Args) -> anyhow::Result<SynthConfig> {
    let mut cfg = match &args.config {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            serde_json::from_str(&text).with_context(|| format!("parsing {}", p.display()))?
        }
        None => args.preset.config(args.seed),
    };
    cfg.seed = args.seed;
    if let Some(list) = &args.outputs {
        cfg.outputs = Outputs::only(list);
    }
    cfg.sensor.lidar = args.lidar;
    if let Some(n) = args.runs {
        cfg.runs.n_runs = n;
    }
    cfg.validate()?;
    Ok(cfg)
}

/// Generates (and renders, evaluates) as `args` say.
pub fn run(args: Args) -> anyhow::Result<()> {
    let cfg = config(&args)?;
    let outputs: Vec<_> = [
        Some(ndt_fs::Output::File(&args.out)),
        args.figure.as_deref().map(ndt_fs::Output::File),
    ]
    .into_iter()
    .flatten()
    .collect();
    ndt_fs::refuse_overwrite(
        &outputs,
        &args
            .config
            .iter()
            .map(|c| ("--config", c.as_path()))
            .collect::<Vec<_>>(),
    )?;
    let t0 = Instant::now();
    if args.baseline_only {
        return baseline::baseline(&args.out);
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
        let summary = ndt_synth::generate(&cfg, &args.out, &progress).with_context(|| {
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
        baseline::baseline(&args.out)?;
    }
    if let Some(fig) = &args.figure {
        ndt_synth::render_figure(&cfg, fig)
            .with_context(|| format!("rendering {}", fig.display()))?;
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
