//! `cargo xtask train`: trains a network on a prepared benchmark (`prepare-oxford` /
//! `prepare-synthetic`) with `ndt_net::train`, validating each epoch on the evaluation sets.
//!
//! ```text
//! cargo xtask train --data PREPARED --config CONFIG.toml --out RUN_DIR [--resume]
//! cargo xtask train --config CONFIG.toml --time-steps 3     # time training steps, no data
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
//! Glue only: batches, losses, optimisers, checkpoints and metrics live in `ndt_net::train`; the
//! datasets come from `ndt_data::oxford::Prepared`. Validation recall is computed here with the
//! official protocol (see [`recall`]) until `ndt-eval` exposes its recall function.

use std::borrow::Cow;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use candle_core::{Device, Tensor};
use indicatif::{ProgressBar, ProgressStyle};
use ndt_data::oxford::Prepared;
use ndt_data::sets::{EvalSets, Place, TrainingSet};
use ndt_net::train::{
    CloudSource, Descriptors, EpochRecord, Optimizer, RunOptions, StepRecord, TrainConfig,
    TrainObserver, TrainState, TrainableModel, TrainingSource, Validation, ValidationScore,
    batch_loss, train,
};
use ndt_net::{NdtTransformer, NetConfig};
use rayon::prelude::*;

/// Arguments of `cargo xtask train`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The prepared benchmark directory (holds manifest.json, training.json, evaluation.json).
    #[arg(long)]
    data: Option<PathBuf>,
    /// The training config (TOML); defaults (the paper's, small network) without it.
    #[arg(long)]
    config: Option<PathBuf>,
    /// The run directory: config, checkpoints, metrics, plot, final weights.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Continue the run in --out from its last checkpoint.
    #[arg(long)]
    resume: bool,
    /// Start from these weights (a file written by a previous run or the network's `save`).
    #[arg(long)]
    init: Option<PathBuf>,
    /// Skip the per-epoch validation.
    #[arg(long)]
    no_validation: bool,
    /// Instead of training: time this many training steps of the configured network and batch
    /// on random cells (no data needed) and print the step time and peak memory.
    #[arg(long)]
    time_steps: Option<usize>,
}

