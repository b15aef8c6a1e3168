//! `ndt eval` / `cargo xtask eval` (one implementation): descriptors of every evaluation run of
//! a prepared benchmark, the official Oxford protocol, Table I (and Table II with
//! `--ablations`), results JSON, per-run descriptor files, the recall curve and retrieval maps.
//!
//! ```text
//! ndt eval --data PREPARED --weights FILE [--net-config paper|small|official-small|JSON]
//!          [--ablations DIR] [--out DIR] [--batch N] [--name NAME]
//! ```
//!
//! - FILE: own safetensors (config in the metadata) or an official `.pth.tar` (with
//!   `--net-config`, default paper); see `ndt_net::open_weights`.
//! - `--ablations DIR`: `full.safetensors`, `P.safetensors`, `C.safetensors`,
//!   `noT.safetensors` (each with its config in the metadata; missing ones are skipped, at least
//!   one is needed), every one evaluated like FILE, then Table II beside the paper's values.
//! - OUT (default `PREPARED/eval`) receives `table_i.md`, `results.json`, `recall_curve.png`,
//!   `retrieval_map_<db>_<query>.png` (the first pair and the worst pair),
//!   `descriptors/{database,query}_descriptors_<run>.npy` (re-scored by `ndt recall
//!   --descriptors`), and with `--ablations` `table_ii.md`, `ablation_<variant>.json` and
//!   `ablations/<variant>/` descriptors. Every file is written atomically (replacing the files
//!   of an earlier evaluation into OUT). OUT may lie inside PREPARED; an OUT that is PREPARED,
//!   holds it, or holds the weights or the ablations folder is refused before any work.
//!
//! Glue only: the evaluation is `ndt_pipeline::benchmark`.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use ndt_data::oxford::Prepared;
use ndt_net::{FrozenNet, parse_net_config};
use ndt_pipeline::benchmark::{EvalOptions, evaluate_ablations, evaluate_prepared};

/// Arguments of `ndt eval` (and `cargo xtask eval`).
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The prepared benchmark directory (holds manifest.json and evaluation.json).
    #[arg(long, value_name = "PREPARED")]
    pub data: PathBuf,
    /// Network weights: own safetensors or an official `.pth.tar`.
    #[arg(long, value_name = "FILE")]
    pub weights: Option<PathBuf>,
    /// Network sizes for weights without a stored config: paper, small, official-small, inline
    /// JSON or a JSON file (default: the stored config, else paper).
    #[arg(long, value_name = "PRESET|JSON")]
    pub net_config: Option<String>,
    /// Folder of ablation weights (full, P, C, noT .safetensors): adds Table II.
    #[arg(long, value_name = "DIR")]
    pub ablations: Option<PathBuf>,
    /// Output folder (default: PREPARED/eval).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Clouds per network forward.
    #[arg(long, default_value_t = 16, value_name = "N")]
    pub batch: usize,
    /// Name of the model in Table I and the plot legend.
    #[arg(long, default_value = "NDT-Transformer (ours)")]
    pub name: String,
}

/// Runs `ndt eval`.
pub fn run(args: Args) -> anyhow::Result<()> {
    if args.batch == 0 {
        bail!("--batch must be at least 1");
    }
    if args.weights.is_none() && args.ablations.is_none() {
        bail!("give --weights FILE and/or --ablations DIR");
    }
    let out = args.out.clone().unwrap_or_else(|| args.data.join("eval"));
    // OUT may lie inside PREPARED (the default), but must not be it, hold it or hold a weight file.
    let mut inputs = vec![("--data", args.data.as_path())];
    inputs.extend(args.weights.as_deref().map(|w| ("--weights", w)));
    inputs.extend(args.ablations.as_deref().map(|a| ("--ablations", a)));
    inputs.extend(
        args.net_config
            .as_deref()
            .map(Path::new)
            .filter(|p| p.is_file())
            .map(|c| ("--net-config", c)),
    );
    ndt_fs::refuse_overwrite(&[ndt_fs::Output::NestedDir(&out)], &inputs)?;
    let prepared = Prepared::open(&args.data)
        .with_context(|| format!("{}: not a prepared benchmark", args.data.display()))?;
    let sets = prepared.eval_sets()?;
    let config = args
        .net_config
        .as_deref()
        .map(parse_net_config)
        .transpose()
        .context("--net-config")?;
    // Each distinct cloud is described once (queries are usually database places too).
    let n_clouds = ndt_eval::DistinctPlaces::of(&sets).places.len();
    println!(
        "eval: {} runs, {n_clouds} clouds ({} database + query sets) from {}",
        sets.run_names.len().max(sets.databases.len()),
        sets.databases.len() + sets.queries.len(),
        args.data.display()
    );

    if let Some(weights) = &args.weights {
        let net = load(weights, config.clone())?;
        let bar = crate::progress::bar(n_clouds as u64, "clouds");
        let options = EvalOptions {
            out: out.clone(),
            batch: args.batch,
            name: args.name.clone(),
        };
        let eval = evaluate_prepared(&net, &prepared, &sets, &options, |done, _| {
            bar.set_position(done as u64)
        });
        bar.finish_and_clear();
        let eval = eval?;
        println!(
            "described {} clouds in {:.1} s ({:.1} ms per cloud)",
            eval.clouds,
            eval.describe_s,
            1e3 * eval.describe_s / eval.clouds.max(1) as f64
        );
        print!("{}", eval.results.summary());
        println!();
        print!("{}", eval.table);
        println!("outputs: {}", out.display());
    }

    if let Some(dir) = &args.ablations {
        let (table, _) = evaluate_ablations(
            &prepared,
            &sets,
            dir,
            &out,
            args.batch,
            |path| {
                load(path, None).map_err(|e| ndt_pipeline::PipelineError::Invalid(e.to_string()))
            },
            |name, path| match path {
                Some(p) => println!("ablation {name}: {}", p.display()),
                None => println!("ablation {name}: not found, skipped"),
            },
        )?;
        println!();
        print!("{table}");
    }
    Ok(())
}

/// Opens a weight file on the CPU, frozen for inference (weights packed once for this CPU's
/// kernels): the one weight loader of the commands (`ndt describe`, `locate`, `loop-closure`,
/// `eval`). `config`: the `--net-config` override.
pub fn load(weights: &Path, config: Option<ndt_net::NetConfig>) -> anyhow::Result<FrozenNet> {
    if !weights.is_file() {
        bail!("{}: no such weight file", weights.display());
    }
    FrozenNet::open(weights, config, &candle_core::Device::Cpu)
        .map_err(|e| anyhow::anyhow!(crate::one_line(&e.to_string())))
        .with_context(|| format!("loading weights {}", weights.display()))
}
