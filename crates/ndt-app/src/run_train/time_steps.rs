//! `--time-steps N`: times training steps of the configured network and batch on random cells
//! (no data needed) and prints the step time and peak memory.

use std::time::Instant;

use candle_core::{Device, Tensor};
use ndt_net::train::{
    Optimizer, PairRelations, TrainConfig, TrainableModel, step_gradients, step_loss,
};
use ndt_net::{NdtTransformer, NetConfig};

/// Peak resident memory of this process (Linux `VmHWM`), MiB.
fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

/// Times `steps` training steps (forward, loss, backward, optimiser) on random cells.
pub(crate) fn time_steps(
    config: &TrainConfig,
    net_cfg: NetConfig,
    steps: usize,
) -> anyhow::Result<()> {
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
    // In-batch losses: the step's clouds as (query, positive) pairs of distinct places.
    let relations = (config.loss.kind.in_batch()).then(|| PairRelations::consecutive_pairs(clouds));
    let mut times = Vec::new();
    if let Some(split) = config.batch.split_size {
        // Multi-staged: the step as the trainer runs it (embed pass, loss, gradient pass).
        println!("multi-staged backpropagation in chunks of {split} clouds");
        for step in 0..steps {
            let t = Instant::now();
            let (value, grads) = step_gradients(&net, &x, relations.as_ref(), config, step as u64)?;
            let t_grad = t.elapsed().as_secs_f64();
            let report = optimizer.step(&grads, config.optimizer.lr)?;
            drop(grads);
            let total = t.elapsed().as_secs_f64();
            println!(
                "step {step}: {total:.3} s (embed + loss + gradient passes {t_grad:.3}, optimiser {:.4}), loss {value:.4}, {} tensors without gradient",
                total - t_grad,
                report.without_grad.len()
            );
            times.push(total);
        }
    } else {
        time_one_pass_steps(
            config,
            &net,
            &mut optimizer,
            &x,
            relations.as_ref(),
            steps,
            &mut times,
        )?;
    }
    report(&times);
    Ok(())
}

/// One-pass steps, timed per phase (forward, backward, optimiser, freeing the graph).
fn time_one_pass_steps(
    config: &TrainConfig,
    net: &NdtTransformer,
    optimizer: &mut Optimizer,
    x: &Tensor,
    relations: Option<&PairRelations>,
    steps: usize,
    times: &mut Vec<f64>,
) -> anyhow::Result<()> {
    for step in 0..steps {
        let t = Instant::now();
        let d = TrainableModel::forward_train(net, x, step as u64)?;
        let t_fwd = t.elapsed().as_secs_f64();
        let loss = step_loss(&d, relations, &config.batch, &config.loss)?;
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
    Ok(())
}

/// Prints the mean and minimum of the steps after the first, and the peak memory.
fn report(times: &[f64]) {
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
}
