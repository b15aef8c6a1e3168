//! Helpers shared by the `ndt` end-to-end tests: running the built binary, checking its one-line
//! errors, tiny network configs.

#![allow(dead_code)] // each test binary uses a part

use std::process::{Command, Output};

#[allow(unused_imports)] // not every test binary uses it
pub use ndt_testkit::nets::tiny_net;

/// The tests' result type.
pub type Result<T> = std::result::Result<T, Box<dyn std::error::Error>>;

/// Runs the built `ndt` with `args`.
pub fn ndt(args: &[&str]) -> Result<Output> {
    Ok(Command::new(env!("CARGO_BIN_EXE_ndt"))
        .args(args)
        .output()?)
}

/// The tests' LCG ([`ndt_testkit::Lcg`]) as a closure, uniform in [0, 1).
pub fn lcg(seed: u64) -> impl FnMut() -> f64 {
    let mut r = ndt_testkit::Lcg::new(seed);
    move || r.unit_f64()
}

/// A small deterministic scene of `n` points: a ground plane, two walls and a pole in a 10 m
/// box, with a little noise from the tests' LCG.
pub fn scene(n: usize, seed: u64) -> Result<ndt_core::Cloud> {
    let mut r = lcg(seed);
    let mut xyz = Vec::with_capacity(3 * n);
    for i in 0..n {
        let (a, b, noise) = (r() * 10.0, r() * 4.0, (r() - 0.5) * 0.02);
        let p = match i % 4 {
            0 | 1 => [a, r() * 10.0, noise],
            2 => [a, noise, b],
            _ => [noise, a, b],
        };
        xyz.extend_from_slice(&p);
    }
    Ok(ndt_core::Cloud::from_xyz(&xyz)?)
}

/// `ndt index build --descriptors NPY --places PLACES -o DB` (with `--force` if `force`).
pub fn index_build(
    npy: &std::path::Path,
    places: &std::path::Path,
    db: &std::path::Path,
    force: bool,
) -> Result<Output> {
    let path = |p: &std::path::Path| p.to_str().expect("utf-8 temp path").to_string();
    let mut args = vec![
        "index".to_string(),
        "build".into(),
        "--descriptors".into(),
        path(npy),
        "--places".into(),
        path(places),
        "-o".into(),
        path(db),
    ];
    if force {
        args.push("--force".into());
    }
    Ok(Command::new(env!("CARGO_BIN_EXE_ndt"))
        .args(&args)
        .output()?)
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

/// Runs the built `ndt` with `args` and `NDT_MODELS_DIR` set to `models` (removed when `None`,
/// so the default search runs).
pub fn ndt_with_models(args: &[&str], models: Option<&std::path::Path>) -> Result<Output> {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_ndt"));
    cmd.args(args);
    match models {
        Some(d) => cmd.env("NDT_MODELS_DIR", d),
        None => cmd.env_remove("NDT_MODELS_DIR"),
    };
    Ok(cmd.output()?)
}

/// The default-model behaviour of a command that takes one when `--weights` is left out
/// (`ndt locate`, `ndt loop-closure`), run as `args` (no `--weights`):
/// - it takes the metric-lidar model and names it on stderr, with the same stdout as naming
///   its file (`--weights data/models/small_metric.safetensors`);
/// - with `benchmark_flag` it names the benchmark-cloud model instead;
/// - with `NDT_MODELS_DIR` a folder without the model (`empty`, created here) it is one error
///   line naming the model, the folder, `--weights` and `NDT_MODELS_DIR`, and no stdout.
///
/// Returns the default run's output.
pub fn check_default_models(
    args: &[&str],
    benchmark_flag: &[&str],
    empty: &std::path::Path,
) -> Result<Output> {
    let metric = ndt_testkit::golden::committed_metric_model();
    let metric = metric.to_str().ok_or("path")?;
    let named = ndt_with_models(&[args, &["--weights", metric]].concat(), None)?;
    assert_ok(&named);
    let default = ndt_with_models(args, None)?;
    assert_ok(&default);
    let stderr = String::from_utf8_lossy(&default.stderr);
    assert!(
        stderr.contains("small_metric.safetensors (the metric-lidar model"),
        "{stderr}"
    );
    assert!(!default.stdout.is_empty());
    assert_eq!(default.stdout, named.stdout);

    let benchmark = ndt_with_models(&[args, benchmark_flag].concat(), None)?;
    let stderr = String::from_utf8_lossy(&benchmark.stderr);
    assert!(
        stderr.contains("small.safetensors (the model for normalised benchmark clouds"),
        "{stderr}"
    );

    std::fs::create_dir(empty)?;
    let out = ndt_with_models(args, Some(empty))?;
    let empty = empty.to_str().ok_or("path")?;
    assert_one_error(
        &out,
        &[
            "small_metric.safetensors",
            "--weights",
            "NDT_MODELS_DIR",
            empty,
        ],
    );
    assert!(out.stdout.is_empty());
    Ok(default)
}