/// Runs `cargo xtask train`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let (config, net_cfg) = match &args.config {
        Some(path) => read_run_config(path)?,
        None => (TrainConfig::default(), NetConfig::small()),
    };
    if let Some(steps) = args.time_steps {
        return time_steps(&config, net_cfg, steps);
    }
    let (Some(data), Some(out)) = (&args.data, &args.out) else {
        bail!("--data PREPARED and --out RUN_DIR are required (or --time-steps N)");
    };
    let device = Device::Cpu;

    // The network: the run's own net.toml on resume (checked against the config's), else new.
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let net_path = out.join("net.toml");
    let net_text = toml::to_string(&net_cfg).context("serialising the network config")?;
    if args.resume && net_path.exists() {
        let previous = std::fs::read_to_string(&net_path)
            .with_context(|| format!("reading {}", net_path.display()))?;
        let previous: NetConfig =
            toml::from_str(&previous).with_context(|| format!("parsing {}", net_path.display()))?;
        if previous != net_cfg {
            bail!(
                "{}: the run was started with another network config",
                net_path.display()
            );
        }
    }
    ndt_net::train::write_atomic(&net_path, net_text.as_bytes())?;
    let net = NdtTransformer::new(net_cfg.clone(), &device)?;
    if let Some(init) = &args.init {
        net.import_weights(init)
            .with_context(|| format!("loading --init {}", init.display()))?;
    }

    let prepared = Prepared::open(data)
        .with_context(|| format!("opening prepared benchmark {}", data.display()))?;
    let set = prepared.training_set()?;
    let training = PreparedTraining::new(&prepared, set, net_cfg.n_cells);
    eprintln!(
        "training set: {} clouds, {} cells each; network: {} trainable parameters",
        training.set.len(),
        net_cfg.n_cells,
        net.num_trainable()
    );

    let eval = if args.no_validation {
        None
    } else {
        let sets = prepared.eval_sets()?;
        Some(EvalClouds::new(&prepared, sets, net_cfg.n_cells))
    };
    let validation = eval.as_ref().map(|e| Validation {
        clouds: e,
        score: Box::new(move |d: &Descriptors| Ok(e.score(d))),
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

/// Splits CONFIG.toml into the training config and the `[net]` table.
fn read_run_config(path: &Path) -> anyhow::Result<(TrainConfig, NetConfig)> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut table: toml::Table =
        toml::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    let net = table.remove("net");
    let train_text = toml::to_string(&table)?;
    let config = TrainConfig::from_toml_str(&train_text, path)?;
    let net = net_config(net).with_context(|| format!("{}: [net]", path.display()))?;
    Ok((config, net))
}

/// A `[net]` table: a preset and field overrides.
fn net_config(value: Option<toml::Value>) -> anyhow::Result<NetConfig> {
    let mut overrides = match value {
        None => toml::Table::new(),
        Some(toml::Value::Table(t)) => t,
        Some(other) => bail!("must be a table, got {other}"),
    };
    let preset = match overrides.remove("preset") {
        None => "small".to_string(),
        Some(toml::Value::String(s)) => s,
        Some(other) => bail!("preset must be a string, got {other}"),
    };
    let base = match preset.as_str() {
        "small" => NetConfig::small(),
        "paper" => NetConfig::paper(),
        "official_small" => NetConfig::official_small(),
        other => bail!("unknown preset {other:?} (small, paper, official_small)"),
    };
    let mut table = toml::Table::try_from(&base)?;
    for (key, v) in overrides {
        if !table.contains_key(&key) {
            bail!("unknown network setting {key:?}");
        }
        table.insert(key, v);
    }
    let cfg: NetConfig = toml::Value::Table(table).try_into()?;
    cfg.validate()?;
    Ok(cfg)
}

/// Converts stored cells to the network's `[n_cells, 12]` f32 rows.
fn load_rows(
    prepared: &Prepared,
    place: &Place,
    n_cells: usize,
    item: usize,
) -> ndt_net::train::Result<Vec<f32>> {
    let cells = prepared
        .load_cells(place)
        .map_err(|e| ndt_net::train::TrainError::Source {
            item,
            message: format!("{e:#}"),
        })?;
    if cells.len() != n_cells {
        return Err(ndt_net::train::TrainError::Source {
            item,
            message: format!(
                "{}: {} cells, the network expects {n_cells}",
                prepared.cells_path(place).display(),
                cells.len()
            ),
        });
    }
    Ok(cells
        .iter()
        .flat_map(|c| c.to_row12().map(|x| x as f32))
        .collect())
}

/// The training set of a prepared benchmark as a `TrainingSource`.
struct PreparedTraining<'a> {
    prepared: &'a Prepared,
    set: TrainingSet,
    n_cells: usize,
}

impl<'a> PreparedTraining<'a> {
    fn new(prepared: &'a Prepared, set: TrainingSet, n_cells: usize) -> Self {
        Self {
            prepared,
            set,
            n_cells,
        }
    }
}

impl CloudSource for PreparedTraining<'_> {
    fn len(&self) -> usize {
        self.set.len()
    }

    fn n_cells(&self) -> usize {
        self.n_cells
    }

    fn load_cells(&self, item: usize) -> ndt_net::train::Result<Vec<f32>> {
        load_rows(self.prepared, &self.set.places[item], self.n_cells, item)
    }
}

impl TrainingSource for PreparedTraining<'_> {
    fn positives(&self, item: usize) -> &[usize] {
        &self.set.positives[item]
    }

    fn negatives(&self, item: usize) -> Cow<'_, [usize]> {
        Cow::Owned(self.set.negatives(item).collect())
    }

    fn negative_count(&self, item: usize) -> usize {
        self.set.len() - self.set.near[item].len()
    }
}

/// Every evaluation cloud, databases of all runs first, then the queries of all runs.
struct EvalClouds<'a> {
    prepared: &'a Prepared,
    sets: EvalSets,
    n_cells: usize,
    /// `(run, index)` of cloud `i` and whether it is a query.
    items: Vec<(usize, usize, bool)>,
    /// First cloud index of each run's database.
    db_offset: Vec<usize>,
    /// First cloud index of each run's queries.
    query_offset: Vec<usize>,
}

impl<'a> EvalClouds<'a> {
    fn new(prepared: &'a Prepared, sets: EvalSets, n_cells: usize) -> Self {
        let mut items = Vec::new();
        let mut db_offset = Vec::new();
        let mut query_offset = Vec::new();
        for (run, db) in sets.databases.iter().enumerate() {
            db_offset.push(items.len());
            items.extend((0..db.len()).map(|i| (run, i, false)));
        }
        for (run, q) in sets.queries.iter().enumerate() {
            query_offset.push(items.len());
            items.extend((0..q.len()).map(|i| (run, i, true)));
        }
        Self {
            prepared,
            sets,
            n_cells,
            items,
            db_offset,
            query_offset,
        }
    }

