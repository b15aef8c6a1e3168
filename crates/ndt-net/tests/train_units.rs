//! Unit tests of `ndt_net::train`: losses (golden against the official PyTorch code), the
//! optimisers (against torch's formulas, fused vs tensor path), batch planning, augmentation,
//! config parsing, checkpoint round trip and the schedule.

use std::collections::BTreeSet;

use candle_core::{DType, Device, Tensor, Var};
use ndt_net::train::{
    AugmentConfig, BatchConfig, InMemorySource, LossConfig, LossKind, Optimizer, OptimizerConfig,
    OptimizerKind, PositiveChoice, TrainConfig, TrainingSource, TupleDescriptors, augment_cells,
    plan_epoch, plan_step, quadruplet_loss, rotate_cells_z, triplet_loss,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

type TestResult = Result<(), Box<dyn std::error::Error>>;

fn golden_tuples()
-> Result<(TupleDescriptors, std::collections::HashMap<String, Tensor>), candle_core::Error> {
    let t = candle_core::safetensors::load(
        ndt_testkit::golden::official_small_reference(),
        &Device::Cpu,
    )?;
    let tuples = TupleDescriptors {
        query: t["loss.q"].clone(),
        positives: t["loss.pos"].clone(),
        negatives: t["loss.neg"].clone(),
        other_negative: Some(t["loss.other_neg"].clone()),
    };
    Ok((tuples, t))
}

fn scalar(t: &Tensor) -> Result<f32, candle_core::Error> {
    t.flatten_all()?.to_vec1::<f32>().map(|v| v[0])
}

/// `|a - b| <= 1e-5 (1 + |b|)`.
fn check(what: &str, got: f32, want: f32) {
    assert!(
        (got - want).abs() <= 1e-5 * (1.0 + want.abs()),
        "{what}: got {got}, official {want}"
    );
}

#[test]
fn losses_match_official_golden() -> TestResult {
    let (tuples, t) = golden_tuples()?;
    let mut cfg = LossConfig::default();
    assert_eq!((cfg.margin_1, cfg.margin_2), (0.5, 0.2));
    let quad_max = scalar(&quadruplet_loss(&tuples, &cfg)?)?;
    check(
        "quadruplet, hardest positive",
        quad_max,
        scalar(&t["loss.quadruplet_lazy_maxpos"])?,
    );
    let tri_max = scalar(&triplet_loss(&tuples, &cfg)?)?;
    check(
        "triplet, hardest positive",
        tri_max,
        scalar(&t["loss.triplet_lazy_maxpos"])?,
    );
    cfg.positive = PositiveChoice::Nearest;
    let quad_min = scalar(&quadruplet_loss(&tuples, &cfg)?)?;
    check(
        "quadruplet, nearest positive",
        quad_min,
        scalar(&t["loss.quadruplet_lazy_minpos"])?,
    );
    // The golden case must discriminate: the variants differ.
    assert!((quad_max - quad_min).abs() > 1e-3 && (quad_max - tri_max).abs() > 1e-3);
    Ok(())
}

/// The loss written out in plain f64 loops, straight from the formula of `method.md` 4.
fn loss_by_hand(
    q: &[Vec<f64>],
    pos: &[Vec<Vec<f64>>],
    neg: &[Vec<Vec<f64>>],
    other: &[Vec<f64>],
    hardest: bool,
) -> f64 {
    let d = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>();
    let mut first = 0.0;
    let mut second = 0.0;
    for t in 0..q.len() {
        let dp = pos[t].iter().map(|p| d(&q[t], p));
        let best = if hardest {
            dp.fold(f64::MIN, f64::max)
        } else {
            dp.fold(f64::MAX, f64::min)
        };
        first += neg[t]
            .iter()
            .map(|n| (0.5 + best - d(&q[t], n)).max(0.0))
            .fold(0.0, f64::max);
        second += neg[t]
            .iter()
            .map(|n| (0.2 + best - d(&other[t], n)).max(0.0))
            .fold(0.0, f64::max);
    }
    (first + second) / q.len() as f64
}

#[test]
fn loss_matches_formula_on_random_tuples_and_split_orders_roles() -> TestResult {
    let batch = BatchConfig {
        queries_per_step: 3,
        positives_per_query: 2,
        negatives_per_query: 5,
        other_negative: true,
        ..BatchConfig::default()
    };
    let dim = 4;
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let n = batch.clouds_per_step();
    let data: Vec<f32> = (0..n * dim).map(|_| rng.random_range(-0.6..0.6)).collect();
    let desc = Tensor::from_vec(data.clone(), (n, dim), &Device::Cpu)?;
    let rows: Vec<Vec<f64>> = data
        .chunks(dim)
        .map(|r| r.iter().map(|&x| f64::from(x)).collect())
        .collect();
    let len = batch.tuple_len();
    let (mut q, mut pos, mut neg, mut other) = (vec![], vec![], vec![], vec![]);
    for t in 0..batch.queries_per_step {
        let r = &rows[t * len..(t + 1) * len];
        q.push(r[0].clone());
        pos.push(r[1..3].to_vec());
        neg.push(r[3..8].to_vec());
        other.push(r[8].clone());
    }
    for hardest in [true, false] {
        let cfg = LossConfig {
            positive: if hardest {
                PositiveChoice::Hardest
            } else {
                PositiveChoice::Nearest
            },
            ..LossConfig::default()
        };
        let got = scalar(&ndt_net::train::batch_loss(&desc, &batch, &cfg)?)?;
        let want = loss_by_hand(&q, &pos, &neg, &other, hardest);
        assert!(want > 0.0);
        check(&format!("hardest={hardest}"), got, want as f32);
    }
    Ok(())
}

#[test]
fn loss_gradient_matches_finite_differences() -> TestResult {
    let (tuples, _) = golden_tuples()?;
    let cfg = LossConfig::default();
    let q = Var::from_tensor(&tuples.query.to_dtype(DType::F64)?)?;
    let make = |q: &Tensor| -> Result<Tensor, candle_core::Error> {
        let t = TupleDescriptors {
            query: q.clone(),
            positives: tuples.positives.to_dtype(DType::F64)?,
            negatives: tuples.negatives.to_dtype(DType::F64)?,
            other_negative: Some(
                tuples
                    .other_negative
                    .as_ref()
                    .unwrap()
                    .to_dtype(DType::F64)?,
            ),
        };
        quadruplet_loss(&t, &cfg)
    };
    let grads = make(q.as_tensor())?.backward()?;
    let g = grads
        .get(q.as_tensor())
        .expect("query gradient")
        .flatten_all()?
        .to_vec1::<f64>()?;
    let base = q.as_tensor().flatten_all()?.to_vec1::<f64>()?;
    let h = 1e-6;
    for i in [0, 5, 17, 31] {
        let mut plus = base.clone();
        plus[i] += h;
        let mut minus = base.clone();
        minus[i] -= h;
        let f = |v: Vec<f64>| -> Result<f64, candle_core::Error> {
            make(&Tensor::from_vec(v, q.shape(), &Device::Cpu)?)?.to_scalar::<f64>()
        };
        let numeric = (f(plus)? - f(minus)?) / (2.0 * h);
        assert!(
            (numeric - g[i]).abs() <= 1e-5 * (1.0 + numeric.abs()),
            "element {i}: analytic {} vs numeric {numeric}",
            g[i]
        );
    }
    assert!(
        g.iter().any(|x| x.abs() > 1e-3),
        "the golden case has active hinges"
    );
    Ok(())
}

#[test]
fn triplet_loss_needs_no_other_negative_and_quadruplet_does() -> TestResult {
    let (mut tuples, _) = golden_tuples()?;
    tuples.other_negative = None;
    let cfg = LossConfig {
        kind: LossKind::Triplet,
        ..LossConfig::default()
    };
    assert!(triplet_loss(&tuples, &cfg).is_ok());
    assert!(quadruplet_loss(&tuples, &cfg).is_err());
    Ok(())
}

/// torch.optim.Adam (foreach=False) for one scalar parameter, in f64.
fn torch_adam(p0: f64, grads: &[f64], lr: f64, wd: f64) -> f64 {
    let (b1, b2, eps) = (0.9f64, 0.999f64, 1e-8f64);
    let (mut p, mut m, mut v) = (p0, 0.0, 0.0);
    for (t, &g0) in grads.iter().enumerate() {
        let t = (t + 1) as i32;
        let g = g0 + wd * p;
        m = b1 * m + (1.0 - b1) * g;
        v = b2 * v + (1.0 - b2) * g * g;
        let step_size = lr / (1.0 - b1.powi(t));
        let denom = v.sqrt() / (1.0 - b2.powi(t)).sqrt() + eps;
        p -= step_size * m / denom;
    }
    p
}

/// torch.optim.SGD(momentum, dampening 0, nesterov false) for one scalar.
fn torch_sgd(p0: f64, grads: &[f64], lr: f64, momentum: f64) -> f64 {
    let (mut p, mut buf) = (p0, None::<f64>);
    for &g in grads {
        let b = match buf {
            None => g,
            Some(b) => momentum * b + g,
        };
        buf = Some(b);
        p -= lr * b;
    }
    p
}

/// Final parameter, per-step gradients, initial parameter.
type OptimizerRun = (Vec<f32>, Vec<Vec<f64>>, Vec<f32>);

/// Runs 5 optimiser steps on `loss = sum(c_t * p)` for a `[n]` parameter with a gradient `c_t`
/// varying per step.
fn run_optimizer(
    kind: OptimizerKind,
    fused: bool,
    wd: f64,
    n: usize,
) -> Result<OptimizerRun, Box<dyn std::error::Error>> {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let p0: Vec<f32> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
    let var = Var::from_vec(p0.clone(), n, &Device::Cpu)?;
    let cfg = OptimizerConfig {
        kind,
        lr: 1e-2,
        weight_decay: wd,
        ..OptimizerConfig::default()
    };
    let mut opt = Optimizer::new(vec![("p".into(), var.clone())], &cfg, fused)?;
    let mut grads_seen = Vec::new();
    for step in 0..5 {
        let c: Vec<f32> = (0..n)
            .map(|i| ((i + 1) as f32 * 0.37 + step as f32).sin())
            .collect();
        grads_seen.push(c.iter().map(|&x| f64::from(x)).collect::<Vec<_>>());
        let ct = Tensor::from_vec(c, n, &Device::Cpu)?;
        let loss = (var.as_tensor() * &ct)?.sum_all()?;
        let report = opt.step(&loss.backward()?, 1e-2)?;
        assert_eq!(report.updated, 1);
        assert!(report.without_grad.is_empty());
    }
    Ok((var.as_tensor().to_vec1()?, grads_seen, p0))
}

#[test]
fn adam_and_sgd_match_torch_formulas_fused_and_tensor_paths() -> TestResult {
    // Large enough that the fused path splits into several rayon chunks.
    let n = 70_000;
    for kind in [OptimizerKind::Adam, OptimizerKind::Sgd] {
        for wd in [0.0, 0.05] {
            let (fused, grads, p0) = run_optimizer(kind, true, wd, n)?;
            let (plain, _, _) = run_optimizer(kind, false, wd, n)?;
            for i in (0..n).step_by(997) {
                let g: Vec<f64> = grads.iter().map(|s| s[i]).collect();
                let want = match kind {
                    OptimizerKind::Adam => torch_adam(f64::from(p0[i]), &g, 1e-2, wd),
                    OptimizerKind::Sgd => {
                        // weight decay enters the gradient: recompute the torch recursion.
                        let (mut p, mut buf) = (f64::from(p0[i]), None::<f64>);
                        for &gt in &g {
                            let d = gt + wd * p;
                            let b = buf.map_or(d, |b| 0.9 * b + d);
                            buf = Some(b);
                            p -= 1e-2 * b;
                        }
                        if wd == 0.0 {
                            assert!((p - torch_sgd(f64::from(p0[i]), &g, 1e-2, 0.9)).abs() < 1e-12);
                        }
                        p
                    }
                };
                for (path, got) in [("fused", fused[i]), ("tensor", plain[i])] {
                    assert!(
                        (f64::from(got) - want).abs() <= 2e-6 * (1.0 + want.abs()),
                        "{kind:?} wd={wd} {path} element {i}: {got} vs torch {want}"
                    );
                }
            }
        }
    }
    Ok(())
}

#[test]
fn adam_default_has_no_weight_decay_and_skips_vars_without_grad() -> TestResult {
    let cfg = OptimizerConfig::default();
    assert_eq!(cfg.weight_decay, 0.0);
    assert_eq!(cfg.lr, 1e-5);
    let a = Var::from_vec(vec![1.0f32, 2.0], 2, &Device::Cpu)?;
    let b = Var::from_vec(vec![3.0f32], 1, &Device::Cpu)?;
    let mut opt = Optimizer::new(
        vec![("b".into(), b.clone()), ("a".into(), a.clone())],
        &cfg,
        true,
    )?;
    assert_eq!(opt.names(), vec!["a", "b"]);
    let loss = a.as_tensor().sqr()?.sum_all()?;
    let report = opt.step(&loss.backward()?, 1e-1)?;
    assert_eq!(report.without_grad, vec!["b".to_string()]);
    assert_eq!(b.as_tensor().to_vec1::<f32>()?, vec![3.0]);
    // First Adam step moves each element by ~lr against the gradient sign.
    let a1 = a.as_tensor().to_vec1::<f32>()?;
    assert!(
        (a1[0] - 0.9).abs() < 1e-5 && (a1[1] - 1.9).abs() < 1e-5,
        "{a1:?}"
    );
    Ok(())
}

/// Places on a grid, `visits` clouds per place: positives are the other visits.
fn grid_source(
    side: usize,
    spacing_m: f64,
    visits: usize,
    n_cells: usize,
) -> Result<InMemorySource, Box<dyn std::error::Error>> {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let (mut clouds, mut pos) = (Vec::new(), Vec::new());
    for i in 0..side * side {
        for _ in 0..visits {
            clouds.push(
                (0..n_cells * 12)
                    .map(|_| rng.random_range(-1.0..1.0))
                    .collect(),
            );
            pos.push([(i % side) as f64 * spacing_m, (i / side) as f64 * spacing_m]);
        }
    }
    Ok(InMemorySource::from_positions(
        n_cells, clouds, &pos, 10.0, 50.0,
    )?)
}

#[test]
fn batches_respect_the_tuple_rules_and_are_deterministic() -> TestResult {
    let source = grid_source(5, 30.0, 3, 2)?;
    let mut config = TrainConfig::default();
    config.batch.negatives_per_query = 6;
    // One place with a single visit: too few positives.
    let mut source = source;
    source.positives[0].truncate(1);
    let epoch = plan_epoch(&source, &config, 0);
    assert_eq!(epoch.skipped_few_positives, 1);
    assert_eq!(epoch.order.len(), source.clouds.len() - 1);
    assert_eq!(epoch.steps, epoch.order.len() / 2);
    assert!(!epoch.order.contains(&0));
    assert_eq!(epoch, plan_epoch(&source, &config, 0));
    assert_ne!(epoch.order, plan_epoch(&source, &config, 1).order);
    for step in 0..epoch.steps {
        let plan = plan_step(&source, &config, &epoch, step, None);
        assert_eq!(plan, plan_step(&source, &config, &epoch, step, None));
        assert_eq!(plan.tuples.len(), 2);
        assert_eq!(plan.items().len(), config.batch.clouds_per_step());
        for t in &plan.tuples {
            assert_eq!(t.positives.len(), 2);
            assert_eq!(t.negatives.len(), 6);
            let pos: BTreeSet<_> = source.positives(t.query).iter().collect();
            let neg: BTreeSet<usize> = source.negatives(t.query).iter().copied().collect();
            assert!(t.positives.iter().all(|p| pos.contains(p)));
            assert!(t.negatives.iter().all(|n| neg.contains(n)));
            assert_eq!(
                t.negatives.iter().collect::<BTreeSet<_>>().len(),
                6,
                "distinct"
            );
            let o = t.other_negative.expect("other negative");
            assert_ne!(o, t.query);
            assert!(!pos.contains(&o) && !t.negatives.contains(&o));
            for n in &t.negatives {
                assert!(
                    !source.positives(*n).contains(&o),
                    "other negative is a positive of a negative"
                );
            }
        }
    }
    Ok(())
}

#[test]
fn hard_negatives_are_the_nearest_in_descriptor_space() -> TestResult {
    let source = grid_source(5, 30.0, 3, 2)?;
    let mut config = TrainConfig::default();
    config.batch.negatives_per_query = 6;
    config.mining.hard_negatives = 3;
    config.mining.sample_negatives = 1000; // the whole list: the true nearest are found
    let n = source.clouds.len();
    // 1-d descriptors = item index: the nearest negatives are those with the closest index.
    let cache = ndt_net::train::Descriptors {
        dim: 1,
        rows: (0..n).map(|i| i as f32).collect(),
    };
    let epoch = plan_epoch(&source, &config, 0);
    let plan = plan_step(&source, &config, &epoch, 0, Some(&cache));
    assert_eq!(plan.hard_negatives, 6);
    for t in &plan.tuples {
        let mut negs: Vec<usize> = source.negatives(t.query).to_vec();
        negs.sort_by_key(|&x| ((x as i64 - t.query as i64).abs(), x));
        assert_eq!(&t.negatives[..3], &negs[..3]);
        assert_eq!(t.negatives.iter().collect::<BTreeSet<_>>().len(), 6);
    }
    Ok(())
}

/// The NDT cell `[mu | C]` of points: sample mean and unbiased sample covariance (the
/// independent reference of the augmentation tests).
fn cell_of(p: &[[f64; 3]]) -> Vec<f32> {
    let n = p.len() as f64;
    let mu: Vec<f64> = (0..3)
        .map(|k| p.iter().map(|x| x[k]).sum::<f64>() / n)
        .collect();
    let mut out: Vec<f32> = mu.iter().map(|&x| x as f32).collect();
    for i in 0..3 {
        for j in 0..3 {
            out.push(
                (p.iter()
                    .map(|x| (x[i] - mu[i]) * (x[j] - mu[j]))
                    .sum::<f64>()
                    / (n - 1.0)) as f32,
            );
        }
    }
    out
}

#[test]
fn rotation_rotates_means_and_covariances() -> TestResult {
    // A cell built from points: rotating the points and recomputing the cell equals rotating the
    // cell (mu' = R mu, C' = R C R^T).
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let pts: Vec<[f64; 3]> = (0..50)
        .map(|_| {
            [
                rng.random_range(-1.0..1.0),
                rng.random_range(-0.2..0.2),
                rng.random_range(0.0..3.0),
            ]
        })
        .collect();
    let yaw = 0.7f64;
    let rotated: Vec<[f64; 3]> = pts
        .iter()
        .map(|p| {
            [
                yaw.cos() * p[0] - yaw.sin() * p[1],
                yaw.sin() * p[0] + yaw.cos() * p[1],
                p[2],
            ]
        })
        .collect();
    let mut cell = cell_of(&pts);
    rotate_cells_z(&mut cell, yaw);
    let want = cell_of(&rotated);
    for (i, (a, b)) in cell.iter().zip(&want).enumerate() {
        assert!((a - b).abs() < 1e-5, "value {i}: {a} vs {b}");
    }
    Ok(())
}

#[test]
fn augmentation_is_off_by_default_and_keeps_the_vertical() -> TestResult {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let cells: Vec<f32> = (0..24).map(|_| rng.random_range(-1.0..1.0)).collect();
    let mut same = cells.clone();
    augment_cells(&mut same, &AugmentConfig::default(), &mut rng);
    assert_eq!(same, cells);
    let cfg = AugmentConfig {
        enabled: true,
        jitter_sigma: 0.0,
        ..AugmentConfig::default()
    };
    let mut rot = cells.clone();
    augment_cells(&mut rot, &cfg, &mut rng);
    assert_ne!(rot, cells);
    for (a, b) in rot.chunks(12).zip(cells.chunks(12)) {
        assert!((a[2] - b[2]).abs() < 1e-6, "z unchanged");
        assert!((a[11] - b[11]).abs() < 1e-6, "C_zz unchanged");
        let r = |c: &[f32]| c[0] * c[0] + c[1] * c[1];
        assert!((r(a) - r(b)).abs() < 1e-5, "horizontal radius kept");
        let trace = |c: &[f32]| c[3] + c[7] + c[11];
        assert!((trace(a) - trace(b)).abs() < 1e-5, "trace kept");
    }
    Ok(())
}

#[test]
fn config_defaults_are_the_paper_and_toml_round_trips() -> TestResult {
    let c = TrainConfig::default();
    assert_eq!(c.epochs, 20);
    assert_eq!(c.batch.clouds_per_step(), 44);
    assert_eq!(c.optimizer.kind, OptimizerKind::Adam);
    assert_eq!(c.schedule.milestones, vec![9, 15]);
    assert!(!c.augment.enabled);
    let lr = |e| c.schedule.lr_at(1e-5, e);
    assert_eq!(lr(8), 1e-5);
    assert!((lr(9) - 1e-6).abs() < 1e-18 && (lr(14) - 1e-6).abs() < 1e-18);
    assert!((lr(15) - 1e-7).abs() < 1e-19 && (lr(19) - 1e-7).abs() < 1e-19);
    let path = std::path::Path::new("test.toml");
    let text = c.to_toml_string()?;
    assert_eq!(TrainConfig::from_toml_str(&text, path)?, c);
    let partial = TrainConfig::from_toml_str("epochs = 3\n[optimizer]\nkind = \"sgd\"\n", path)?;
    assert_eq!(
        (
            partial.epochs,
            partial.optimizer.kind,
            partial.optimizer.momentum
        ),
        (3, OptimizerKind::Sgd, 0.9)
    );
    let err = TrainConfig::from_toml_str("epoch = 3\n", path)
        .unwrap_err()
        .to_string();
    assert!(err.contains("test.toml") && err.contains("epoch"), "{err}");
    let err = TrainConfig::from_toml_str("[batch]\nother_negative = false\n", path)
        .unwrap_err()
        .to_string();
    assert!(err.contains("quadruplet"), "{err}");
    Ok(())
}

/// A flip is the cell of the mirrored points (sample mean and covariance recomputed from the
/// mirrored points, the independent reference); flipping twice is the identity.
#[test]
fn flips_are_the_cells_of_the_mirrored_points() -> TestResult {
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let pts: Vec<[f64; 3]> = (0..50)
        .map(|_| {
            let t: f64 = rng.random_range(-1.0..1.0);
            [
                2.0 + t + rng.random_range(-0.1..0.1),
                -1.0 + 0.5 * t + rng.random_range(-0.1..0.1),
                0.3 * t + rng.random_range(-0.05..0.05),
            ]
        })
        .collect();
    let original = cell_of(&pts);
    for (fx, fy) in [(true, false), (false, true), (true, true)] {
        let mirrored: Vec<[f64; 3]> = pts
            .iter()
            .map(|p| {
                [
                    if fx { -p[0] } else { p[0] },
                    if fy { -p[1] } else { p[1] },
                    p[2],
                ]
            })
            .collect();
        let mut cell = original.clone();
        ndt_net::train::flip_cells(&mut cell, fx, fy);
        for (i, (a, b)) in cell.iter().zip(&cell_of(&mirrored)).enumerate() {
            assert!(
                (a - b).abs() < 1e-5,
                "flip ({fx}, {fy}) value {i}: {a} vs {b}"
            );
        }
        ndt_net::train::flip_cells(&mut cell, fx, fy);
        assert_eq!(cell, original, "flipping twice");
    }
    Ok(())
}

/// Dropped cells become copies of kept cells: the cloud keeps its size, the distinct cells left
/// are the originals minus the dropped count, and every cell is one of the originals.
#[test]
fn dropped_cells_are_replaced_by_kept_ones() -> TestResult {
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    let n = 40;
    let cells: Vec<f32> = (0..n * 12).map(|_| rng.random_range(-1.0..1.0)).collect();
    for fraction in [0.0, 0.1, 0.5, 0.99] {
        let mut out = cells.clone();
        ndt_net::train::drop_cells(&mut out, fraction, &mut rng);
        assert_eq!(out.len(), cells.len());
        let originals: Vec<&[f32]> = cells.chunks(12).collect();
        let mut distinct: Vec<&[f32]> = Vec::new();
        for c in out.chunks(12) {
            assert!(originals.contains(&c), "a cell that was not in the cloud");
            if !distinct.contains(&c) {
                distinct.push(c);
            }
        }
        let dropped = ((fraction * n as f64).round() as usize).min(n - 1);
        assert_eq!(distinct.len(), n - dropped, "fraction {fraction}");
    }
    // Off by default; configured, the config checks its range.
    let c = TrainConfig::default();
    assert_eq!(
        (c.augment.flip_probability, c.augment.drop_max_fraction),
        (0.0, 0.0)
    );
    let err = TrainConfig::from_toml_str(
        "[augment]\nenabled = true\ndrop_max_fraction = 1.5\n",
        std::path::Path::new("a.toml"),
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("drop_max_fraction"), "{err}");
    Ok(())
}

/// Two training sets as one: global indices, positives within a part, every cloud of the other
/// part a negative, the part's own negatives kept; checked against the brute-force relation
/// of each pair.
#[test]
fn concatenated_training_sets_keep_positives_within_a_part() -> TestResult {
    use ndt_net::train::{CloudSource, ConcatTraining, InMemorySource};
    let part = |n: usize, shift: f32| -> Result<InMemorySource, ndt_net::train::TrainError> {
        let clouds = (0..n).map(|i| vec![shift + i as f32; 12]).collect();
        // Places 20 m apart in one line: neighbours within 10 m none, 30 m -> not negative.
        let pos: Vec<[f64; 2]> = (0..n).map(|i| [5.0 * (i / 2) as f64 * 4.0, 0.0]).collect();
        InMemorySource::from_positions(1, clouds, &pos, 10.0, 50.0)
    };
    let (a, b) = (part(6, 0.0)?, part(4, 100.0)?);
    let both = ConcatTraining::new(vec![&a, &b])?;
    assert_eq!((both.len(), both.n_cells(), both.parts()), (10, 1, 2));
    assert_eq!(both.load_cells(7)?, b.load_cells(1)?);
    assert!(both.load_cells(10).is_err());
    let local = |g: usize| -> (&InMemorySource, usize, usize) {
        if g < 6 { (&a, g, 0) } else { (&b, g - 6, 6) }
    };
    for i in 0..10 {
        let (pi, li, oi) = local(i);
        let want_pos: Vec<usize> = pi.positives(li).iter().map(|&p| p + oi).collect();
        assert_eq!(both.positives(i), want_pos.as_slice(), "positives of {i}");
        let negatives = both.negatives(i);
        assert_eq!(negatives.len(), both.negative_count(i));
        for j in 0..10 {
            let (pj, lj, _) = local(j);
            let want = if std::ptr::eq(pi, pj) {
                pi.negatives(li).contains(&lj)
            } else {
                true
            };
            assert_eq!(both.is_negative(i, j), want, "({i}, {j})");
            assert_eq!(negatives.contains(&j), want, "negatives of {i} has {j}");
        }
    }
    let other_cells = InMemorySource {
        n_cells: 2,
        ..InMemorySource::default()
    };
    assert!(ConcatTraining::new(vec![&a, &other_cells]).is_err());
    Ok(())
}
