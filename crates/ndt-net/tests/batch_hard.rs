//! The batch-hard loss: against its formula in f64, its gradient against finite differences,
//! the pair relations against the dataset's radii, and the config rules of in-batch losses.

use std::path::Path;

use candle_core::{DType, Device, Tensor, Var};
use ndt_net::train::{
    InMemorySource, LossConfig, LossKind, PairRelations, PositiveChoice, TrainConfig,
    batch_hard_loss, batch_loss, plan_epoch, plan_step,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

type TestResult = Result<(), Box<dyn std::error::Error>>;

/// Random symmetric relations over `n` clouds with every label present.
fn random_relations(n: usize, seed: u64) -> PairRelations {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut labels = vec![0i8; n * n];
    for i in 0..n {
        for j in i + 1..n {
            let l = [1i8, -1, -1, 0][rng.random_range(0..4)];
            labels[i * n + j] = l;
            labels[j * n + i] = l;
        }
    }
    PairRelations { n, labels }
}

fn by_hand(rows: &[Vec<f64>], rel: &PairRelations, cfg: &LossConfig) -> f64 {
    let d = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f64>();
    let (mut sum, mut anchors, mut nonzero) = (0.0, 0usize, 0usize);
    for i in 0..rel.n {
        let pos: Vec<f64> = (0..rel.n)
            .filter(|&j| rel.label(i, j) == 1)
            .map(|j| d(&rows[i], &rows[j]))
            .collect();
        let neg: Vec<f64> = (0..rel.n)
            .filter(|&j| rel.label(i, j) == -1)
            .map(|j| d(&rows[i], &rows[j]))
            .collect();
        if pos.is_empty() || neg.is_empty() {
            continue;
        }
        anchors += 1;
        let p = match cfg.positive {
            PositiveChoice::Hardest => pos.iter().copied().fold(f64::MIN, f64::max),
            PositiveChoice::Nearest => pos.iter().copied().fold(f64::MAX, f64::min),
        };
        let n = neg.iter().copied().fold(f64::MAX, f64::min);
        let l = (cfg.margin_1 + p - n).max(0.0);
        if l > 1e-16 {
            nonzero += 1;
        }
        sum += l;
    }
    if cfg.ignore_zero_loss {
        sum / (nonzero as f64 + 1e-16)
    } else {
        sum / anchors.max(1) as f64
    }
}

#[test]
fn batch_hard_matches_its_formula() -> TestResult {
    let (n, dim) = (10, 5);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let data: Vec<f32> = (0..n * dim).map(|_| rng.random_range(-0.5..0.5)).collect();
    let desc = Tensor::from_vec(data.clone(), (n, dim), &Device::Cpu)?;
    let rows: Vec<Vec<f64>> = data
        .chunks(dim)
        .map(|r| r.iter().map(|&x| f64::from(x)).collect())
        .collect();
    let rel = random_relations(n, 4);
    for positive in [PositiveChoice::Hardest, PositiveChoice::Nearest] {
        for ignore_zero_loss in [false, true] {
            let cfg = LossConfig {
                kind: LossKind::BatchHard,
                positive,
                ignore_zero_loss,
                ..LossConfig::default()
            };
            let got = f64::from(batch_hard_loss(&desc, &rel, &cfg)?.to_scalar::<f32>()?);
            let want = by_hand(&rows, &rel, &cfg);
            assert!(want > 0.0);
            assert!(
                (got - want).abs() <= 1e-5 * want.abs().max(1.0),
                "{positive:?} ignore_zero={ignore_zero_loss}: {got} vs {want}"
            );
        }
    }
    // No anchor (nobody has a positive): zero, not NaN.
    let none = PairRelations {
        n,
        labels: (0..n * n)
            .map(|k| if k / n == k % n { 0 } else { -1 })
            .collect(),
    };
    let cfg = LossConfig::default();
    assert_eq!(
        batch_hard_loss(&desc, &none, &cfg)?.to_scalar::<f32>()?,
        0.0
    );
    // Relations of the wrong size are an error.
    assert!(batch_hard_loss(&desc, &random_relations(n + 1, 5), &cfg).is_err());
    Ok(())
}

#[test]
fn batch_hard_gradient_matches_finite_differences() -> TestResult {
    let (n, dim) = (8, 3);
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let data: Vec<f64> = (0..n * dim).map(|_| rng.random_range(-0.5..0.5)).collect();
    let x = Var::from_tensor(&Tensor::from_vec(data.clone(), (n, dim), &Device::Cpu)?)?;
    let rel = random_relations(n, 9);
    let cfg = LossConfig::default();
    let loss = batch_hard_loss(x.as_tensor(), &rel, &cfg)?;
    let grad = loss
        .backward()?
        .get(x.as_tensor())
        .ok_or("no gradient")?
        .flatten_all()?
        .to_vec1::<f64>()?;
    let f = |v: &[f64]| -> Result<f64, candle_core::Error> {
        let t = Tensor::from_vec(v.to_vec(), (n, dim), &Device::Cpu)?;
        batch_hard_loss(&t, &rel, &cfg)?.to_scalar::<f64>()
    };
    let h = 1e-6;
    let mut nonzero = 0;
    for k in 0..n * dim {
        let (mut up, mut down) = (data.clone(), data.clone());
        up[k] += h;
        down[k] -= h;
        let numeric = (f(&up)? - f(&down)?) / (2.0 * h);
        assert!(
            (numeric - grad[k]).abs() < 1e-6,
            "d/dx[{k}]: {numeric} vs {}",
            grad[k]
        );
        nonzero += usize::from(grad[k].abs() > 1e-9);
    }
    assert!(nonzero > 0);
    assert_eq!(x.dtype(), DType::F64);
    Ok(())
}

#[test]
fn relations_follow_the_dataset_radii_and_plans_carry_them() -> TestResult {
    // Places every 20 m on a line, two visits each: same place = positive (0 m), next place =
    // neither (20 m), farther = negative (>= 40 m > 30 m).
    let positions: Vec<[f64; 2]> = (0..12).map(|i| [(i / 2) as f64 * 20.0, 0.0]).collect();
    let clouds = vec![vec![0f32; 12]; 12];
    let source = InMemorySource::from_positions(1, clouds, &positions, 10.0, 30.0)?;
    let items = [0usize, 1, 2, 4, 11];
    let rel = PairRelations::from_source(&source, &items);
    for (i, &a) in items.iter().enumerate() {
        for (j, &b) in items.iter().enumerate() {
            let dist = (positions[a][0] - positions[b][0]).abs();
            let want = if a == b {
                0
            } else if dist <= 10.0 {
                1
            } else if dist > 30.0 {
                -1
            } else {
                0
            };
            assert_eq!(rel.label(i, j), want, "items {a}, {b}");
        }
    }
    let mut config = TrainConfig::default();
    config.loss.kind = LossKind::BatchHard;
    config.batch.queries_per_step = 3;
    config.batch.positives_per_query = 1;
    config.batch.negatives_per_query = 0;
    config.batch.other_negative = false;
    config.mining.start_epoch = None;
    config.validate(Path::new("c.toml"))?;
    let epoch = plan_epoch(&source, &config, 0);
    let plan = plan_step(&source, &config, &epoch, 0, None);
    let items = plan.items();
    assert_eq!(items.len(), 6);
    assert_eq!(
        plan.relations,
        Some(PairRelations::from_source(&source, &items))
    );
    // The tuple losses get no relations, and batch_loss refuses the in-batch kind.
    let desc = Tensor::zeros((6, 4), DType::F32, &Device::Cpu)?;
    assert!(batch_loss(&desc, &config.batch, &config.loss).is_err());
    config.loss.kind = LossKind::Triplet;
    assert!(
        config.validate(Path::new("c.toml")).is_err(),
        "tuple losses need negatives"
    );
    config.batch.negatives_per_query = 2;
    config.validate(Path::new("c.toml"))?;
    assert_eq!(plan_step(&source, &config, &epoch, 0, None).relations, None);
    Ok(())
}

#[test]
fn consecutive_pairs_pair_neighbours_only() {
    let rel = PairRelations::consecutive_pairs(6);
    assert_eq!(rel.label(0, 1), 1);
    assert_eq!(rel.label(3, 2), 1);
    assert_eq!(rel.label(1, 2), -1);
    assert_eq!(rel.label(4, 4), 0);
}
