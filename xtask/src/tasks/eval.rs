//! `cargo xtask eval`: descriptors of every evaluation run of a prepared benchmark, the official
//! Oxford protocol, Table I (and Table II with `--ablations`), results JSON, per-run descriptor
//! files, the recall curve and retrieval maps.
//!
//! ```text
//! cargo xtask eval --data PREPARED --weights FILE [--net-config paper|small|official-small|JSON]
//!                  [--ablations DIR] [--out DIR] [--batch N] [--name NAME]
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
//!   `ablations/<variant>/` descriptors. Every file is written atomically.
//!
//! Glue only: batched description is `ndt_net::describe_many`, the protocol and reports are
//! `ndt_eval`, the data `ndt_data::oxford::Prepared`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use indicatif::{ProgressBar, ProgressStyle};
use ndt_data::oxford::Prepared;
use ndt_data::sets::{EvalSets, Place};
use ndt_eval::plot::{Curve, plot_recall_curves, plot_retrieval_map};
use ndt_eval::report::table_i_markdown;
use ndt_eval::{RecallResults, RunDescriptors, evaluate, table_ii_markdown};
use ndt_index::Descriptors;
use ndt_net::{FrozenNet, describe_many, parse_net_config};

/// Arguments of `cargo xtask eval`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The prepared benchmark directory (holds manifest.json and evaluation.json).
    #[arg(long, value_name = "PREPARED")]
    data: PathBuf,
    /// Network weights: own safetensors or an official `.pth.tar`.
    #[arg(long, value_name = "FILE")]
    weights: Option<PathBuf>,
    /// Network sizes for weights without a stored config: paper, small, official-small, inline
    /// JSON or a JSON file (default: the stored config, else paper).
    #[arg(long, value_name = "PRESET|JSON")]
    net_config: Option<String>,
    /// Folder of ablation weights (full, P, C, noT .safetensors): adds Table II.
    #[arg(long, value_name = "DIR")]
    ablations: Option<PathBuf>,
    /// Output folder (default: PREPARED/eval).
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Clouds per network forward.
    #[arg(long, default_value_t = 16, value_name = "N")]
    batch: usize,
    /// Name of the model in Table I and the plot legend.
    #[arg(long, default_value = "NDT-Transformer (ours)")]
    name: String,
}

/// The ablation variants: file stem, Table II name.
const VARIANTS: [(&str, &str); 4] = [("P", "-P"), ("C", "-C"), ("noT", "-noT"), ("full", "full")];

/// Runs `cargo xtask eval`.
pub fn run(args: Args) -> anyhow::Result<()> {
    if args.batch == 0 {
        bail!("--batch must be at least 1");
    }
    if args.weights.is_none() && args.ablations.is_none() {
        bail!("give --weights FILE and/or --ablations DIR");
    }
    let prepared = Prepared::open(&args.data)
        .with_context(|| format!("{}: not a prepared benchmark", args.data.display()))?;
    let sets = prepared.eval_sets()?;
    let out = args.out.clone().unwrap_or_else(|| args.data.join("eval"));
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let config = args
        .net_config
        .as_deref()
        .map(parse_net_config)
        .transpose()
        .context("--net-config")?;
    let n_clouds: usize = sets.databases.iter().map(Vec::len).sum::<usize>()
        + sets.queries.iter().map(Vec::len).sum::<usize>();
    println!(
        "eval: {} runs, {n_clouds} clouds ({} database + query sets) from {}",
        sets.run_names.len().max(sets.databases.len()),
        sets.databases.len() + sets.queries.len(),
        args.data.display()
    );

    if let Some(weights) = &args.weights {
        let net = load(weights, config.clone())?;
        let results =
            describe_and_score(&prepared, &sets, &net, args.batch, &out.join("descriptors"))?;
        print!("{}", results.summary());
        let table = table_i_markdown(&[(&args.name, &results)]);
        println!();
        print!("{table}");
        write_text(&out.join("table_i.md"), &table)?;
        results.write_json(&out.join("results.json"))?;
        plot_recall_curves(
            &[Curve {
                name: &args.name,
                recall_at_n: &results.average_recall_at_n,
            }],
            &out.join("recall_curve.png"),
        )?;
        write_maps(&sets, &results, &out)?;
        println!("outputs: {}", out.display());
    }

    if let Some(dir) = &args.ablations {
        let mut rows: Vec<(&str, RecallResults)> = Vec::new();
        for (stem, name) in VARIANTS {
            let path = dir.join(format!("{stem}.safetensors"));
            if !path.is_file() {
                println!("ablation {name}: {} not found, skipped", path.display());
                continue;
            }
            println!("ablation {name}: {}", path.display());
            let net = load(&path, None)?;
            let results = describe_and_score(
                &prepared,
                &sets,
                &net,
                args.batch,
                &out.join("ablations").join(stem),
            )?;
            results.write_json(&out.join(format!("ablation_{stem}.json")))?;
            rows.push((name, results));
        }
        if rows.is_empty() {
            bail!(
                "{}: no ablation weights (full, P, C, noT .safetensors)",
                dir.display()
            );
        }
        let refs: Vec<(&str, &RecallResults)> = rows.iter().map(|(n, r)| (*n, r)).collect();
        let table = table_ii_markdown(&refs);
        println!();
        print!("{table}");
        write_text(&out.join("table_ii.md"), &table)?;
    }
    Ok(())
}

