//! `ndt loop-closure`: loop-closure candidates over a KITTI-odometry-style sequence.
//!
//! ```text
//! ndt loop-closure [--weights W] SEQUENCE [--scans-per-submap 10] [--stride 5] [--anchor middle]
//!                  [--exclude-s 30 | --exclude-frames N] [--top-k 1] [--max-distance D]
//!                  [--gt-radius-m 5] [--cell-radius R] [--normalise] [--net-config PRESET|JSON]
//!                  [--drop-non-finite] [--max-range M] [--crop XMIN,YMIN,ZMIN,XMAX,YMAX,ZMAX]
//! ```
//!
//! `SEQUENCE` holds `velodyne/*.bin` (float32 xyzi), `poses.txt` (3x4 per scan) and optionally
//! `times.txt` ([`ndt_data::kitti_odometry`]). Submaps of `--scans-per-submap` consecutive scans
//! every `--stride` scans, in their anchor scan's frame, become the network's `n_cells` cells
//! (paper sampler; with `--normalise`, first made PointNetVLAD benchmark clouds and sampled with
//! the PointNetVLAD preset, the input of models trained on the benchmark layout) and one
//! descriptor each. For every submap, the `--top-k` nearest earlier
//! submaps outside the exclusion window (`--exclude-s` seconds on `times.txt`, default 30, or
//! `--exclude-frames` scans) are candidates ([`ndt_eval::loop_closure`]). stdout, JSON lines:
//!
//! ```text
//! {"type":"pair","query":12,"candidate":3,"rank":1,"distance":0.21,"query_scan":65,
//!  "candidate_scan":20,"gt_distance_m":1.3,"true_loop":true}
//! {"type":"metrics","queries":40,"positives":9,"max_f1":{...},"curve":[...10 points]}
//! ```
//!
//! `--max-distance` only filters the printed pairs; the metrics (from the poses, a pair is a true
//! loop when the anchors are within `--gt-radius-m`) use every rank-1 candidate. A progress
//! summary goes to stderr. Errors are one line, exit 1.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use ndt_core::{Cloud, NdtCell};
use ndt_data::cloud_io::HygieneReport;
use ndt_data::ground::remove_ground_with;
use ndt_data::kitti_odometry::{KittiSequence, SequenceSubmapConfig, SubmapAnchor};
use ndt_eval::loop_closure::{loop_candidates, loop_metrics};
use ndt_pipeline::Localiser;
use ndt_sample::SamplerPreset;
use ndt_synth::normalise;
use rand::SeedableRng;
use rayon::prelude::*;
use serde_json::json;

use super::cloud_args::CloudArgs;
use super::net_args::DefaultNetArgs;

/// Arguments of `ndt loop-closure`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The network (default: the committed metric-lidar model, or with `--normalise` the
    /// model for normalised benchmark clouds).
    #[command(flatten)]
    pub net: DefaultNetArgs,
    /// The sequence directory (`velodyne/*.bin`, `poses.txt`, optional `times.txt`).
    #[arg(value_name = "SEQUENCE")]
    pub sequence: PathBuf,
    /// Consecutive scans per submap.
    #[arg(long, default_value_t = 10, value_name = "N")]
    pub scans_per_submap: usize,
    /// Scans between consecutive submaps.
    #[arg(long, default_value_t = 5, value_name = "N")]
    pub stride: usize,
    /// The scan whose frame a submap is built in.
    #[arg(long, value_enum, default_value_t = Anchor::Middle)]
    pub anchor: Anchor,
    /// Temporal exclusion window in seconds (needs `times.txt`). Default 30.
    #[arg(long, value_name = "S", conflicts_with = "exclude_frames")]
    pub exclude_s: Option<f64>,
    /// Temporal exclusion window in scans (instead of `--exclude-s`).
    #[arg(long, value_name = "N")]
    pub exclude_frames: Option<usize>,
    /// Candidates printed per submap.
    #[arg(long, default_value_t = 1, value_name = "K")]
    pub top_k: usize,
    /// Print only pairs with a descriptor distance at most this.
    #[arg(long, value_name = "D")]
    pub max_distance: Option<f32>,
    /// A pair is a true loop when its submap positions are within this many metres.
    #[arg(long, default_value_t = 5.0, value_name = "M")]
    pub gt_radius_m: f64,
    /// Cell neighbourhood radius in cloud units: metres, or benchmark units with --normalise
    /// (default: the paper's 0.8; 0.1 with --normalise). `--cell-radius-m` is the old spelling.
    #[arg(long, value_name = "R", alias = "cell-radius-m")]
    pub cell_radius: Option<f64>,
    /// Make every submap a PointNetVLAD benchmark cloud first (ground removed, 4096 points,
    /// `[-1, 1]`: `ndt_data::ground` and `ndt_synth::normalise`) and sample it with the
    /// PointNetVLAD preset: for models trained on the benchmark layout, such as
    /// `data/models/small.safetensors`.
    #[arg(long)]
    pub normalise: bool,
    /// Cloud hygiene of every scan, in its own sensor frame (`--max-range` is the range from
    /// the lidar that took the point, `--crop` in sensor coordinates), before the submap is
    /// built; what it drops is counted on stderr.
    #[command(flatten)]
    pub cloud: CloudArgs,
}