    fn score(&self, d: &Descriptors) -> ValidationScore {
        recall(&self.sets, d, &self.db_offset, &self.query_offset)
    }
}

impl CloudSource for EvalClouds<'_> {
    fn len(&self) -> usize {
        self.items.len()
    }

    fn n_cells(&self) -> usize {
        self.n_cells
    }

    fn load_cells(&self, item: usize) -> ndt_net::train::Result<Vec<f32>> {
        let (run, i, query) = self.items[item];
        let place = if query {
            &self.sets.queries[run][i].place
        } else {
            &self.sets.databases[run][i]
        };
        load_rows(self.prepared, place, self.n_cells, item)
    }
}

/// Average Recall@1 and Recall@1% (%) with the official protocol (PointNetVLAD
/// `evaluate.py`): for every ordered pair of runs (database m, queries n), m != n, each query of
/// n with at least one true neighbour in m retrieves its `k = max(round(|db_m| / 100), 1)`
/// nearest database descriptors (Euclidean); Recall@1 counts a true neighbour at rank 1,
/// Recall@1% one within the k. Per-pair recalls are averaged over the pairs that have at least
/// one evaluated query.
fn recall(
    sets: &EvalSets,
    d: &Descriptors,
    db_offset: &[usize],
    query_offset: &[usize],
) -> ValidationScore {
    let runs = sets.databases.len();
    let mut pairs = Vec::new();
    for m in 0..runs {
        for n in 0..runs {
            if m != n {
                pairs.push((m, n));
            }
        }
    }
    let per_pair: Vec<Option<(f64, f64)>> = pairs
        .par_iter()
        .map(|&(m, n)| {
            let db_len = sets.databases[m].len();
            if db_len == 0 {
                return None;
            }
            let k = ((db_len as f64 / 100.0).round() as usize).max(1);
            let (mut evaluated, mut hit1, mut hit1p) = (0usize, 0usize, 0usize);
            for (j, q) in sets.queries[n].iter().enumerate() {
                let Some(truth) = q.true_neighbours.get(&m).filter(|t| !t.is_empty()) else {
                    continue;
                };
                evaluated += 1;
                let qi = query_offset[n] + j;
                let mut dist: Vec<(f64, usize)> = (0..db_len)
                    .map(|i| (d.sq_distance(qi, db_offset[m] + i), i))
                    .collect();
                let k = k.min(db_len);
                dist.select_nth_unstable_by(k - 1, |a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
                let top = &mut dist[..k];
                top.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
                if truth.contains(&top[0].1) {
                    hit1 += 1;
                }
                if top.iter().any(|(_, i)| truth.contains(i)) {
                    hit1p += 1;
                }
            }
            (evaluated > 0).then(|| {
                (
                    100.0 * hit1 as f64 / evaluated as f64,
                    100.0 * hit1p as f64 / evaluated as f64,
                )
            })
        })
        .collect();
    let scored: Vec<(f64, f64)> = per_pair.into_iter().flatten().collect();
    let n = scored.len().max(1) as f64;
    ValidationScore {
        recall_at_1: scored.iter().map(|s| s.0).sum::<f64>() / n,
        recall_at_1_percent: scored.iter().map(|s| s.1).sum::<f64>() / n,
    }
}

/// Progress bar per epoch (loss, steps/s, ETA) and one line per epoch.
#[derive(Default)]
struct Progress {
    bar: Option<ProgressBar>,
}

impl Progress {
    fn finish(&mut self) {
        if let Some(bar) = self.bar.take() {
            bar.finish_and_clear();
        }
    }

    fn println(&self, text: &str) {
        match &self.bar {
            Some(bar) => bar.println(text),
            None => eprintln!("{text}"),
        }
    }
}

impl TrainObserver for Progress {
    fn run_start(&mut self, state: &TrainState, config: &TrainConfig) {
        self.println(&format!(
            "run: epochs {}, starting at epoch {} step {} (global step {}), {} clouds per step",
            config.epochs,
            state.epoch,
            state.step,
            state.global_step,
            config.batch.clouds_per_step()
        ));
    }

    fn epoch_start(&mut self, epoch: usize, steps: usize, first_step: usize) {
        self.finish();
        let bar = ProgressBar::new(steps as u64);
        if let Ok(style) = ProgressStyle::with_template(
            "{prefix} [{bar:30}] {pos}/{len} {msg} {per_sec} ETA {eta}",
        ) {
            bar.set_style(style.progress_chars("=> "));
        }
        bar.set_prefix(format!("epoch {epoch}"));
        bar.set_position(first_step as u64);
        bar.reset_eta();
        self.bar = Some(bar);
    }

    fn step(&mut self, r: &StepRecord) {
        if let Some(bar) = &self.bar {
            bar.set_message(format!("loss {:.4} lr {:.1e}", r.loss, r.lr));
            bar.set_position((r.step + 1) as u64);
        }
    }

    fn epoch_end(&mut self, r: &EpochRecord) {
        let recall = match (r.recall_at_1, r.recall_at_1_percent) {
            (Some(a), Some(b)) => format!(", AR@1 {a:.2}% AR@1% {b:.2}% ({:.0} s)", r.validation_s),
            _ => String::new(),
        };
        self.println(&format!(
            "epoch {}: mean loss {:.4}, {} steps, lr {:.1e}, skipped queries {} (few positives) {} (few negatives){recall}, {:.0} s total",
            r.epoch,
            r.mean_loss,
            r.steps,
            r.lr,
            r.skipped_few_positives,
            r.skipped_few_negatives,
            r.elapsed_s
        ));
    }

    fn message(&mut self, text: &str) {
        if !text.starts_with("checkpoint:") {
            self.println(text);
        }
    }
}

/// Peak resident memory of this process (Linux `VmHWM`), MiB.
fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

/// Times `steps` training steps (forward, loss, backward, optimiser) on random cells.
fn time_steps(config: &TrainConfig, net_cfg: NetConfig, steps: usize) -> anyhow::Result<()> {
    use rand::{Rng, SeedableRng};
    let device = Device::Cpu;
    let net = NdtTransformer::new(net_cfg.clone(), &device)?;
    let mut optimizer = Optimizer::new(net.trainable_vars(), &config.optimizer, true)?;
    let clouds = config.batch.clouds_per_step();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(config.seed);
    let cells: Vec<f32> = (0..clouds * net_cfg.n_cells)
        .flat_map(|_| {
            let mut c = [0f32; 12];
            for x in &mut c[..3] {
                *x = rng.random_range(-1.0..1.0);
            }
            for (i, x) in c[3..].iter_mut().enumerate() {
                *x = if i % 4 == 0 { 1e-4 } else { 0.0 };
            }
            c
        })
        .collect();
    let x = Tensor::from_vec(cells, (clouds, net_cfg.n_cells, 12), &device)?;
    println!(
        "timing {steps} training steps: {clouds} clouds x {} cells, {} trainable parameters, {} rayon threads",
        net_cfg.n_cells,
        net.num_trainable(),
        rayon::current_num_threads()
    );
    let mut times = Vec::new();
    for step in 0..steps {
        let t = Instant::now();
        let d = TrainableModel::forward_train(&net, &x, step as u64)?;
        let t_fwd = t.elapsed().as_secs_f64();
        let loss = batch_loss(&d, &config.batch, &config.loss)?;
        let value = loss.to_scalar::<f32>()?;
        let grads = loss.backward()?;
        let t_bwd = t.elapsed().as_secs_f64() - t_fwd;
        drop((loss, d));
        let report = optimizer.step(&grads, config.optimizer.lr)?;
        drop(grads);
        let total = t.elapsed().as_secs_f64();
        println!(
            "step {step}: {total:.3} s (forward {t_fwd:.3}, backward {t_bwd:.3}, update {:.3}), loss {value:.4}, {} tensors without gradient",
            total - t_fwd - t_bwd,
            report.without_grad.len()
        );
        times.push(total);
    }
    if times.len() > 1 {
        let rest = &times[1..];
        println!(
            "mean of steps 1..: {:.3} s/step, min {:.3} s",
            rest.iter().sum::<f64>() / rest.len() as f64,
            rest.iter().copied().fold(f64::MAX, f64::min)
        );
    }
    if let Some(mib) = peak_rss_mib() {
        println!("peak resident memory: {mib:.0} MiB");
    }
    Ok(())
}