fn load(weights: &Path, config: Option<ndt_net::NetConfig>) -> anyhow::Result<FrozenNet> {
    if !weights.is_file() {
        bail!("{}: no such weight file", weights.display());
    }
    FrozenNet::open(weights, config, &candle_core::Device::Cpu)
        .with_context(|| format!("loading weights {}", weights.display()))
}

/// Describes every database and query cloud of `sets`, saves the per-run matrices in
/// `descriptors_dir` and scores them with the official protocol.
fn describe_and_score(
    prepared: &Prepared,
    sets: &EvalSets,
    net: &FrozenNet,
    batch: usize,
    descriptors_dir: &Path,
) -> anyhow::Result<RecallResults> {
    let start = Instant::now();
    let descriptors = describe_sets(prepared, sets, net, batch)?;
    let seconds = start.elapsed().as_secs_f64();
    let n: usize = descriptors
        .database
        .iter()
        .map(Descriptors::rows)
        .sum::<usize>()
        + descriptors
            .queries
            .iter()
            .map(Descriptors::rows)
            .sum::<usize>();
    println!(
        "described {n} clouds in {seconds:.1} s ({:.1} ms per cloud)",
        1e3 * seconds / n.max(1) as f64
    );
    std::fs::create_dir_all(descriptors_dir)
        .with_context(|| format!("creating {}", descriptors_dir.display()))?;
    descriptors.save_dir(descriptors_dir)?;
    Ok(evaluate(sets, &descriptors)?)
}

/// Descriptors of every place of `sets`: all databases, then all queries, `batch` clouds per
/// forward, with a progress bar; split back into per-run matrices.
pub fn describe_sets(
    prepared: &Prepared,
    sets: &EvalSets,
    net: &FrozenNet,
    batch: usize,
) -> anyhow::Result<RunDescriptors> {
    let mut places: Vec<&Place> = Vec::new();
    for db in &sets.databases {
        places.extend(db.iter());
    }
    for q in &sets.queries {
        places.extend(q.iter().map(|q| &q.place));
    }
    let n_cells = net.config().n_cells;
    let dim = net.config().output_dim;
    let progress = ProgressBar::new(places.len() as u64);
    if let Ok(style) =
        ProgressStyle::with_template("{bar:40} {pos}/{len} clouds, {per_sec}, eta {eta}")
    {
        progress.set_style(style);
    }
    let rows = describe_many::<anyhow::Error, _, _>(
        net,
        places.len(),
        batch,
        |i| {
            let place = places[i];
            let path = prepared.cells_path(place);
            let cells = prepared
                .load_cells(place)
                .with_context(|| format!("cells of {}", place.file))?;
            if cells.len() != n_cells {
                bail!(
                    "{}: {} cells, the network expects {n_cells}",
                    path.display(),
                    cells.len()
                );
            }
            Ok(ndt_core::NdtCell::rows_f32(&cells))
        },
        |done| progress.set_position(done as u64),
    );
    progress.finish_and_clear();
    let rows = rows?;
    let mut offset = 0;
    let mut take = |len: usize, what: &str| -> anyhow::Result<Descriptors> {
        let d =
            Descriptors::from_vec(rows[offset * dim..(offset + len) * dim].to_vec(), dim, what)?;
        offset += len;
        Ok(d)
    };
    let database = sets
        .databases
        .iter()
        .map(|db| take(db.len(), "database descriptors"))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let queries = sets
        .queries
        .iter()
        .map(|q| take(q.len(), "query descriptors"))
        .collect::<anyhow::Result<Vec<_>>>()?;
    Ok(RunDescriptors { database, queries })
}

/// Retrieval maps of the first pair and of the pair with the lowest Recall@1.
fn write_maps(sets: &EvalSets, results: &RecallResults, out: &Path) -> anyhow::Result<()> {
    let scored: Vec<_> = results
        .pairs
        .iter()
        .filter(|p| !p.recall_at_n.is_empty())
        .collect();
    let mut chosen = Vec::new();
    if let Some(first) = scored.first() {
        chosen.push(*first);
    }
    if let Some(worst) = scored
        .iter()
        .min_by(|a, b| a.recall_at_n[0].total_cmp(&b.recall_at_n[0]))
        && !chosen.iter().any(|c| std::ptr::eq(*c, *worst))
    {
        chosen.push(*worst);
    }
    for pair in chosen {
        let path = out.join(format!(
            "retrieval_map_{}_{}.png",
            pair.database_run, pair.query_run
        ));
        plot_retrieval_map(sets, pair, &path)?;
    }
    Ok(())
}

/// Writes text atomically.
fn write_text(path: &Path, text: &str) -> anyhow::Result<()> {
    ndt_data::atomic::write_atomic(path, text.as_bytes())
        .with_context(|| format!("writing {}", path.display()))
}
