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
//! datasets come from `ndt_data::oxford::Prepared`, validation recall from `ndt_eval::evaluate`
//! (the official protocol).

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
    Ok(ndt_core::NdtCell::rows_f32(&cells))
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

    fn score(&self, d: &Descriptors) -> ndt_net::train::Result<ValidationScore> {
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

/// Average Recall@1 and Recall@1% (%) of descriptors laid out as [`EvalClouds`] does (every
/// run's database, then every run's queries), with the official protocol of `ndt_eval`.
fn recall(
    sets: &EvalSets,
    d: &Descriptors,
    db_offset: &[usize],
    query_offset: &[usize],
) -> ndt_net::train::Result<ValidationScore> {
    let err = |e: String| ndt_net::train::TrainError::Validation(e);
    let matrix = |start: usize, len: usize, name: &str| {
        if len == 0 {
            return Ok(ndt_index::Descriptors::empty(d.dim));
        }
        let rows = d.rows[start * d.dim..(start + len) * d.dim].to_vec();
        ndt_index::Descriptors::from_vec(rows, d.dim, name).map_err(|e| err(format!("{e:#}")))
    };
    let database = (0..sets.databases.len())
        .map(|r| matrix(db_offset[r], sets.databases[r].len(), "database"))
        .collect::<ndt_net::train::Result<Vec<_>>>()?;
    let queries = (0..sets.queries.len())
        .map(|r| matrix(query_offset[r], sets.queries[r].len(), "queries"))
        .collect::<ndt_net::train::Result<Vec<_>>>()?;
    let results = ndt_eval::evaluate(sets, &ndt_eval::RunDescriptors { database, queries })
        .map_err(|e| err(format!("{e:#}")))?;
    Ok(ValidationScore {
        recall_at_1: results
            .average_recall_at_n
            .first()
            .copied()
            .unwrap_or(f64::NAN),
        recall_at_1_percent: results.average_recall_at_1_percent,
    })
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
        let t_up = Instant::now();
        let report = optimizer.step(&grads, config.optimizer.lr)?;
        let t_update = t_up.elapsed().as_secs_f64();
        drop(grads);
        let total = t.elapsed().as_secs_f64();
        println!(
            "step {step}: {total:.3} s (forward {t_fwd:.3}, backward {t_bwd:.3}, optimiser {t_update:.4}, freeing the graph {:.3}), loss {value:.4}, {} tensors without gradient",
            total - t_fwd - t_bwd - t_update,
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

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use ndt_data::sets::EvalQuery;

    use super::*;

    fn place(i: usize) -> Place {
        Place {
            file: format!("p{i}.bin"),
            northing: i as f64,
            easting: 0.0,
        }
    }

    /// Two runs of 3 places (1-d descriptors): run 1's query 0 retrieves its true neighbour,
    /// query 1 does not (rank 2), query 2 has no true neighbour and is not evaluated.
    #[test]
    fn recall_follows_the_official_protocol() {
        let sets = EvalSets {
            run_names: vec!["a".into(), "b".into()],
            databases: vec![(0..3).map(place).collect(), (0..3).map(place).collect()],
            queries: vec![
                vec![EvalQuery {
                    place: place(0),
                    true_neighbours: BTreeMap::from([(1, vec![0])]),
                }],
                vec![
                    EvalQuery {
                        place: place(0),
                        true_neighbours: BTreeMap::from([(0, vec![0])]),
                    },
                    EvalQuery {
                        place: place(1),
                        true_neighbours: BTreeMap::from([(0, vec![2])]),
                    },
                    EvalQuery {
                        place: place(2),
                        true_neighbours: BTreeMap::new(),
                    },
                ],
            ],
        };
        // databases: run 0 at 0, 10, 20; run 1 at 0, 10, 20; queries: run 0: [0.1]; run 1: [0.2, 9.0, 5.0]
        let rows = vec![0.0, 10.0, 20.0, 0.0, 10.0, 20.0, 0.1, 0.2, 9.0, 5.0];
        let d = Descriptors { dim: 1, rows };
        let s = recall(&sets, &d, &[0, 3], &[6, 7]).expect("recall");
        // pair (db 0, queries 1): 1 of 2 -> 50 %; pair (db 1, queries 0): 1 of 1 -> 100 %.
        assert!((s.recall_at_1 - 75.0).abs() < 1e-12, "{s:?}");
        // k = max(round(3 / 100), 1) = 1: the same.
        assert!((s.recall_at_1_percent - 75.0).abs() < 1e-12, "{s:?}");
    }

    #[test]
    fn net_table_selects_a_preset_and_overrides_fields() -> anyhow::Result<()> {
        let t: toml::Table = toml::from_str("preset = \"paper\"\ndropout = 0.0\n")?;
        let cfg = net_config(Some(toml::Value::Table(t)))?;
        assert_eq!(
            cfg,
            NetConfig {
                dropout: 0.0,
                ..NetConfig::paper()
            }
        );
        assert_eq!(net_config(None)?, NetConfig::small());
        let t: toml::Table = toml::from_str("dropuot = 0.0\n")?;
        let err = net_config(Some(toml::Value::Table(t)))
            .unwrap_err()
            .to_string();
        assert!(err.contains("dropuot"), "{err}");
        Ok(())
    }
}
