//! End-to-end tests of `ndt_net::train::train` on tiny data: an interrupted and resumed run ends
//! bit-identical to an uninterrupted one; training lowers the loss; the real network trains
//! (every parameter gets a gradient, the weights reload); the run directory is complete.

use std::path::Path;

use candle_core::{DType, Device, Tensor, Var};
use ndt_net::train::{
    BatchSampler, CloudSource, Descriptors, InMemorySource, LossKind, OptimizerKind, Record,
    RunOptions, TrainConfig, TrainError, TrainObserver, TrainableModel, Validation,
    ValidationScore, load_batch, plan_epoch, plan_step, read_metrics, read_state, step_loss, train,
};
use ndt_net::{NdtTransformer, NetConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

type TestResult = Result<(), Box<dyn std::error::Error>>;

/// A stand-in network: per-cell `relu(x W1 + b1)`, seeded dropout, mean over cells, centred
/// by the batch mean in training (running mean kept as a buffer, used in eval), then `W2`.
struct Tiny {
    w1: Var,
    b1: Var,
    w2: Var,
    running: Var,
    n_cells: usize,
    device: Device,
}

impl Tiny {
    fn new(n_cells: usize, hidden: usize, dim: usize, seed: u64) -> candle_core::Result<Self> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut init =
            |n: usize, a: f32| -> Vec<f32> { (0..n).map(|_| rng.random_range(-a..a)).collect() };
        let device = Device::Cpu;
        Ok(Self {
            w1: Var::from_vec(init(12 * hidden, 0.5), (12, hidden), &device)?,
            b1: Var::from_vec(init(hidden, 0.1), hidden, &device)?,
            w2: Var::from_vec(init(hidden * dim, 0.5), (hidden, dim), &device)?,
            running: Var::zeros(hidden, DType::F32, &device)?,
            n_cells,
            device,
        })
    }

    fn features(&self, cells: &Tensor) -> candle_core::Result<Tensor> {
        cells
            .broadcast_matmul(self.w1.as_tensor())?
            .broadcast_add(self.b1.as_tensor())?
            .relu()
    }
}

impl TrainableModel for Tiny {
    fn trainable_vars(&self) -> Vec<(String, Var)> {
        vec![
            ("w1".into(), self.w1.clone()),
            ("b1".into(), self.b1.clone()),
            ("w2".into(), self.w2.clone()),
        ]
    }

    fn state_vars(&self) -> Vec<(String, Var)> {
        let mut v = self.trainable_vars();
        v.push(("running".into(), self.running.clone()));
        v
    }

