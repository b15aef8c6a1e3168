//! Helpers shared by the `ndt` end-to-end tests: running the built binary, checking its one-line
//! errors, tiny network configs.

#![allow(dead_code)] // each test binary uses a part

use std::process::{Command, Output};

use ndt_net::NetConfig;

/// The tests' result type.
pub type Result<T> = std::result::Result<T, Box<dyn std::error::Error>>;

/// Runs the built `ndt` with `args`.
pub fn ndt(args: &[&str]) -> Result<Output> {
    Ok(Command::new(env!("CARGO_BIN_EXE_ndt"))
        .args(args)
        .output()?)
}

/// A tiny network (one layer, `d_model` 8) of `n_cells` cells and `output_dim` descriptors.
pub fn tiny_net(n_cells: usize, output_dim: usize, seed: u64) -> NetConfig {
    NetConfig {
        n_cells,
        d_model: 8,
        heads: 2,
        feed_forward: 16,
        layers: 1,
        emb_dims: 16,
        clusters: 4,
        output_dim,
        seed,
        ..NetConfig::paper()
    }
}

/// A deterministic LCG in [0, 1).
pub fn lcg(seed: u64) -> impl FnMut() -> f64 {
    let mut state = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
    move || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (state >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// Asserts a successful run (stderr in the message otherwise).
pub fn assert_ok(out: &Output) {
    assert!(
        out.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Asserts a failed run with exactly one stderr line, `error: ...`, containing every `needle`.
pub fn assert_one_error(out: &Output, needles: &[&str]) {
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "expected failure, stderr: {stderr}");
    let lines: Vec<&str> = stderr.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "expected one error line, got: {stderr}");
    assert!(lines[0].starts_with("error: "), "{}", lines[0]);
    for n in needles {
        assert!(lines[0].contains(n), "{:?} not in {:?}", n, lines[0]);
    }
}