/// `--anchor`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Anchor {
    /// The first scan of the submap.
    First,
    /// The middle scan of the submap.
    Middle,
}

/// Runs `ndt loop-closure`.
pub fn run(args: Args) -> Result<()> {
    if args.top_k == 0 {
        bail!("--top-k must be at least 1");
    }
    if !(args.gt_radius_m.is_finite() && args.gt_radius_m >= 0.0) {
        bail!(
            "--gt-radius-m {}: must be finite and >= 0",
            args.gt_radius_m
        );
    }
    let hygiene = args.cloud.hygiene()?;
    let t0 = Instant::now();
    let seq = KittiSequence::open(&args.sequence)?;
    // One choice for the cells and the default model: normalised clouds take the PointNetVLAD
    // preset and the benchmark-cloud model, clouds in metres the paper's and the metric one.
    let preset = if args.normalise {
        SamplerPreset::Pointnetvlad
    } else {
        SamplerPreset::Paper
    };
    let net = args
        .net
        .resolve(ndt_pipeline::DefaultModel::for_preset(preset))?
        .load()?;
    let sub_cfg = SequenceSubmapConfig {
        scans_per_submap: args.scans_per_submap,
        stride: args.stride,
        anchor: match args.anchor {
            Anchor::First => SubmapAnchor::First,
            Anchor::Middle => SubmapAnchor::Middle,
        },
    };
    let plans = seq.submaps(&sub_cfg)?;
    if plans.is_empty() {
        bail!(
            "{}: {} scans, fewer than --scans-per-submap {}",
            args.sequence.display(),
            seq.len(),
            args.scans_per_submap
        );
    }
    let (keys, window): (Vec<f64>, f64) = match (args.exclude_frames, args.exclude_s) {
        (Some(n), _) => (plans.iter().map(|p| p.anchor as f64).collect(), n as f64),
        (None, s) => {
            let s = s.unwrap_or(30.0);
            if !(s.is_finite() && s >= 0.0) {
                bail!("--exclude-s {s}: must be finite and >= 0");
            }
            let keys: Option<Vec<f64>> = plans.iter().map(|p| p.time_s).collect();
            let Some(keys) = keys else {
                bail!(
                    "{}: no times.txt, so --exclude-s cannot be used; give --exclude-frames N",
                    args.sequence.display()
                );
            };
            (keys, s)
        }
    };
    let mut base = preset.config();
    if let Some(r) = args.cell_radius {
        base.radius = r;
    }
    let localiser = Localiser::with_base_sampler(net, base).context("invalid --cell-radius")?;
    let dim = localiser.dim();
    let benchmark = ndt_synth::SynthConfig::small(0).submaps;
    let ground = benchmark.ground();
    // Submaps -> cells in parallel (each reads its own scans), then batched forwards.
    let built: Vec<(Vec<NdtCell>, HygieneReport)> = plans
        .par_iter()
        .enumerate()
        .map(|(i, plan)| {
            let anchor = &seq.scans[plan.anchor];
            let (mut cloud, dropped) = seq.build_submap_with(plan, &hygiene)?;
            if args.normalise {
                // Seeded per submap: the same sequence gives the same clouds on any thread count.
                let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(i as u64);
                let ground_free = remove_ground_with(cloud.points(), &ground, &mut rng);
                if ground_free.is_empty() {
                    bail!("submap at {}: no points off the ground", anchor.display());
                }
                cloud = Cloud::new(normalise(&ground_free, &benchmark, &mut rng))
                    .with_context(|| format!("submap at {}", anchor.display()))?;
            }
            let cells = localiser
                .cells(&cloud)
                .with_context(|| format!("submap at {}", anchor.display()))?;
            Ok((cells, dropped))
        })
        .collect::<Result<_>>()?;
    // Each scan is in several submaps (overlapping windows): the counts are per submap read.
    let dropped = built
        .iter()
        .fold(HygieneReport::default(), |mut sum, (_, r)| {
            sum += *r;
            sum
        });
    if dropped.dropped() > 0 {
        eprintln!(
            "note: {}: over the {} submaps' scans (a scan counted once per submap), {dropped}",
            args.sequence.display(),
            plans.len()
        );
    }
    let cells: Vec<Vec<NdtCell>> = built.into_iter().map(|(c, _)| c).collect();
    let cells_s = t0.elapsed().as_secs_f64();
    let t = Instant::now();
    let descriptors = localiser.describe_cells(&cells).context("network")?;
    let network_s = t.elapsed().as_secs_f64();
    let candidates = loop_candidates(descriptors.as_slice(), dim, &keys, window, args.top_k)?;
    let positions: Vec<[f64; 3]> = plans.iter().map(|p| p.position_m()).collect();
    let gt = |a: usize, b: usize| {
        let (p, q) = (positions[a], positions[b]);
        ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt()
    };
    let mut printed = 0;
    for c in &candidates {
        if args.max_distance.is_some_and(|d| c.distance > d) {
            continue;
        }
        let d_m = gt(c.query, c.candidate);
        let line = json!({
            "type": "pair",
            "query": c.query,
            "candidate": c.candidate,
            "rank": c.rank,
            "distance": c.distance,
            "query_scan": plans[c.query].anchor,
            "candidate_scan": plans[c.candidate].anchor,
            "gt_distance_m": d_m,
            "true_loop": d_m <= args.gt_radius_m,
        });
        println!("{line}");
        printed += 1;
    }
    let metrics = loop_metrics(&candidates, &positions, &keys, window, args.gt_radius_m)?;
    // Ten evenly spaced points of the curve keep the line short; max_f1 is over all of it.
    let n = metrics.curve.len();
    let curve: Vec<_> = if n <= 10 {
        metrics.curve.clone()
    } else {
        (1..=10).map(|k| metrics.curve[k * n / 10 - 1]).collect()
    };
    println!(
        "{}",
        json!({
            "type": "metrics",
            "submaps": plans.len(),
            "queries": metrics.queries,
            "positives": metrics.positives,
            "gt_radius_m": args.gt_radius_m,
            "max_f1": metrics.max_f1,
            "curve": curve,
        })
    );
    let best = metrics.max_f1.map_or_else(
        || "no query (sequence shorter than the exclusion window)".to_string(),
        |b| {
            format!(
                "max-F1 {:.3} (precision {:.3}, recall {:.3} at distance {:.4})",
                b.f1, b.precision, b.recall, b.threshold
            )
        },
    );
    eprintln!(
        "ndt loop-closure: {} scans -> {} submaps (cells {cells_s:.1} s, network {network_s:.1} \
         s); {} queries, {} with a true loop, {printed} pairs printed; {best}",
        seq.len(),
        plans.len(),
        metrics.queries,
        metrics.positives,
    );
    Ok(())
}
