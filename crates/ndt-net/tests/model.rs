//! Behaviour of the network beyond the golden case: ablation modes, covariance propagation,
//! dropout determinism, gradients for every config, input validation.

use candle_core::{Device, Tensor};
use ndt_net::{CellBatch, ForwardMode, InputMode, NdtTransformer, NetConfig, NetError};
use ndt_testkit::Lcg;
use proptest::prelude::*;

type Result<T> = std::result::Result<T, Box<dyn std::error::Error>>;

fn tiny() -> NetConfig {
    NetConfig {
        n_cells: 12,
        d_model: 16,
        heads: 4,
        feed_forward: 32,
        layers: 1,
        emb_dims: 20,
        clusters: 4,
        output_dim: 8,
        seed: 3,
        ..NetConfig::paper()
    }
}

fn cells(batch: usize, n: usize, seed: u64) -> Vec<f32> {
    let mut r = Lcg::from_state(seed.wrapping_add(0x9e3779b97f4a7c15));
    (0..batch * n * 12)
        .map(|i| {
            if i % 12 < 3 {
                r.signed_f32()
            } else {
                1e-3 * r.signed_f32()
            }
        })
        .collect()
}

fn tensor(c: &[f32], batch: usize, n: usize) -> Result<Tensor> {
    Ok(Tensor::from_slice(c, (batch, n, 12), &Device::Cpu)?)
}

/// A net whose T-Net is not the identity (fc3 perturbed), so transforms are exercised and the
/// T-Net's earlier layers get gradients (with fc3 at its zero init they get none, as in torch).
fn with_rotating_tnet(cfg: NetConfig) -> Result<NdtTransformer> {
    let net = NdtTransformer::new(cfg, &Device::Cpu)?;
    if let Some(w) = net
        .named_tensors()
        .get("Transformer.point_trans.fc3.weight")
    {
        let vals: Vec<f32> = (0..9 * 256)
            .map(|i| ((i * 37 % 101) as f32 / 101.0 - 0.5) * 0.1)
            .collect();
        w.set(&Tensor::from_vec(vals, (9, 256), &Device::Cpu)?)?;
    }
    if let Some(b) = net.named_tensors().get("Transformer.point_trans.fc3.bias") {
        b.set(&Tensor::new(
            &[0.1f32, -0.3, 0.2, 0.25, -0.1, 0.05, -0.2, 0.15, 0.3],
            &Device::Cpu,
        )?)?;
    }
    Ok(net)
}

#[test]
fn every_mode_runs_and_every_parameter_gets_a_gradient() -> Result<()> {
    let modes = [
        (InputMode::Full, true, false),
        (InputMode::Full, true, true),
        (InputMode::Full, false, false),
        (InputMode::MeansOnly, true, false),
        (InputMode::MeansOnly, false, false),
        (InputMode::CovOnly, false, false),
        (InputMode::CovOnly, true, true),
    ];
    for (input, tnet, covariance_transform) in modes {
        let cfg = NetConfig {
            input,
            tnet,
            covariance_transform,
            ..tiny()
        };
        let net = with_rotating_tnet(cfg.clone())?;
        let x = tensor(&cells(3, 12, 1), 3, 12)?;
        let out = net.forward_detailed(&x, ForwardMode::Train { dropout: 0.1 })?;
        assert_eq!(out.descriptor.dims(), &[3, 8]);
        assert_eq!(out.network_input.dims(), &[3, 12, input.channels()]);
        assert_eq!(out.tnet_transform.is_some(), tnet);
        let grads = out.descriptor.sqr()?.sum_all()?.backward()?;
        for (name, var) in net.trainable() {
            let g = grads
                .get(var.as_tensor())
                .ok_or(format!("{cfg:?}: no gradient for {name}"))?;
            let a = g.abs()?.sum_all()?.to_scalar::<f32>()?;
            assert!(
                a.is_finite() && a > 0.0,
                "{input:?} tnet {tnet}: {name} |g| = {a}"
            );
        }
    }
    Ok(())
}

