//! `cargo xtask demo`: the README's main command. Generates the synthetic city benchmark (the
//! `small` preset by default), prepares its NDT cells, evaluates the committed small model (or,
//! with `--train`, trains one first) with the official protocol, prints Table I and writes the
//! plots.
//!
//! ```text
//! cargo xtask demo [--out DIR] [--weights FILE] [--train] [--preset small] [--seed 0] [--fresh]
//! ```
//!
//! Stages, each in its own folder under OUT (default `out/demo`), each reused when its output is
//! already there (`--fresh` removes OUT first):
//!
//! | stage | folder | done when |
//! |---|---|---|
//! | synthetic benchmark (`prepare-synthetic`, benchmark layout only) | `synthetic/` | `synthetic/demo_done.json` names the same preset and seed |
//! | cells (`ndt_data::oxford::prepare`, benchmark cells, PointNetVLAD sampler preset with the network's `n_cells`) | `prepared/` | its manifest exists with the same sampler |
//! | training (`--train` only; `cargo xtask train`, small network; about 30 minutes on 2 cores) | `train/` | `train/weights.safetensors` exists (an interrupted run is resumed) |
//! | evaluation (`cargo xtask eval`) + SVG recall curve | `eval/` | `eval/demo_done.json` names the same weights (path, size, time) |
//!
//! This matches how the small model is trained: `small` synthetic preset (seed 0 is one of its
//! twenty training cities), cells sampled from the normalised benchmark clouds with
//! `SamplerConfig::pointnetvlad()` and `n_cells` of `NetConfig::small()` (1000), every run used
//! for training and evaluation (the test runs' submaps are the held-out regions).
//!
//! Glue only: the stages call the other xtask commands and the library crates.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use ndt_data::oxford::{
    CellsMode, EvalOptions, Manifest, PrepareOptions, RunSelection, TrainingOptions, is_prepared,
    prepare,
};
use ndt_eval::RecallResults;
use ndt_eval::plot::{Curve, plot_recall_curves};
use ndt_eval::report::table_i_markdown;
use ndt_net::NetConfig;
use ndt_sample::SamplerConfig;
use ndt_synth::{LidarKind, Output, Preset};

use super::{eval, prepare_synthetic, train};

/// Arguments of `cargo xtask demo`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Output folder (every stage's output; reused on the next run).
    #[arg(long, default_value = "out/demo", value_name = "DIR")]
    out: PathBuf,
    /// The model to evaluate (ignored with --train).
    #[arg(
        long,
        default_value = "data/models/small.safetensors",
        value_name = "FILE"
    )]
    weights: PathBuf,
    /// Train the small network on the benchmark first and evaluate that: about 30 minutes on a
    /// 2-core CPU (the 1750 s training budget of data/models/small_synth.toml, then the final
    /// validation); an interrupted run resumes where it stopped, within the same budget.
    #[arg(long)]
    train: bool,
    /// Synthetic preset: tiny, small (default) or oxford.
    #[arg(long, value_enum, default_value_t = Preset::Small)]
    preset: Preset,
    /// Seed of the synthetic city.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Redo every stage (removes OUT first).
    #[arg(long)]
    fresh: bool,
}

/// The training recipe of `--train` (`data/models/small_synth.toml`: the small network on the
/// demo's one synthetic city, 30 minutes on a 2-core CPU; the committed model was trained on
/// twenty cities for 2 hours, `data/models/small_cities20.toml`).
const TRAIN_CONFIG: &str = include_str!("../../../data/models/small_synth.toml");

/// Name of the Table I row and the plot legend.
const MODEL_NAME: &str = "NDT-Transformer small (synthetic)";

/// Marker written when a stage is complete.
const DONE_FILE: &str = "demo_done.json";

