//! `ndt train` and `cargo xtask train`: trains a network on a prepared benchmark
//! (`cargo xtask prepare-oxford` / `prepare-synthetic` + cells) with `ndt_net::train`, validating
//! each epoch on the evaluation sets.
//!
//! ```text
//! ndt train --data PREPARED [--data PREPARED2 ...] --config CONFIG.toml --out RUN_DIR
//!           [--validate PREPARED_V] [--resume] [--init W] [--no-validation]
//!           [--ablation full|P|C|noT]
//! ndt train --config CONFIG.toml --time-steps 3     # time training steps, no data
//! ```
//!
//! CONFIG.toml is a `ndt_net::train::TrainConfig` (every key optional, defaults = the paper)
//! plus an optional `[net]` table: `preset = "small" | "paper" | "official_small"` (default
//! "small") and any `ndt_net::NetConfig` field to override, e.g.
//!
//! ```toml
//! epochs = 20
//! [optimizer]
//! lr = 1e-4
//! [net]
//! preset = "small"
//! dropout = 0.1
//! ```
//!
//! RUN_DIR receives `net.toml` (the network config) and what `ndt_net::train::train` writes:
//! `config.toml`, `checkpoints/`, `metrics.jsonl`, `plot.png`, `summary.json`, the final
//! `weights.safetensors` and, with validation, `best.safetensors` (the weights of the best
//! validation Recall@1; `summary.json`'s `best_validation` says when). Several `--data` train on
//! all of them as one set (`ndt_net::train::ConcatTraining`: positives within each prepared
//! benchmark, every cloud of another one a negative, so cities that share a coordinate frame stay
//! different places); validation uses the first one's evaluation sets, or those of `--validate` (a
//! benchmark that is not trained on, e.g. a city of another seed, so validation never sees a
//! trained-on city). Everything that can be checked before training (the config, the prepared data
//! and its cell count, the `--init` weights, the run directory's state) is checked before RUN_DIR
//! is created or touched, so such an error leaves nothing behind. RUN_DIR may lie inside PREPARED
//! but must not be it or hold it, and none of its files may be the `--config` or `--init` file
//! (refused first, naming both paths).
//!
//! Glue only: batches, losses, optimisers, checkpoints and metrics live in `ndt_net::train`; the
//! datasets come from `ndt_data::oxford::Prepared`, validation recall from `ndt_eval::evaluate`
//! (the official protocol).

mod config;
mod progress;
mod sources;
mod time_steps;

use std::path::PathBuf;

use anyhow::{Context, bail};
use candle_core::Device;
use ndt_data::oxford::Prepared;
use ndt_net::train::{
    ConcatTraining, Descriptors, RunOptions, RunPaths, TrainConfig, Validation, train,
};
use ndt_net::{Ablation, NdtTransformer, NetConfig};

pub use config::{parse_run_config, read_run_config};

use progress::Progress;
use sources::{EvalClouds, PreparedTraining};

/// The network config file written into the run directory (checked on `--resume`).
pub const NET_FILE: &str = "net.toml";

/// Arguments of `ndt train` and `cargo xtask train`.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct Args {
    /// The prepared benchmark directory (holds manifest.json, training.json, evaluation.json).
    /// Repeat to train on several (e.g. cities of different seeds, lidars, seasons); the first
    /// one's evaluation sets validate.
    #[arg(long)]
    pub data: Vec<PathBuf>,
    /// Validate on this prepared benchmark's evaluation sets instead of the first --data's:
    /// one the model does not train on (another city, other runs), so the figures that pick
    /// the checkpoint never come from a trained-on city.
    #[arg(long)]
    pub validate: Option<PathBuf>,
    /// The training config (TOML); defaults (the paper's, small network) without it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The run directory: config, checkpoints, metrics, plot, final weights.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Continue the run in --out from its last checkpoint.
    #[arg(long)]
    pub resume: bool,
    /// Start from these weights (a file written by a previous run or the network's `save`).
    #[arg(long)]
    pub init: Option<PathBuf>,
    /// Skip the per-epoch validation.
    #[arg(long)]
    pub no_validation: bool,
    /// Train a variant of the paper's Table II instead of the config's network: `full`, `P`
    /// (means only), `C` (covariances only; no T-Net unless `covariance_transform`, as the
    /// official T-Net transforms only the means) or `noT` (no T-Net); it sets the `[net]`
    /// table's `input` and `tnet` (the rest of the config is the recipe, shared by the
    /// variants). Save each run's `weights.safetensors` as `STEM.safetensors` in one folder
    /// for `eval --ablations`.
    #[arg(long, value_name = "full|P|C|noT", value_parser = parse_ablation)]
    pub ablation: Option<Ablation>,
    /// Instead of training: time this many training steps of the configured network and batch
    /// on random cells (no data needed) and print the step time and peak memory.
    #[arg(long)]
    pub time_steps: Option<usize>,
}