#[test]
fn cov_only_with_tnet_needs_covariance_transform() {
    let cfg = NetConfig {
        input: InputMode::CovOnly,
        tnet: true,
        covariance_transform: false,
        ..tiny()
    };
    assert!(matches!(
        NdtTransformer::new(cfg, &Device::Cpu),
        Err(NetError::InvalidConfig(_))
    ));
}

#[test]
fn covariance_is_propagated_as_t_transpose_c_t() -> Result<()> {
    for propagate in [false, true] {
        let cfg = NetConfig {
            covariance_transform: propagate,
            ..tiny()
        };
        let net = with_rotating_tnet(cfg)?;
        let raw = cells(2, 12, 5);
        let out = net.forward_detailed(&tensor(&raw, 2, 12)?, ForwardMode::Eval)?;
        let t = out.tnet_transform.ok_or("no transform")?.to_vec3::<f32>()?;
        let input = out.network_input.to_vec3::<f32>()?;
        for b in 0..2 {
            for n in 0..12 {
                let cell = &raw[(b * 12 + n) * 12..(b * 12 + n + 1) * 12];
                let got = &input[b][n];
                // mu' = mu . T (row vector).
                for j in 0..3 {
                    let want: f64 = (0..3).map(|i| cell[i] as f64 * t[b][i][j] as f64).sum();
                    assert!((got[j] as f64 - want).abs() < 1e-5, "mean");
                }
                // C' = T^T (1000 C) T, or the scaled C itself without propagation.
                for r in 0..3 {
                    for c in 0..3 {
                        let want: f64 = if propagate {
                            let mut s = 0.0;
                            for i in 0..3 {
                                for k in 0..3 {
                                    s += t[b][i][r] as f64
                                        * 1000.0
                                        * cell[3 + i * 3 + k] as f64
                                        * t[b][k][c] as f64;
                                }
                            }
                            s
                        } else {
                            1000.0 * cell[3 + r * 3 + c] as f64
                        };
                        let g = got[3 + r * 3 + c] as f64;
                        assert!((g - want).abs() < 1e-5, "cov {r}{c}: {g} vs {want}");
                    }
                }
            }
        }
    }
    Ok(())
}

#[test]
fn dropout_is_seeded_and_changes_per_step() -> Result<()> {
    let x = tensor(&cells(2, 12, 9), 2, 12)?;
    let run = |steps: u64| -> Result<Vec<f32>> {
        let net = NdtTransformer::new(tiny(), &Device::Cpu)?;
        net.set_train_steps(steps);
        let d = net.forward_detailed(&x, ForwardMode::Train { dropout: 0.3 })?;
        Ok(d.descriptor.flatten_all()?.to_vec1::<f32>()?)
    };
    assert_eq!(run(0)?, run(0)?, "same seed and step, same masks");
    assert_ne!(run(0)?, run(1)?, "the next step draws new masks");
    let net = NdtTransformer::new(tiny(), &Device::Cpu)?;
    let no_drop = net.forward_detailed(&x, ForwardMode::Train { dropout: 0.0 })?;
    assert_ne!(
        no_drop.descriptor.flatten_all()?.to_vec1::<f32>()?,
        run(0)?,
        "dropout 0.3 changes the output"
    );
    Ok(())
}