/// Runs `cargo xtask demo`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let t0 = Instant::now();
    // Fail before minutes of work: the model must exist and load.
    let net_config = if args.train {
        NetConfig::small()
    } else {
        if !args.weights.is_file() {
            bail!(
                "{}: no such weight file; train one with `cargo xtask demo --train` or pass --weights FILE",
                args.weights.display()
            );
        }
        ndt_net::open_weights(&args.weights, None, &candle_core::Device::Cpu)
            .with_context(|| format!("loading weights {}", args.weights.display()))?
            .config()
            .clone()
    };
    if args.fresh && args.out.exists() {
        std::fs::remove_dir_all(&args.out)
            .with_context(|| format!("removing {} (--fresh)", args.out.display()))?;
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;

    let synthetic = args.out.join("synthetic");
    let regenerated = stage_synthetic(&args, &synthetic)?;
    let prepared = args.out.join("prepared");
    stage_prepare(&synthetic, &prepared, net_config.n_cells, regenerated)?;
    let weights = if args.train {
        stage_train(&args.out, &prepared)?
    } else {
        println!(
            "[3/4] training: skipped (evaluating {}; --train to train)",
            args.weights.display()
        );
        args.weights.clone()
    };
    let eval_dir = args.out.join("eval");
    stage_eval(&prepared, &weights, &eval_dir)?;

    println!();
    println!("outputs:");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&eval_dir)
        .with_context(|| format!("reading {}", eval_dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.is_file()
                && p.extension()
                    .is_some_and(|e| e == "md" || e == "json" || e == "png" || e == "svg")
                && !p.ends_with(DONE_FILE)
        })
        .collect();
    files.sort();
    for f in files {
        println!("  {}", f.display());
    }
    println!(
        "  {} (per-run descriptors)",
        eval_dir.join("descriptors").display()
    );
    println!("demo done in {:.1} s", t0.elapsed().as_secs_f64());
    Ok(())
}

/// Stage 1: the synthetic benchmark layout. Returns true when it was (re)generated.
fn stage_synthetic(args: &Args, dir: &Path) -> anyhow::Result<bool> {
    let t = Instant::now();
    let stamp = serde_json::json!({ "preset": args.preset.name(), "seed": args.seed });
    let done = dir.join(DONE_FILE);
    if read_stamp(&done).as_ref() == Some(&stamp) {
        println!(
            "[1/4] synthetic benchmark: reusing {} (preset {}, seed {})",
            dir.display(),
            args.preset,
            args.seed
        );
        return Ok(false);
    }
    println!(
        "[1/4] synthetic benchmark: generating preset {} seed {} in {}",
        args.preset,
        args.seed,
        dir.display()
    );
    // Another preset's or an interrupted generation's files must not mix with this one.
    if dir.exists() {
        std::fs::remove_dir_all(dir).with_context(|| format!("removing {}", dir.display()))?;
    }
    prepare_synthetic::run(prepare_synthetic::Args {
        preset: args.preset,
        seed: args.seed,
        out: dir.to_path_buf(),
        outputs: Some(vec![Output::Benchmark]),
        lidar: LidarKind::Lms,
        runs: None,
        config: None,
        figure: None,
        figure_only: false,
        baseline: false,
        baseline_only: false,
    })?;
    write_stamp(&done, &stamp)?;
    println!(
        "[1/4] synthetic benchmark: {:.1} s",
        t.elapsed().as_secs_f64()
    );
    Ok(true)
}

/// The sampler of the demo's cells: PointNetVLAD preset with the network's cell count.
fn sampler(n_cells: usize) -> SamplerConfig {
    SamplerConfig {
        n_cells,
        ..SamplerConfig::pointnetvlad()
    }
}

/// Stage 2: NDT cells of every training and evaluation submap, and the sets.
fn stage_prepare(
    synthetic: &Path,
    dir: &Path,
    n_cells: usize,
    regenerated: bool,
) -> anyhow::Result<()> {
    let t = Instant::now();
    let sampler = sampler(n_cells);
    if is_prepared(dir) {
        let manifest = Manifest::read(&dir.join(ndt_data::oxford::MANIFEST_FILE))?;
        let same = manifest.settings.cells == CellsMode::Benchmark
            && manifest.settings.sampler.as_ref() == Some(&sampler);
        if same && !regenerated {
            println!(
                "[2/4] cells: reusing {} ({} cells per submap)",
                dir.display(),
                n_cells
            );
            return Ok(());
        }
    }
    // Stale cells (another city or sampler) must not be reused by `prepare`.
    if dir.exists() {
        std::fs::remove_dir_all(dir).with_context(|| format!("removing {}", dir.display()))?;
    }
    println!(
        "[2/4] cells: sampling {n_cells} cells per submap into {}",
        dir.display()
    );
    let mut options = PrepareOptions::new(synthetic.join("benchmark_datasets"), dir);
    options.cells = CellsMode::Benchmark;
    options.sampler = Some(sampler);
    options.training = TrainingOptions {
        runs: RunSelection::All,
        ..TrainingOptions::default()
    };
    options.eval = EvalOptions {
        runs: RunSelection::All,
        ..EvalOptions::default()
    };
    options.progress = true;
    let report = prepare(&options).context("preparing the cells")?;
    let c = &report.manifest.counts;
    println!(
        "[2/4] cells: {} training + {} test submaps, {} queries, {} cell files written, {:.1} s",
        c.training_submaps,
        c.test_submaps,
        c.queries,
        c.cells_written,
        t.elapsed().as_secs_f64()
    );
    Ok(())
}