    fn forward_train(&self, cells: &Tensor, step_key: u64) -> ndt_net::train::Result<Tensor> {
        let f = self.features(cells)?;
        let mut rng =
            ChaCha8Rng::seed_from_u64(0xD0 ^ step_key.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let mask: Vec<f32> = (0..f.elem_count())
            .map(|_| {
                if rng.random::<f32>() < 0.1 {
                    0.0
                } else {
                    1.0 / 0.9
                }
            })
            .collect();
        let mask = Tensor::from_vec(mask, f.shape(), &self.device)?;
        let f = (f * mask)?;
        let g = f.mean(1)?; // [B, h]
        let batch_mean = g.mean_keepdim(0)?;
        let new_running =
            ((self.running.as_tensor() * 0.9)? + (batch_mean.squeeze(0)?.detach() * 0.1)?)?;
        self.running.set(&new_running)?;
        Ok(g.broadcast_sub(&batch_mean)?.matmul(self.w2.as_tensor())?)
    }

    fn forward_eval(&self, cells: &Tensor) -> ndt_net::train::Result<Tensor> {
        let g = self.features(cells)?.mean(1)?;
        Ok(g.broadcast_sub(self.running.as_tensor())?
            .matmul(self.w2.as_tensor())?)
    }

    fn device(&self) -> &Device {
        &self.device
    }

    fn n_cells(&self) -> usize {
        self.n_cells
    }

    fn save_weights(&self, path: &Path) -> ndt_net::train::Result<()> {
        let map: std::collections::HashMap<String, Tensor> = self
            .state_vars()
            .into_iter()
            .map(|(n, v)| (n, v.as_tensor().clone()))
            .collect();
        candle_core::safetensors::save(&map, path)?;
        Ok(())
    }
}

/// `places` places on a 30 m grid, `visits` noisy visits of each: a place's visits share a base
/// cloud, so they are positives of each other and learnable.
fn places(
    n_places: usize,
    visits: usize,
    n_cells: usize,
    noise: f32,
) -> Result<InMemorySource, TrainError> {
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let (mut clouds, mut pos) = (Vec::new(), Vec::new());
    let side = (n_places as f64).sqrt().ceil() as usize;
    for p in 0..n_places {
        let base: Vec<f32> = (0..n_cells * 12)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        for _ in 0..visits {
            clouds.push(
                base.iter()
                    .map(|&x| x + rng.random_range(-noise..noise))
                    .collect(),
            );
            pos.push([(p % side) as f64 * 30.0, (p / side) as f64 * 30.0]);
        }
    }
    InMemorySource::from_positions(n_cells, clouds, &pos, 10.0, 50.0)
}

fn small_config() -> TrainConfig {
    let mut c = TrainConfig::default();
    c.batch.negatives_per_query = 4;
    c.optimizer.lr = 1e-2;
    c.epochs = 3;
    c.max_steps_per_epoch = Some(4);
    c.schedule.milestones = vec![2];
    c.mining.start_epoch = Some(1);
    c.mining.refresh_every_steps = 3;
    c.mining.sample_negatives = 6;
    c.mining.hard_negatives = 2;
    c.mining.cache_batch = 5;
    c.augment.enabled = true;
    c.checkpoint.every_steps = 2;
    c
}

fn state_bits(model: &dyn TrainableModel) -> Result<Vec<(String, Vec<u32>)>, candle_core::Error> {
    let mut out = Vec::new();
    for (name, var) in model.state_vars() {
        let v = var.as_tensor().flatten_all()?.to_vec1::<f32>()?;
        out.push((name, v.iter().map(|x| x.to_bits()).collect()));
    }
    Ok(out)
}

fn step_losses(dir: &Path) -> Result<Vec<(usize, u64)>, TrainError> {
    Ok(read_metrics(&dir.join("metrics.jsonl"))?
        .into_iter()
        .filter_map(|r| match r {
            Record::Step(s) => Some((s.global_step, s.loss.to_bits())),
            Record::Epoch(_) => None,
        })
        .collect())
}

/// A toy score: AR@1 = share of clouds whose nearest other cloud is a positive.
fn nearest_is_positive(source: &InMemorySource, d: &Descriptors) -> ValidationScore {
    let n = d.len();
    let mut hits = 0;
    for i in 0..n {
        let best = (0..n)
            .filter(|&j| j != i)
            .min_by(|&a, &b| d.sq_distance(i, a).total_cmp(&d.sq_distance(i, b)))
            .unwrap_or(i);
        hits += usize::from(source.positives[i].contains(&best));
    }
    let r = 100.0 * hits as f64 / n as f64;
    ValidationScore {
        recall_at_1: r,
        recall_at_1_percent: r,
    }
}

#[test]
fn interrupted_and_resumed_run_is_bit_identical() -> TestResult {
    let source = places(8, 3, 6, 0.05)?;
    let config = small_config();
    let tmp = tempfile::tempdir()?;

    let full_dir = tmp.path().join("full");
    let full = Tiny::new(6, 8, 4, 1)?;
    let summary = train(
        &full,
        &source,
        None,
        &config,
        &RunOptions::new(&full_dir),
        &mut ndt_net::train::NoObserver,
    )?;
    assert!(summary.finished);
    assert_eq!(summary.global_step, 12);

    // Interrupted twice: at the end of epoch 0 (before its epoch record) and in the middle of a
    // mining segment of epoch 1 (the latent cache comes from the checkpoint); resumed with a
    // different prefetch depth.
    let dir = tmp.path().join("interrupted");
    let mut stops = vec![Some(4), Some(2), None];
    let mut resume = false;
    let mut last = None;
    for (i, stop) in stops.drain(..).enumerate() {
        let model = Tiny::new(6, 8, 4, 1)?; // a fresh process: weights come from the checkpoint
        let mut c = config.clone();
        c.loader.prefetch = 1 + 2 * i;
        let opts = RunOptions {
            resume,
            stop_after_steps: stop,
            ..RunOptions::new(&dir)
        };
        let s = train(
            &model,
            &source,
            None,
            &c,
            &opts,
            &mut ndt_net::train::NoObserver,
        )?;
        assert_eq!(s.finished, stop.is_none());
        if i == 1 {
            let st = read_state(&dir.join("checkpoints/latest.safetensors"))?;
            assert_eq!((st.epoch, st.step, st.global_step), (1, 2, 6));
            assert!(st.has_latent_cache);
        }
        resume = true;
        last = Some(model);
    }
    let resumed = last.expect("ran");
    assert_eq!(
        state_bits(&full)?,
        state_bits(&resumed)?,
        "weights and buffers differ"
    );
    let a = step_losses(&full_dir)?;
    assert_eq!(a.len(), 12);
    assert_eq!(
        a,
        step_losses(&dir)?,
        "the metrics of the resumed run differ"
    );
    assert_eq!(
        std::fs::read(full_dir.join("weights.safetensors"))?,
        std::fs::read(dir.join("weights.safetensors"))?
    );

    // Resuming a finished run changes nothing; a fresh run in a used directory is refused; a
    // different config is refused.
    let opts = RunOptions {
        resume: true,
        ..RunOptions::new(&dir)
    };
    let again = Tiny::new(6, 8, 4, 1)?;
    assert!(
        train(
            &again,
            &source,
            None,
            &config,
            &opts,
            &mut ndt_net::train::NoObserver
        )?
        .finished
    );
    assert_eq!(state_bits(&again)?, state_bits(&full)?);
    let err = train(
        &again,
        &source,
        None,
        &config,
        &RunOptions::new(&dir),
        &mut ndt_net::train::NoObserver,
    )
    .unwrap_err();
    assert!(
        err.to_string().contains("already holds a checkpoint"),
        "{err}"
    );
    let mut other = config.clone();
    other.optimizer.lr = 1e-3;
    let err = train(
        &again,
        &source,
        None,
        &other,
        &opts,
        &mut ndt_net::train::NoObserver,
    )
    .unwrap_err();
    assert!(err.to_string().contains("different config"), "{err}");
    Ok(())
}

/// Mean eval-mode loss over the steps of epoch 0's plan.
fn eval_loss(
    model: &dyn TrainableModel,
    source: &InMemorySource,
    config: &TrainConfig,
) -> Result<f64, Box<dyn std::error::Error>> {
    let epoch = plan_epoch(source, config, 0);
    let mut sum = 0.0;
    for step in 0..epoch.steps {
        let plan = plan_step(source, config, &epoch, step, None);
        let items = plan.items();
        let cells = load_batch(source, &items, |_, _| {})?;
        let x = Tensor::from_vec(cells, (items.len(), source.n_cells(), 12), &Device::Cpu)?;
        let d = model.forward_eval(&x)?;
        let loss = step_loss(&d, plan.relations.as_ref(), &config.batch, &config.loss)?;
        sum += f64::from(loss.to_scalar::<f32>()?);
    }
    Ok(sum / epoch.steps as f64)
}

#[test]
fn a_few_steps_lower_the_loss_and_validation_is_recorded() -> TestResult {
    let source = places(12, 3, 6, 0.3)?;
    let mut config = small_config();
    config.epochs = 4;
    config.max_steps_per_epoch = None;
    config.augment.enabled = false;
    config.mining.start_epoch = None;
    let model = Tiny::new(6, 16, 8, 2)?;
    let before = eval_loss(&model, &source, &config)?;
    let dir = tempfile::tempdir()?;
    let validation = Validation {
        clouds: &source,
        score: Box::new(|d: &Descriptors| Ok(nearest_is_positive(&source, d))),
    };
    let summary = train(
        &model,
        &source,
        Some(validation),
        &config,
        &RunOptions::new(dir.path()),
        &mut ndt_net::train::NoObserver,
    )?;
    let after = eval_loss(&model, &source, &config)?;
    assert!(
        summary.finished && summary.global_step == 4 * 18,
        "{summary:?}"
    );
    assert!(after < 0.5 * before, "loss {before} -> {after}");
    let epochs: Vec<_> = read_metrics(&dir.path().join("metrics.jsonl"))?
        .into_iter()
        .filter_map(|r| {
            if let Record::Epoch(e) = r {
                Some(e)
            } else {
                None
            }
        })
        .collect();
    assert_eq!(epochs.len(), 4);
    assert!(epochs.iter().all(|e| e.recall_at_1.is_some()));
    assert!(epochs[3].mean_loss < epochs[0].mean_loss);
    for f in [
        "config.toml",
        "metrics.jsonl",
        "plot.png",
        "weights.safetensors",
        "summary.json",
        "checkpoints/latest.safetensors",
    ] {
        assert!(dir.path().join(f).is_file(), "{f} missing");
    }
    let png = std::fs::read(dir.path().join("plot.png"))?;
    assert_eq!(&png[1..4], b"PNG");
    Ok(())
}

#[test]
fn triplet_loss_and_sgd_also_train() -> TestResult {
    let source = places(12, 3, 6, 0.3)?;
    let mut config = small_config();
    config.loss.kind = LossKind::Triplet;
    config.batch.other_negative = false;
    config.optimizer.kind = OptimizerKind::Sgd;
    config.optimizer.lr = 0.05;
    config.epochs = 4;
    config.max_steps_per_epoch = None;
    config.mining.start_epoch = None;
    config.augment.enabled = false;
    let model = Tiny::new(6, 16, 8, 2)?;
    let before = eval_loss(&model, &source, &config)?;
    let dir = tempfile::tempdir()?;
    train(
        &model,
        &source,
        None,
        &config,
        &RunOptions::new(dir.path()),
        &mut ndt_net::train::NoObserver,
    )?;
    let after = eval_loss(&model, &source, &config)?;
    assert!(after < 0.5 * before, "loss {before} -> {after}");
    Ok(())
}

#[test]
fn batch_hard_loss_trains_with_pairs_and_no_sampled_negatives() -> TestResult {
    let source = places(12, 3, 6, 0.3)?;
    let mut config = small_config();
    config.loss.kind = LossKind::BatchHard;
    config.batch.queries_per_step = 6;
    config.batch.positives_per_query = 1;
    config.batch.negatives_per_query = 0;
    config.batch.other_negative = false;
    config.epochs = 4;
    config.max_steps_per_epoch = None;
    config.mining.start_epoch = None;
    config.augment.enabled = false;
    config.validate(Path::new("test.toml"))?;
    let model = Tiny::new(6, 16, 8, 2)?;
    let before = eval_loss(&model, &source, &config)?;
    let dir = tempfile::tempdir()?;
    let summary = train(
        &model,
        &source,
        None,
        &config,
        &RunOptions::new(dir.path()),
        &mut ndt_net::train::NoObserver,
    )?;
    assert!(
        summary.finished && summary.global_step == 4 * 6,
        "{summary:?}"
    );
    let after = eval_loss(&model, &source, &config)?;
    assert!(
        before > 0.0 && after < 0.5 * before,
        "loss {before} -> {after}"
    );
    Ok(())
}

#[derive(Default)]
struct Messages(Vec<String>);

impl TrainObserver for Messages {
    fn message(&mut self, text: &str) {
        self.0.push(text.to_string());
    }
}

#[test]
fn the_real_network_trains_every_parameter_and_reloads() -> TestResult {
    let net_cfg = NetConfig {
        n_cells: 8,
        d_model: 16,
        heads: 2,
        feed_forward: 32,
        layers: 1,
        emb_dims: 16,
        clusters: 4,
        output_dim: 8,
        ..NetConfig::paper()
    };
    let net = NdtTransformer::new(net_cfg, &Device::Cpu)?;
    let mut source = places(8, 3, 8, 0.05)?;
    for c in &mut source.clouds {
        for cell in c.chunks_mut(12) {
            for x in &mut cell[3..] {
                *x *= 1e-3; // covariances in the scale the network expects before cov_scale
            }
        }
    }
    let mut config = small_config();
    config.epochs = 1;
    config.max_steps_per_epoch = Some(2);
    config.optimizer.lr = 1e-3;
    let before: Vec<f32> = net.named_tensors()["net_vlad.hidden1_weights"]
        .as_tensor()
        .flatten_all()?
        .to_vec1()?;
    let dir = tempfile::tempdir()?;
    let mut messages = Messages::default();
    let summary = train(
        &net,
        &source,
        None,
        &config,
        &RunOptions::new(dir.path()),
        &mut messages,
    )?;
    assert!(summary.finished && summary.global_step == 2);
    assert!(
        summary.last_loss.is_some_and(|l| l.is_finite() && l > 0.0),
        "{summary:?}"
    );
    assert!(
        !messages.0.iter().any(|m| m.contains("no gradient")),
        "{:?}",
        messages.0
    );
    let after: Vec<f32> = net.named_tensors()["net_vlad.hidden1_weights"]
        .as_tensor()
        .flatten_all()?
        .to_vec1()?;
    assert_ne!(before, after);
    let reloaded = NdtTransformer::load(dir.path().join("weights.safetensors"), &Device::Cpu)?;
    let x = Tensor::from_vec(source.clouds[0].clone(), (1, 8, 12), &Device::Cpu)?;
    let a = net.forward_t(&x, false)?.flatten_all()?.to_vec1::<f32>()?;
    let b = reloaded
        .forward_t(&x, false)?
        .flatten_all()?
        .to_vec1::<f32>()?;
    assert_eq!(a, b);
    Ok(())
}

#[test]
fn checkpoint_round_trips_model_optimizer_and_cache() -> TestResult {
    use ndt_net::train::{
        Optimizer, OptimizerConfig, TrainState, load_checkpoint, save_checkpoint,
    };
    let source = places(4, 3, 6, 0.05)?;
    let x = Tensor::from_vec(
        load_batch(&source, &[0, 1, 2, 3], |_, _| {})?,
        (4, 6, 12),
        &Device::Cpu,
    )?;
    let step =
        |m: &Tiny, opt: &mut Optimizer, key: u64| -> Result<(), Box<dyn std::error::Error>> {
            let loss = m.forward_train(&x, key)?.sqr()?.sum_all()?;
            opt.step(&loss.backward()?, 1e-2)?;
            Ok(())
        };
    let a = Tiny::new(6, 8, 4, 3)?;
    let mut opt_a = Optimizer::new(a.trainable_vars(), &OptimizerConfig::default(), true)?;
    for k in 0..3 {
        step(&a, &mut opt_a, k)?;
    }
    let cache = Descriptors {
        dim: 2,
        rows: vec![0.5, -1.0, 2.0, 3.5, 1e-7, 9.0],
    };
    let mut state = TrainState::fresh(42, 1e-5);
    (state.epoch, state.step, state.global_step) = (2, 5, 17);
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("ck.safetensors");
    save_checkpoint(&path, &a, &opt_a, &state, Some(&cache))?;

    let b = Tiny::new(6, 8, 4, 99)?; // different weights, fresh moments
    let mut opt_b = Optimizer::new(b.trainable_vars(), &OptimizerConfig::default(), false)?;
    let (state_b, cache_b) = load_checkpoint(&path, &b, &mut opt_b)?;
    assert_eq!(
        (state_b.epoch, state_b.step, state_b.global_step),
        (2, 5, 17)
    );
    assert_eq!(
        state_b
            .optimizer_steps
            .values()
            .copied()
            .collect::<Vec<_>>(),
        vec![3, 3, 3]
    );
    assert_eq!(cache_b.as_ref(), Some(&cache));
    assert_eq!(state_bits(&a)?, state_bits(&b)?);
    // One more step from the restored state matches (moments and step counts restored; the
    // fused and tensor optimiser paths agree to rounding).
    step(&a, &mut opt_a, 3)?;
    step(&b, &mut opt_b, 3)?;
    for ((n, va), (_, vb)) in a.state_vars().iter().zip(b.state_vars().iter()) {
        let (va, vb) = (
            va.as_tensor().flatten_all()?.to_vec1::<f32>()?,
            vb.as_tensor().flatten_all()?.to_vec1::<f32>()?,
        );
        for (x, y) in va.iter().zip(&vb) {
            assert!((x - y).abs() <= 1e-6 * (1.0 + x.abs()), "{n}: {x} vs {y}");
        }
    }
    // A truncated file is an error naming the file.
    let bytes = std::fs::read(&path)?;
    std::fs::write(&path, &bytes[..bytes.len() / 2])?;
    let err = load_checkpoint(&path, &b, &mut opt_b)
        .unwrap_err()
        .to_string();
    assert!(err.contains("ck.safetensors"), "{err}");
    Ok(())
}

/// Sleeps in every step, so that a session's training time is known to be long.
struct SlowSteps(std::time::Duration);

impl TrainObserver for SlowSteps {
    fn step(&mut self, _record: &ndt_net::train::StepRecord) {
        std::thread::sleep(self.0);
    }
}

#[test]
fn the_time_limit_counts_every_session_of_a_resumed_run() -> TestResult {
    let source = places(8, 3, 6, 0.05)?;
    let mut config = small_config();
    config.max_wall_time_s = Some(0.5);
    let dir = tempfile::tempdir()?;
    let latest = dir.path().join("checkpoints/latest.safetensors");
    let run = |config: &TrainConfig, resume: bool, observer: &mut dyn TrainObserver| {
        let opts = RunOptions {
            resume,
            ..RunOptions::new(dir.path())
        };
        train(
            &Tiny::new(6, 8, 4, 1)?,
            &source,
            None,
            config,
            &opts,
            observer,
        )
    };

    // 0.3 s per step: the 0.5 s budget is spent after the second step.
    let first = run(
        &config,
        false,
        &mut SlowSteps(std::time::Duration::from_millis(300)),
    )?;
    assert!(!first.finished);
    assert!(
        first
            .stopped
            .as_deref()
            .is_some_and(|s| s.contains("time limit"))
    );
    let st1 = read_state(&latest)?;
    assert_eq!(st1.global_step, 2);
    assert!(st1.elapsed_s >= 0.6, "{}", st1.elapsed_s);

    // Resumed with the same budget: it is spent, no step is made and the checkpoint stays.
    let again = run(&config, true, &mut ndt_net::train::NoObserver)?;
    assert!(!again.finished);
    assert_eq!(again.global_step, 2, "{again:?}");
    assert!(
        again
            .stopped
            .as_deref()
            .is_some_and(|s| s.contains("already reached")),
        "{:?}",
        again.stopped
    );
    assert_eq!(read_state(&latest)?, st1);

    // A larger budget continues it; the time trained adds up over the sessions.
    config.max_wall_time_s = Some(st1.elapsed_s + 600.0);
    let start = std::time::Instant::now();
    let last = run(&config, true, &mut ndt_net::train::NoObserver)?;
    let session_s = start.elapsed().as_secs_f64();
    assert!(last.finished);
    assert_eq!(last.global_step, 12);
    let st = read_state(&latest)?;
    assert!(
        st.elapsed_s >= st1.elapsed_s && st.elapsed_s <= st1.elapsed_s + session_s,
        "{} s after {} s and a session of {session_s} s",
        st.elapsed_s,
        st1.elapsed_s
    );
    assert!((last.elapsed_s - st.elapsed_s).abs() <= session_s);
    Ok(())
}

/// The MinkLoc3Dv2 recipe on the toy model: truncated Smooth-AP over `place_pairs` batches of
/// 12 clouds, multi-staged in chunks of 5 (5 + 5 + 2). It lowers the loss; an interrupted run
/// (stopped between checkpoints' epochs) resumed from its checkpoint ends bit-identical to an
/// uninterrupted one.
#[test]
fn smooth_ap_with_place_pairs_and_multi_stage_trains_and_resumes_bit_identical() -> TestResult {
    let source = places(12, 3, 6, 0.3)?;
    let mut config = small_config();
    config.loss.kind = LossKind::SmoothAp;
    config.loss.smooth_ap.tau = 0.1;
    config.batch.sampler = BatchSampler::PlacePairs;
    config.batch.queries_per_step = 6;
    config.batch.split_size = Some(5);
    config.optimizer.lr = 3e-2;
    config.epochs = 6;
    config.max_steps_per_epoch = None;
    config.mining.start_epoch = None;
    config.augment.enabled = false;
    config.validate(Path::new("test.toml"))?;
    // 12 places of 3 visits: per place the first unused visit pairs with another, the third
    // (all its positives used) with one of them: 24 pairs, 4 steps of 6 pairs per epoch.
    let epoch = plan_epoch(&source, &config, 0);
    assert_eq!((epoch.pairs.len(), epoch.steps), (24, 4));
    for &(a, b) in &epoch.pairs {
        assert!(
            source.positives[a].contains(&b),
            "({a}, {b}) is not a positive pair"
        );
    }
    let mut covered: Vec<usize> = epoch.pairs.iter().flat_map(|&(a, b)| [a, b]).collect();
    covered.sort_unstable();
    covered.dedup();
    assert_eq!(
        covered,
        (0..36).collect::<Vec<_>>(),
        "every cloud is in a pair"
    );

    let model = Tiny::new(6, 16, 8, 2)?;
    let before = eval_loss(&model, &source, &config)?;
    let tmp = tempfile::tempdir()?;
    let full_dir = tmp.path().join("full");
    let summary = train(
        &model,
        &source,
        None,
        &config,
        &RunOptions::new(&full_dir),
        &mut ndt_net::train::NoObserver,
    )?;
    assert!(summary.finished && summary.global_step == 24, "{summary:?}");
    let after = eval_loss(&model, &source, &config)?;
    assert!(
        before > 0.05 && after < 0.5 * before,
        "Smooth-AP loss {before} -> {after}"
    );

    let dir = tmp.path().join("interrupted");
    let mut resume = false;
    let mut last = None;
    for stop in [Some(5), Some(7), None] {
        let m = Tiny::new(6, 16, 8, 2)?;
        let opts = RunOptions {
            resume,
            stop_after_steps: stop,
            ..RunOptions::new(&dir)
        };
        train(
            &m,
            &source,
            None,
            &config,
            &opts,
            &mut ndt_net::train::NoObserver,
        )?;
        resume = true;
        last = Some(m);
    }
    let resumed = last.ok_or("ran")?;
    assert_eq!(
        state_bits(&model)?,
        state_bits(&resumed)?,
        "weights and buffers"
    );
    assert_eq!(step_losses(&full_dir)?, step_losses(&dir)?, "step losses");
    Ok(())
}

/// `mining.start_epoch = "never"` reads as no mining and is written back the same way (TOML
/// has no null: before, a run without mining wrote no key and read back as epoch 6).
#[test]
fn mining_start_epoch_can_say_never_and_round_trips() -> TestResult {
    let path = Path::new("run.toml");
    let c = TrainConfig::from_toml_str("[mining]\nstart_epoch = \"never\"\n", path)?;
    assert_eq!(c.mining.start_epoch, None);
    let text = c.to_toml_string()?;
    assert!(text.contains("start_epoch = \"never\""), "{text}");
    assert_eq!(TrainConfig::from_toml_str(&text, path)?, c);
    let c = TrainConfig::from_toml_str("[mining]\nstart_epoch = 3\n", path)?;
    assert_eq!(c.mining.start_epoch, Some(3));
    assert_eq!(TrainConfig::from_toml_str(&c.to_toml_string()?, path)?, c);
    let err = TrainConfig::from_toml_str("[mining]\nstart_epoch = \"later\"\n", path)
        .unwrap_err()
        .to_string();
    assert!(err.contains("\"never\"") && err.contains("later"), "{err}");
    // The new batch and loss settings are checked.
    for (text, needle) in [
        (
            "[batch]\nsampler = \"place_pairs\"\n[mining]\nstart_epoch = \"never\"\n",
            "needs an in-batch loss",
        ),
        (
            "[batch]\nsampler = \"place_pairs\"\n[loss]\nkind = \"smooth_ap\"\n",
            "mining.start_epoch = \"never\"",
        ),
        (
            "[batch]\nsplit_size = 0\n[loss]\nkind = \"smooth_ap\"\n",
            "split_size must be >= 1",
        ),
        ("[batch]\nsplit_size = 64\n", "needs an in-batch loss"),
        (
            "[loss]\nkind = \"smooth_ap\"\n[loss.smooth_ap]\ntau = 0.0\n",
            "tau > 0",
        ),
    ] {
        let err = TrainConfig::from_toml_str(text, path)
            .unwrap_err()
            .to_string();
        assert!(err.contains(needle), "{text}: {err}");
    }
    Ok(())
}

/// The tensors of a safetensors file by name (`prefix` stripped, other names skipped), as bits.
fn tensor_bits(path: &Path, prefix: &str) -> Result<Vec<(String, Vec<u32>)>, candle_core::Error> {
    let mut out: Vec<(String, Vec<u32>)> = candle_core::safetensors::load(path, &Device::Cpu)?
        .into_iter()
        .filter_map(|(n, t)| n.strip_prefix(prefix).map(|n| (n.to_string(), t)))
        .map(|(n, t)| {
            let v = t.flatten_all()?.to_vec1::<f32>()?;
            Ok((n, v.iter().map(|x| x.to_bits()).collect()))
        })
        .collect::<candle_core::Result<_>>()?;
    out.sort();
    Ok(out)
}

/// `best.safetensors` holds the weights of the validation with the highest Recall@1 (the first
/// of equal ones): the scores are scripted per epoch (40, 70, 55, 70), so the best is epoch 1,
/// and the file equals the model tensors of that epoch's checkpoint. A run killed in epoch 1
/// and resumed keeps the same best file and summary.
#[test]
fn the_best_validation_weights_are_kept_and_survive_a_resume() -> TestResult {
    let source = places(8, 3, 6, 0.05)?;
    let mut config = small_config();
    config.epochs = 4;
    config.checkpoint.keep_epochs = true;
    config.validation.every_epochs = 1;
    let scores = [40.0, 70.0, 55.0, 70.0];
    // A validation whose n-th call (counted from `first`) scores `scores[n]`.
    let scripted = |first: usize| {
        let calls = std::cell::Cell::new(first);
        Validation {
            clouds: &source,
            score: Box::new(move |_: &Descriptors| {
                let n = calls.get();
                calls.set(n + 1);
                Ok(ValidationScore {
                    recall_at_1: scores[n],
                    recall_at_1_percent: scores[n] + 1.0,
                })
            }),
        }
    };
    let tmp = tempfile::tempdir()?;
    let full_dir = tmp.path().join("full");
    let summary = train(
        &Tiny::new(6, 8, 4, 1)?,
        &source,
        Some(scripted(0)),
        &config,
        &RunOptions::new(&full_dir),
        &mut ndt_net::train::NoObserver,
    )?;
    let best = summary.best_validation.ok_or("no best validation")?;
    assert_eq!((best.epoch, best.global_step), (1, 8), "{best:?}");
    assert_eq!(best.score.recall_at_1, 70.0);
    assert_eq!(summary.last_validation.map(|s| s.recall_at_1), Some(70.0));
    let best_file = full_dir.join("best.safetensors");
    assert_eq!(
        tensor_bits(&best_file, "")?,
        tensor_bits(
            &full_dir.join("checkpoints/epoch-001.safetensors"),
            "model."
        )?,
        "best.safetensors is not epoch 1's model"
    );
    assert_ne!(
        tensor_bits(&best_file, "")?,
        tensor_bits(&full_dir.join("weights.safetensors"), "")?,
        "the final weights are epoch 3's"
    );
    let on_disk: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(full_dir.join("summary.json"))?)?;
    assert_eq!(on_disk["best_validation"]["global_step"], 8);

    // Killed after 6 steps (in epoch 1, before its validation), then resumed.
    let dir = tmp.path().join("resumed");
    for (stop, first) in [(Some(6), 0), (None, 1)] {
        let opts = RunOptions {
            resume: first > 0,
            stop_after_steps: stop,
            ..RunOptions::new(&dir)
        };
        let s = train(
            &Tiny::new(6, 8, 4, 1)?,
            &source,
            Some(scripted(first)),
            &config,
            &opts,
            &mut ndt_net::train::NoObserver,
        )?;
        if stop.is_some() {
            assert_eq!(s.best_validation.map(|b| b.epoch), Some(0));
        } else {
            assert_eq!(s.best_validation, summary.best_validation);
        }
    }
    assert_eq!(
        std::fs::read(dir.join("best.safetensors"))?,
        std::fs::read(&best_file)?
    );
    let state = read_state(&dir.join("checkpoints/latest.safetensors"))?;
    assert_eq!(state.best, summary.best_validation);
    Ok(())
}