#[test]
fn describe_rejects_bad_input() -> Result<()> {
    let net = NdtTransformer::new(tiny(), &Device::Cpu)?;
    let c = cells(2, 12, 1);
    assert!(matches!(
        CellBatch::from_rows(c[..c.len() - 1].to_vec(), 12),
        Err(NetError::InvalidInput(_))
    ));
    assert!(matches!(
        net.describe(&CellBatch::new(12)),
        Err(NetError::InvalidInput(_))
    ));
    assert!(matches!(
        net.describe(&CellBatch::from_rows(c.clone(), 6)?),
        Err(NetError::CellCount {
            found: 6,
            expected: 12,
            ..
        })
    ));
    let mut nan = c.clone();
    nan[12 * 13 + 4] = f32::NAN;
    let e = CellBatch::from_rows(nan, 12).err().ok_or("NaN accepted")?;
    assert!(e.to_string().contains("cloud 1, cell 1, channel 4"), "{e}");
    let wrong = Tensor::zeros((2, 11, 12), candle_core::DType::F32, &Device::Cpu)?;
    assert!(matches!(
        net.forward_t(&wrong, false),
        Err(NetError::InvalidInput(_))
    ));
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(8))]

    /// Eval descriptors of a batch are the descriptors of each cloud alone (no cross-talk between
    /// clouds in eval mode), and the T-Net starts as the identity.
    #[test]
    fn eval_is_per_cloud(seed in 0u64..1000) {
        let net = NdtTransformer::new(NetConfig { seed, ..tiny() }, &Device::Cpu).unwrap();
        let c = cells(3, 12, seed);
        let all = net.describe(&CellBatch::from_rows(c.clone(), 12).unwrap()).unwrap();
        for b in 0..3 {
            let one = net.describe(&CellBatch::from_rows(c[b * 144..(b + 1) * 144].to_vec(), 12).unwrap()).unwrap();
            for (x, y) in one.iter().zip(&all[b * 8..(b + 1) * 8]) {
                prop_assert!((x - y).abs() <= 1e-5 * (1.0 + y.abs()));
            }
        }
        let out = net
            .forward_detailed(&tensor(&c, 3, 12).unwrap(), ForwardMode::Eval)
            .unwrap();
        let t = out.tnet_transform.unwrap().to_vec3::<f32>().unwrap();
        for m in t {
            for (i, row) in m.iter().enumerate() {
                for (j, v) in row.iter().enumerate() {
                    prop_assert_eq!(*v, if i == j { 1.0 } else { 0.0 });
                }
            }
        }
    }
}

#[test]
fn the_network_can_be_shared_between_threads() {
    fn assert_send_sync<T: Send + Sync>() {}
    assert_send_sync::<NdtTransformer>();
}

/// Deterministic values in `[lo, hi)` (an LCG).
fn uniform(n: usize, seed: u64, lo: f32, hi: f32) -> Vec<f32> {
    let mut r = Lcg::from_state(seed.wrapping_mul(0x9e37_79b9_7f4a_7c15).wrapping_add(1));
    (0..n).map(|_| lo + r.unit_f32() * (hi - lo)).collect()
}

/// Perturbs every vector (biases, norm parameters, BatchNorm running statistics) so that
/// the folded BatchNorms and LayerNorm affines are not identities.
fn perturb_vectors(net: &NdtTransformer) -> Result<()> {
    for (i, (name, var)) in net.named_tensors().iter().enumerate() {
        if var.rank() != 1 || name.ends_with("num_batches_tracked") {
            continue;
        }
        let n = var.elem_count();
        let vals = if name.ends_with("running_var") {
            uniform(n, i as u64, 0.5, 1.5)
        } else if name.ends_with("running_mean") {
            uniform(n, i as u64, -0.2, 0.2)
        } else {
            let old = var.to_vec1::<f32>()?;
            let d = uniform(n, i as u64, -0.1, 0.1);
            old.iter().zip(&d).map(|(a, b)| a + b).collect()
        };
        var.set(&Tensor::from_vec(vals, n, &Device::Cpu)?)?;
    }
    Ok(())
}

/// max |a - b| / max |b|.
fn rel(a: &Tensor, b: &Tensor) -> Result<f32> {
    let diff = (a - b)?.abs()?.max_all()?.to_scalar::<f32>()?;
    Ok(diff / b.abs()?.max_all()?.to_scalar::<f32>()?)
}

/// A net with a rotating T-Net and perturbed vectors, with the given attention kernel.
fn perturbed(cfg: &NetConfig, kernel: ndt_net::AttentionImpl) -> Result<NdtTransformer> {
    let mut net = with_rotating_tnet(cfg.clone())?;
    perturb_vectors(&net)?;
    net.set_attention_impl(kernel);
    Ok(net)
}