/// Stage 3 (`--train`): trains the small network; returns its weights.
fn stage_train(out: &Path, prepared: &Path) -> anyhow::Result<PathBuf> {
    let t = Instant::now();
    let run_dir = out.join("train");
    let weights = run_dir.join("weights.safetensors");
    if weights.is_file() {
        println!("[3/4] training: reusing {}", weights.display());
        return Ok(weights);
    }
    let config = out.join("train.toml");
    ndt_fs::write(&config, TRAIN_CONFIG.as_bytes())
        .with_context(|| format!("writing {}", config.display()))?;
    let resume = run_dir
        .join("checkpoints")
        .join("latest.safetensors")
        .is_file();
    let (train_config, _) = ndt_app::run_train::parse_run_config(TRAIN_CONFIG, &config)?;
    let budget = train_config
        .max_wall_time_s
        .map(|s| {
            // The final validation of the small benchmark adds about a minute.
            let minutes = ((s + 60.0) / 60.0).round();
            format!(
                "; it stops after {s:.0} s of training over all sessions, about {minutes:.0} \
                 minutes with the final validation"
            )
        })
        .unwrap_or_default();
    println!(
        "[3/4] training: {} the small network in {} (config {}{budget})",
        if resume { "resuming" } else { "training" },
        run_dir.display(),
        config.display()
    );
    train::run(train::Args {
        data: vec![prepared.to_path_buf()],
        validate: None,
        config: Some(config),
        out: Some(run_dir),
        resume,
        init: None,
        no_validation: false,
        ablation: None,
        time_steps: None,
    })?;
    if !weights.is_file() {
        bail!(
            "{}: training finished without final weights",
            weights.display()
        );
    }
    println!("[3/4] training: {:.1} s", t.elapsed().as_secs_f64());
    Ok(weights)
}

/// Identity of a weight file for the reuse check: absolute path, size, modification time.
fn weights_stamp(weights: &Path) -> anyhow::Result<serde_json::Value> {
    let meta = std::fs::metadata(weights).with_context(|| format!("{}", weights.display()))?;
    let modified = meta
        .modified()
        .ok()
        .and_then(|m| m.duration_since(std::time::UNIX_EPOCH).ok())
        .map_or(0, |d| d.as_nanos());
    let path = std::fs::canonicalize(weights).unwrap_or_else(|_| weights.to_path_buf());
    Ok(serde_json::json!({
        "weights": path.display().to_string(),
        "bytes": meta.len(),
        "modified_ns": modified.to_string(),
    }))
}

