//! The committed models, pinned on three real cell files each: `data/models/small.safetensors`
//! on normalised benchmark cells (`tests/data/committed_model/`) and
//! `data/models/small_metric.safetensors` on cells in metres (`tests/data/metric_model/`).
//! Their descriptors must stay those PyTorch computes from the same weights and cells
//! (`committed_model/make_committed_model_golden.py`) to 1e-4 on every kernel level this CPU
//! runs, so drift between ISAs, releases or a retrained file shows.

use std::path::{Path, PathBuf};

use ndt_net::{FrozenNet, NdtTransformer, NetConfig, read_config};
use ndt_testkit::golden;

type Result<T> = std::result::Result<T, Box<dyn std::error::Error>>;

const CELL_FILES: [&str; 3] = ["cells_a_ndt.bin", "cells_b_ndt.bin", "cells_c_ndt.bin"];

fn data(dir: &str, name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(dir)
        .join(name)
}

/// The three cell files of `dir` as one raw batch `[3, n_cells, 12]` (f64 -> f32, as the
/// readers do).
fn cells(dir: &str, n_cells: usize) -> Result<Vec<f32>> {
    let mut out = Vec::new();
    for name in CELL_FILES {
        let vals = golden::read_official_cells(&data(dir, name))?;
        if vals.len() != n_cells * 12 {
            return Err(format!(
                "{name}: {} cells, the model expects {n_cells}",
                vals.len() / 12
            )
            .into());
        }
        out.extend(vals.iter().map(|&v| v as f32));
    }
    Ok(out)
}

/// Largest `|got - want|` over the largest `|want|`, and the largest absolute difference.
fn errors(got: &[f32], want: &[f32]) -> (f32, f32) {
    let diff = got
        .iter()
        .zip(want)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    let scale = want.iter().map(|b| b.abs()).fold(0.0f32, f32::max);
    (diff / scale.max(f32::MIN_POSITIVE), diff)
}

#[test]
fn committed_model_descriptors_are_pinned_on_every_isa() -> Result<()> {
    pinned(
        &golden::committed_model(),
        "committed_model",
        NetConfig::small(),
    )
}

/// The metric-lidar model: the small preset with the covariance scale for metres.
#[test]
fn metric_model_descriptors_are_pinned_on_every_isa() -> Result<()> {
    let cfg = NetConfig {
        cov_scale: 10.0,
        ..NetConfig::small()
    };
    pinned(&golden::committed_metric_model(), "metric_model", cfg)
}

/// `model` has config `want_cfg` and gives PyTorch's descriptors of the cells in `dir` on
/// every runnable level and through `NdtTransformer::describe`.
fn pinned(model: &Path, dir: &str, want_cfg: NetConfig) -> Result<()> {
    let cfg = read_config(model)?;
    assert_eq!(cfg, want_cfg, "{}", model.display());
    let net = NdtTransformer::load(model, &candle_core::Device::Cpu)?;
    let input = cells(dir, cfg.n_cells)?;

    let reference = candle_core::safetensors::load(
        data(dir, "committed_model_descriptors.safetensors"),
        &candle_core::Device::Cpu,
    )?;
    // The reference was computed from exactly these cells.
    let ref_input = reference["input_raw"].flatten_all()?.to_vec1::<f32>()?;
    assert_eq!(
        ref_input, input,
        "the cell files are not the reference input"
    );
    let want = &reference["descriptor_eval"];
    assert_eq!(want.dims(), &[3, cfg.output_dim]);
    let want = want.flatten_all()?.to_vec1::<f32>()?;

    let batch = ndt_net::CellBatch::from_rows(input.clone(), cfg.n_cells)?;
    let levels = ndt_cpu::runnable();
    for &level in &levels {
        let frozen = FrozenNet::with_level(&net, level)?;
        let got = frozen.describe(&batch)?;
        let (rel, abs) = errors(&got, &want);
        eprintln!("level {level}: relative error {rel:.3e} (max abs {abs:.3e})");
        assert!(
            rel <= 1e-4,
            "level {level}: relative error {rel:.3e} > 1e-4"
        );
    }
    // The training model's describe (the same file, no frozen copy) agrees too.
    let (rel, _) = errors(&net.describe(&batch)?, &want);
    assert!(
        rel <= 1e-4,
        "NdtTransformer::describe: relative error {rel:.3e} > 1e-4"
    );
    eprintln!("{} pinned on: {levels:?}", model.display());
    ndt_cpu::require_env()?;
    Ok(())
}