/// `--ablation`'s value: a Table II file stem.
fn parse_ablation(s: &str) -> Result<Ablation, String> {
    Ablation::from_stem(s).ok_or_else(|| format!("{s:?}: give full, P, C or noT"))
}

/// Runs a training (or, with `--time-steps`, a timing) as `args` say.
pub fn run(args: Args) -> anyhow::Result<()> {
    let (config, net_cfg) = match &args.config {
        Some(path) => read_run_config(path)?,
        None => (TrainConfig::default(), NetConfig::small()),
    };
    let net_cfg = match args.ablation {
        Some(a) => a.apply(&net_cfg),
        None => net_cfg,
    };
    if let Some(steps) = args.time_steps {
        return time_steps::time_steps(&config, net_cfg, steps);
    }
    let (Some(first), Some(out)) = (args.data.first(), &args.out) else {
        bail!("--data PREPARED and --out RUN_DIR are required (or --time-steps N)");
    };
    let device = Device::Cpu;
    if let Some(v) = &args.validate {
        ndt_fs::refuse_overwrite(&[ndt_fs::Output::NestedDir(out)], &[("--validate", v)])?;
    }
    for (i, data) in args.data.iter().enumerate() {
        refuse_input_overwrites(&args, data, out)?;
        for earlier in &args.data[..i] {
            if ndt_fs::same_file(earlier, data) {
                bail!(
                    "--data {} and --data {} are the same prepared benchmark (each --data is \
                     its own map: give it once)",
                    earlier.display(),
                    data.display()
                );
            }
        }
    }

    // Checks before anything is written: the data, the network and --init, the run directory.
    let prepared: Vec<Prepared> = args
        .data
        .iter()
        .map(|data| {
            Prepared::open(data)
                .with_context(|| format!("opening prepared benchmark {}", data.display()))
        })
        .collect::<anyhow::Result<_>>()?;
    let parts: Vec<PreparedTraining<'_>> = prepared
        .iter()
        .map(|p| PreparedTraining::new(p, p.training_set()?, net_cfg.n_cells))
        .collect::<anyhow::Result<_>>()?;
    let training = ConcatTraining::new(
        parts
            .iter()
            .map(|p| p as &dyn ndt_net::train::TrainingSource)
            .collect(),
    )
    .with_context(|| format!("combining the training sets of {} --data", parts.len()))?;
    if args.no_validation && args.validate.is_some() {
        bail!("--validate and --no-validation contradict each other: give one");
    }
    let validate_dir = args.validate.as_deref().unwrap_or(first);
    // A --validate benchmark is opened on its own even when it is also a --data (reading its
    // manifest twice costs nothing), so the validation source is one choice.
    let validate_prepared = match &args.validate {
        Some(dir) => Some(
            Prepared::open(dir)
                .with_context(|| format!("opening --validate benchmark {}", dir.display()))?,
        ),
        None => None,
    };
    let eval = if args.no_validation {
        None
    } else {
        let source = validate_prepared.as_ref().unwrap_or(&prepared[0]);
        let sets = source
            .eval_sets()
            .with_context(|| format!("validation sets of {}", validate_dir.display()))?;
        let clouds = EvalClouds::new(source, sets, net_cfg.n_cells);
        clouds.check_cells(net_cfg.n_cells)?;
        Some(clouds)
    };
    let net = NdtTransformer::new(net_cfg.clone(), &device)?;
    if let Some(init) = &args.init {
        net.import_weights(init)
            .map_err(|e| anyhow::anyhow!(crate::one_line(&e.to_string())))
            .with_context(|| format!("loading --init {}", init.display()))?;
    }
    check_run_dir(out, &net_cfg, args.resume)?;

    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let net_text = toml::to_string(&net_cfg).context("serialising the network config")?;
    ndt_net::train::write_atomic(&out.join(NET_FILE), net_text.as_bytes())?;
    eprintln!(
        "training set: {} clouds from {} prepared benchmark(s), {} cells each; network: {} \
         trainable parameters",
        ndt_net::train::CloudSource::len(&training),
        training.parts(),
        net_cfg.n_cells,
        net.num_trainable()
    );
    if let Some(e) = &eval {
        eprintln!(
            "validation: {} distinct clouds of the evaluation sets of {}",
            ndt_net::train::CloudSource::len(e),
            validate_dir.display()
        );
    }
    let validation = eval.as_ref().map(|e| Validation {
        clouds: e,
        score: Box::new(move |d: &Descriptors| e.score(d)),
    });
    let options = RunOptions {
        resume: args.resume,
        ..RunOptions::new(out)
    };
    let mut observer = Progress::default();
    let summary = train(
        &net,
        &training,
        validation,
        &config,
        &options,
        &mut observer,
    )?;
    observer.finish();
    println!("{}", serde_json::to_string_pretty(&summary)?);
    println!("run directory: {}", out.display());
    Ok(())
}