/// Every kernel level this CPU runs (AVX-512, AVX2 + FMA, portable), through the frozen
/// inference model and through the per-forward packing of `NdtTransformer`, equals the candle
/// composition (`AttentionImpl::Reference`: the gemm crate and candle ops, no packed kernel)
/// within 1e-5 relative, on configs that reach every branch: heads of 32, clusters that are a
/// multiple of 16 and clusters padded to 16, feature widths off the 16-grid (`emb_dims` 20 and
/// 100: the aggregation's last block) and an encoder that the fused path cannot take (head
/// width 8: the candle encoder with packed convolutions and NetVLAD).
#[test]
fn every_isa_matches_the_candle_composition() -> Result<()> {
    let base = NetConfig {
        n_cells: 70,
        d_model: 64,
        heads: 2,
        feed_forward: 96,
        layers: 2,
        emb_dims: 48,
        clusters: 16,
        output_dim: 32,
        seed: 5,
        ..NetConfig::paper()
    };
    let configs = [
        base.clone(),
        NetConfig {
            emb_dims: 20,
            ..base.clone()
        },
        NetConfig {
            emb_dims: 100,
            clusters: 8,
            ..base.clone()
        },
        NetConfig {
            heads: 8,
            clusters: 5,
            ..base.clone()
        },
    ];
    let levels = ndt_cpu::runnable();
    let batch = 3;
    for cfg in &configs {
        let reference = perturbed(cfg, ndt_net::AttentionImpl::Reference)?;
        let fused = perturbed(cfg, ndt_net::AttentionImpl::Fused)?;
        let c = cells(batch, cfg.n_cells, 11);
        let x = tensor(&c, batch, cfg.n_cells)?;
        let plain = reference.forward_detailed(&x, ForwardMode::Eval)?;
        let what = format!(
            "emb {} clusters {} heads {}",
            cfg.emb_dims, cfg.clusters, cfg.heads
        );
        for &level in &levels {
            let frozen = ndt_net::FrozenNet::with_level(&fused, level)?;
            let out = frozen.forward_detailed(&x)?;
            let e_enc = rel(&out.encoder, &plain.encoder)?;
            let e_desc = rel(&out.descriptor, &plain.descriptor)?;
            eprintln!("{what}, {level}: encoder {e_enc:.2e}, descriptor {e_desc:.2e}");
            assert!(
                e_enc < 1e-5,
                "{what}, {level}: encoder features differ: {e_enc:e}"
            );
            assert!(
                e_desc < 1e-5,
                "{what}, {level}: descriptors differ: {e_desc:e}"
            );
            let d = frozen.describe(&CellBatch::from_rows(c.clone(), cfg.n_cells)?)?;
            assert_eq!(d, out.descriptor.flatten_all()?.to_vec1::<f32>()?);
        }
        // The per-forward packing of the Var-backed model (the process's level).
        let per_forward = fused.forward_detailed(&x, ForwardMode::Eval)?;
        assert!(
            rel(&per_forward.descriptor, &plain.descriptor)? < 1e-5,
            "{what}"
        );
        // And the descriptor really depends on the input (not a constant).
        let other = fused.forward_detailed(
            &tensor(&cells(batch, cfg.n_cells, 12), batch, cfg.n_cells)?,
            ForwardMode::Eval,
        )?;
        assert!(rel(&other.descriptor, &plain.descriptor)? > 1e-3, "{what}");
    }
    eprintln!(
        "cross-ISA eval checked on {:?} ({})",
        levels,
        ndt_cpu::describe()
    );
    ndt_cpu::require_env()?;
    Ok(())
}

/// A frozen model owns its parameters: changing the network it was made from afterwards
/// changes that network's descriptors, not the frozen ones.
#[test]
fn a_frozen_net_cannot_go_stale() -> Result<()> {
    let cfg = NetConfig {
        n_cells: 40,
        d_model: 32,
        heads: 2,
        feed_forward: 64,
        layers: 1,
        emb_dims: 32,
        clusters: 16,
        output_dim: 16,
        seed: 9,
        ..NetConfig::paper()
    };
    let net = perturbed(&cfg, ndt_net::AttentionImpl::Fused)?;
    let frozen = ndt_net::FrozenNet::new(&net)?;
    let c = cells(2, cfg.n_cells, 4);
    let c = CellBatch::from_rows(c, cfg.n_cells)?;
    let before = frozen.describe(&c)?;
    assert_eq!(before, net.describe(&c)?);
    perturb_vectors(&net)?; // in place, through the shared Vars
    let changed = net.describe(&c)?;
    assert_ne!(changed, before);
    assert_eq!(frozen.describe(&c)?, before);
    Ok(())
}