/// Stage 4: descriptors, official protocol, Table I, JSON, plots.
fn stage_eval(prepared: &Path, weights: &Path, dir: &Path) -> anyhow::Result<()> {
    let t = Instant::now();
    let stamp = weights_stamp(weights)?;
    let done = dir.join(DONE_FILE);
    let results_path = dir.join("results.json");
    if read_stamp(&done).as_ref() == Some(&stamp) && results_path.is_file() {
        println!(
            "[4/4] evaluation: reusing {} ({})",
            dir.display(),
            weights.display()
        );
        let results = RecallResults::read_json(&results_path)?;
        print!("{}", results.summary());
        println!();
        print!("{}", table_i_markdown(&[(MODEL_NAME, &results)]));
        return Ok(());
    }
    if done.exists() {
        std::fs::remove_file(&done).with_context(|| format!("removing {}", done.display()))?;
    }
    println!(
        "[4/4] evaluation: {} on {}",
        weights.display(),
        prepared.display()
    );
    let eval_args = eval::Args {
        data: prepared.to_path_buf(),
        weights: Some(weights.to_path_buf()),
        net_config: None,
        ablations: None,
        out: Some(dir.to_path_buf()),
        batch: 16,
        name: MODEL_NAME.to_string(),
    };
    eval::run(eval_args)?;
    let results = RecallResults::read_json(&results_path)?;
    plot_recall_curves(
        &[Curve {
            name: MODEL_NAME,
            recall_at_n: &results.average_recall_at_n,
        }],
        &dir.join("recall_curve.svg"),
    )?;
    write_stamp(&done, &stamp)?;
    println!("[4/4] evaluation: {:.1} s", t.elapsed().as_secs_f64());
    Ok(())
}

fn read_stamp(path: &Path) -> Option<serde_json::Value> {
    let text = std::fs::read_to_string(path).ok()?;
    serde_json::from_str(&text).ok()
}

fn write_stamp(path: &Path, stamp: &serde_json::Value) -> anyhow::Result<()> {
    let text = serde_json::to_string_pretty(stamp)?;
    ndt_fs::write(path, text.as_bytes()).with_context(|| format!("writing {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The embedded training recipe is a valid `cargo xtask train` config (small network).
    #[test]
    fn embedded_train_config_parses() -> anyhow::Result<()> {
        let (config, net) =
            ndt_app::run_train::parse_run_config(TRAIN_CONFIG, Path::new("small_synth.toml"))?;
        assert_eq!(net, NetConfig::small());
        assert_eq!(config.seed, 42);
        assert!(config.max_wall_time_s.is_some_and(|s| s <= 1800.0));
        Ok(())
    }

    /// The whole demo on the `tiny` preset with random weights of a 64-cell network: every
    /// stage's outputs, then a second run that reuses all of them.
    #[test]
    fn tiny_demo_runs_end_to_end_and_reuses_its_stages() -> anyhow::Result<()> {
        let tmp = tempfile::tempdir()?;
        let weights = tmp.path().join("random.safetensors");
        let cfg = NetConfig {
            n_cells: 64,
            ..NetConfig::official_small()
        };
        ndt_net::NdtTransformer::new(cfg, &candle_core::Device::Cpu)?.save(&weights)?;
        let out = tmp.path().join("demo");
        let args = || Args {
            out: out.clone(),
            weights: weights.clone(),
            train: false,
            preset: Preset::Tiny,
            seed: 0,
            fresh: false,
        };
        run(args())?;
        let eval_dir = out.join("eval");
        for f in [
            "table_i.md",
            "results.json",
            "recall_curve.png",
            "recall_curve.svg",
        ] {
            assert!(eval_dir.join(f).is_file(), "{f} missing");
        }
        let table = std::fs::read_to_string(eval_dir.join("table_i.md"))?;
        assert!(table.contains(MODEL_NAME), "{table}");
        let manifest = Manifest::read(&out.join("prepared").join(ndt_data::oxford::MANIFEST_FILE))?;
        assert_eq!(manifest.settings.sampler, Some(sampler(64)));
        let results = RecallResults::read_json(&eval_dir.join("results.json"))?;
        assert!(!results.pairs.is_empty());
        // Second run: every stage reused, same results file untouched.
        let before = std::fs::metadata(eval_dir.join("results.json"))?.modified()?;
        run(args())?;
        let after = std::fs::metadata(eval_dir.join("results.json"))?.modified()?;
        assert_eq!(before, after);
        Ok(())
    }

    #[test]
    fn missing_weights_is_one_clear_error() {
        let args = Args {
            out: std::env::temp_dir().join("ndt-demo-never-created"),
            weights: PathBuf::from("/nonexistent/small.safetensors"),
            train: false,
            preset: Preset::Tiny,
            seed: 0,
            fresh: false,
        };
        let err = format!("{:#}", run(args).unwrap_err());
        assert!(err.contains("--train"), "{err}");
        assert!(err.contains("/nonexistent/small.safetensors"), "{err}");
        assert!(!err.contains('\n'), "{err}");
    }
}