/// Checks that `out` can take this run: not a file; on `--resume`, a checkpoint to resume and
/// the same network config as the run's `net.toml`; otherwise no checkpoint to overwrite.
/// Refuses, before any work, a run directory that is or holds `--data` (it may lie inside it),
/// and run files (config copy, checkpoint, metrics, plot, weights, summary, net
/// config) that are the `--config` or `--init` file.
fn refuse_input_overwrites(
    args: &Args,
    data: &std::path::Path,
    out: &std::path::Path,
) -> anyhow::Result<()> {
    ndt_fs::refuse_overwrite(&[ndt_fs::Output::NestedDir(out)], &[("--data", data)])?;
    let mut inputs = Vec::new();
    inputs.extend(args.config.as_deref().map(|c| ("--config", c)));
    inputs.extend(args.init.as_deref().map(|i| ("--init", i)));
    let paths = RunPaths::new(out);
    let net_path = out.join(NET_FILE);
    let files = [
        &paths.config,
        &paths.latest,
        &paths.metrics,
        &paths.plot,
        &paths.weights,
        &paths.best,
        &paths.summary,
        &net_path,
    ];
    let outputs: Vec<ndt_fs::Output<'_>> = files
        .iter()
        .map(|p| ndt_fs::Output::File(p.as_path()))
        .collect();
    ndt_fs::refuse_overwrite(&outputs, &inputs)?;
    Ok(())
}

fn check_run_dir(out: &std::path::Path, net_cfg: &NetConfig, resume: bool) -> anyhow::Result<()> {
    if out.exists() && !out.is_dir() {
        bail!("{}: --out exists and is not a directory", out.display());
    }
    let paths = RunPaths::new(out);
    let net_path = out.join(NET_FILE);
    if resume {
        if !paths.latest.is_file() {
            bail!(
                "{}: nothing to resume (no checkpoint)",
                paths.latest.display()
            );
        }
        if net_path.exists() {
            let previous = std::fs::read_to_string(&net_path)
                .with_context(|| format!("reading {}", net_path.display()))?;
            let previous: NetConfig = toml::from_str(&previous)
                .map_err(|e| anyhow::anyhow!("{}: {}", net_path.display(), e.message().trim()))?;
            if previous != *net_cfg {
                bail!(
                    "{}: the run was started with another network config",
                    net_path.display()
                );
            }
        }
    } else if paths.latest.exists() {
        bail!(
            "{}: the run directory already holds a checkpoint: resume it (--resume) or use a new \
             --out",
            paths.latest.display()
        );
    }
    Ok(())
}
