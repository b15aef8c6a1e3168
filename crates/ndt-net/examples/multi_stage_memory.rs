//! Peak memory and time of one truncated Smooth-AP gradient over a large batch:
//! `cargo run --release -p ndt-net --example multi_stage_memory -- [small|paper] BATCH CHUNK
//! [one-pass]`. Multi-staged backpropagation (`ndt_net::train::multi_staged_backward`) in chunks
//! of CHUNK clouds, or with `one-pass` one autograd graph over the whole batch. Run one case per
//! process: the figure is the process's peak resident set (`VmHWM` of `/proc/self/status`, Linux).
//!
//! The clouds are synthetic cells (`[BATCH, n_cells, 12]`), the places lie on a line (positives
//! within 10 m, negatives beyond 50 m), and both passes run the network in train mode.

/// mimalloc, tuned in `main`: tensor-sized blocks are reused without page faults.
#[global_allocator]
static GLOBAL: ndt_net::TensorAllocator = ndt_net::TensorAllocator;

use std::time::Instant;

use candle_core::{Device, Tensor};
use ndt_net::train::{PairMasks, SmoothApConfig, multi_staged_backward, truncated_smooth_ap};
use ndt_net::{NdtTransformer, NetConfig};

fn peak_rss_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|kb| kb.parse::<f64>().ok())
        })
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    ndt_net::tune_allocator_for_tensors();
    let args: Vec<String> = std::env::args().collect();
    let config = match args.get(1).map(String::as_str) {
        Some("paper") => NetConfig::paper(),
        _ => NetConfig::small(),
    };
    let batch: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(256);
    let chunk: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(64);
    let one_pass = args.get(4).is_some_and(|s| s == "one-pass");
    let net = NdtTransformer::new(config.clone(), &Device::Cpu)?;
    let n = config.n_cells;
    let cells: Vec<f32> = (0..batch * n * 12)
        .map(|i| ((i * 7919 % 1000) as f32 / 500.0 - 1.0) * if i % 12 < 3 { 1.0 } else { 1e-3 })
        .collect();
    let cells = Tensor::from_vec(cells, (batch, n, 12), &Device::Cpu)?;
    // Places every 4 m along a road driven 8 times: positives are the other drives' nearby places.
    let at: Vec<f64> = (0..batch)
        .map(|i| (i / 8) as f64 * 4.0 + (i % 8) as f64 * 0.3)
        .collect();
    let mut masks = PairMasks {
        n: batch,
        positives: vec![false; batch * batch],
        negatives: vec![false; batch * batch],
    };
    for i in 0..batch {
        for j in 0..batch {
            let d = (at[i] - at[j]).abs();
            masks.positives[i * batch + j] = i != j && d <= 10.0;
            masks.negatives[i * batch + j] = d > 50.0;
        }
    }
    let loss_config = SmoothApConfig::default();
    let loss = |x: &Tensor| truncated_smooth_ap(x, &masks, &loss_config);
    let before = peak_rss_mb();
    let t = Instant::now();
    let value = if one_pass {
        let l = loss(&net.forward_train(&cells)?)?;
        let _grads = l.backward()?;
        l.to_scalar::<f32>()? as f64
    } else {
        let vars: Vec<candle_core::Var> = net
            .trainable()
            .into_iter()
            .map(|(_, v)| v.clone())
            .collect();
        let (value, _grads) = multi_staged_backward(
            batch,
            chunk,
            &vars,
            |r, _graph| {
                net.forward_train(&cells.narrow(0, r.start, r.len())?)
                    .map_err(|e| candle_core::Error::Msg(e.to_string()))
            },
            loss,
        )?;
        value
    };
    let seconds = t.elapsed().as_secs_f64();
    println!(
        "{}; {} cells, batch {batch}, {}: loss {value:.4}, {seconds:.1} s, peak RSS {:.0} MB (inputs and model {:.0} MB)",
        ndt_cpu::describe(),
        n,
        if one_pass {
            "one pass".to_string()
        } else {
            format!("multi-staged, chunk {chunk}")
        },
        peak_rss_mb(),
        before
    );
    Ok(())
}
