//! `ndt loop-closure` end to end: a KITTI-odometry sequence from the synthetic city's 32-beam
//! lidar on a route around one block (it comes back to its start), tiny random weights saved
//! by the test, and the error cases.

mod common;

use std::path::{Path, PathBuf};
use std::process::Output;

use common::{Result, ndt};

use ndt_net::{NdtTransformer, NetConfig};
use ndt_synth::{LidarKind, Outputs, SynthConfig};
use serde_json::Value;

fn tiny_config(n_cells: usize, output_dim: usize) -> NetConfig {
    common::tiny_net(n_cells, output_dim, 3)
}

fn save_weights(dir: &Path, name: &str, cfg: NetConfig) -> Result<PathBuf> {
    let net = NdtTransformer::new(cfg, &candle_core::Device::Cpu)?;
    let path = dir.join(name);
    net.save(&path)?;
    Ok(path)
}

/// A short sequence once around the block between grid nodes [6, 4] and [7, 5] and on along its
/// first street again: one scan per second.
fn synthetic_sequence(out: &Path) -> Result<PathBuf> {
    let mut cfg = SynthConfig::tiny(11);
    cfg.route.nodes = vec![[7, 4], [7, 5], [6, 5], [6, 4], [7, 4], [7, 5]];
    cfg.runs.n_runs = 1;
    cfg.runs.speed_mps = [12.0, 12.0];
    cfg.sensor.lidar = LidarKind::Velodyne32;
    cfg.sensor.velodyne_azimuths = 256;
    cfg.sensor.velodyne_rate_hz = 1.0;
    cfg.outputs = Outputs {
        raw: true,
        benchmark: false,
        dense: false,
    };
    ndt_synth::generate(&cfg, out, &|_| {})?;
    Ok(out.join("kitti/sequences/00"))
}

fn lines(out: &Output) -> Result<Vec<Value>> {
    let s = String::from_utf8(out.stdout.clone())?;
    Ok(s.lines()
        .map(serde_json::from_str)
        .collect::<std::result::Result<_, _>>()?)
}

#[test]
fn loop_closure_on_a_synthetic_sequence() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let seq = synthetic_sequence(&dir.path().join("synth"))?;
    let poses = std::fs::read_to_string(seq.join("poses.txt"))?;
    let n_scans = poses.lines().count();
    assert!(n_scans > 30, "{n_scans} scans");
    let weights = save_weights(dir.path(), "tiny.safetensors", tiny_config(64, 16))?;
    let (window_s, stride) = (20.0, 2);
    let (stride_s, window_text) = (stride.to_string(), window_s.to_string());
    let run = |extra: &[&str]| -> Result<Output> {
        let mut args = vec![
            "loop-closure",
            "--weights",
            weights.to_str().ok_or("path")?,
            seq.to_str().ok_or("path")?,
            "--scans-per-submap",
            "3",
            "--stride",
            &stride_s,
            "--exclude-s",
            &window_text,
            "--top-k",
            "2",
            "--gt-radius-m",
            "15",
        ];
        args.extend_from_slice(extra);
        ndt(&args)
    };
    let out = run(&[])?;
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let values = lines(&out)?;
    let (pairs, rest): (Vec<&Value>, Vec<&Value>) =
        values.iter().partition(|v| v["type"] == "pair");
    assert_eq!(rest.len(), 1, "one metrics line");
    let m = rest[0];
    assert_eq!(m["type"], "metrics");
    let n_submaps = m["submaps"].as_u64().ok_or("submaps")? as usize;
    assert_eq!(n_submaps, (n_scans - 3) / stride + 1);
    // One scan per second: the anchor scan index is its time in seconds.
    let mut rank1 = 0;
    for p in &pairs {
        let (q, c) = (
            p["query_scan"].as_f64().ok_or("q")?,
            p["candidate_scan"].as_f64().ok_or("c")?,
        );
        assert!(q - c > window_s, "{p}");
        assert!(p["candidate"].as_u64() < p["query"].as_u64());
        assert!(p["distance"].as_f64().ok_or("d")? >= 0.0);
        let rank = p["rank"].as_u64().ok_or("rank")?;
        assert!(rank == 1 || rank == 2);
        rank1 += usize::from(rank == 1);
        assert_eq!(
            p["true_loop"].as_bool(),
            Some(p["gt_distance_m"].as_f64().ok_or("gt")? <= 15.0)
        );
    }
    assert_eq!(rank1, m["queries"].as_u64().ok_or("queries")? as usize);
    assert!(rank1 > 0);
    // The route returns to its start: some queries have a true loop.
    let positives = m["positives"].as_u64().ok_or("positives")?;
    assert!(
        positives > 0,
        "{m}\n{}",
        poses
            .lines()
            .step_by(5)
            .map(|l| {
                let v: Vec<&str> = l.split(' ').collect();
                format!("{} {} {}", v[3], v[7], v[11])
            })
            .collect::<Vec<_>>()
            .join("\n")
    );
    for point in m["curve"].as_array().ok_or("curve")? {
        for key in ["precision", "recall", "f1"] {
            let v = point[key].as_f64().ok_or("value")?;
            assert!((0.0..=1.0).contains(&v), "{point}");
        }
    }
    let best = &m["max_f1"];
    let (p, r, f) = (
        best["precision"].as_f64().ok_or("p")?,
        best["recall"].as_f64().ok_or("r")?,
        best["f1"].as_f64().ok_or("f")?,
    );
    // Random weights: any F1 is possible, but it must be the harmonic mean and the maximum.
    let harmonic = if p + r > 0.0 {
        2.0 * p * r / (p + r)
    } else {
        0.0
    };
    assert!((f - harmonic).abs() < 1e-9, "{best}");
    for point in m["curve"].as_array().ok_or("curve")? {
        assert!(
            point["f1"].as_f64().ok_or("f1")? <= f + 1e-12,
            "{point} vs {best}"
        );
    }
    assert!(stderr.contains("max-F1"), "{stderr}");

    // --max-distance 0 prints no pair (random weights never give identical descriptors here)
    // and the same metrics; --exclude-frames works without times.
    let out = ndt(&[
        "loop-closure",
        "--weights",
        weights.to_str().ok_or("path")?,
        seq.to_str().ok_or("path")?,
        "--scans-per-submap",
        "3",
        "--stride",
        "2",
        "--exclude-frames",
        "20",
        "--max-distance",
        "0",
    ])?;
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let values = lines(&out)?;
    assert_eq!(values.len(), 1);
    assert_eq!(values[0]["type"], "metrics");

    // --normalise (benchmark-style clouds, PointNetVLAD sampler): the same submaps and ground
    // truth (from the poses), other descriptors, so other candidate distances.
    let normalised = run(&["--normalise"])?;
    assert!(
        normalised.status.success(),
        "{}",
        String::from_utf8_lossy(&normalised.stderr)
    );
    let values_n = lines(&normalised)?;
    let metrics_n = values_n.last().ok_or("no metrics")?;
    for key in ["submaps", "queries", "positives"] {
        assert_eq!(metrics_n[key], m[key], "{key}");
    }
    let distances =
        |v: &[&Value]| -> Vec<f64> { v.iter().filter_map(|p| p["distance"].as_f64()).collect() };
    let pairs_n: Vec<&Value> = values_n.iter().filter(|v| v["type"] == "pair").collect();
    assert_eq!(pairs_n.len(), pairs.len());
    assert_ne!(distances(&pairs_n), distances(&pairs));

    // --max-range: each scan is cut at 20 m from its own lidar before the submap is built;
    // the count on stderr is checked against the scan files read here (float32 x y z i).
    let ranged = run(&["--max-range", "20"])?;
    let stderr_r = String::from_utf8_lossy(&ranged.stderr);
    assert!(ranged.status.success(), "{stderr_r}");
    let mut scans: Vec<PathBuf> = std::fs::read_dir(seq.join("velodyne"))?
        .map(|e| e.map(|e| e.path()))
        .collect::<std::result::Result<_, _>>()?;
    scans.sort();
    let beyond: Vec<usize> = scans
        .iter()
        .map(|p| -> Result<usize> {
            let bytes = std::fs::read(p)?;
            Ok(bytes
                .chunks_exact(16)
                .filter(|c| {
                    let f = |i: usize| {
                        f64::from(f32::from_le_bytes([c[i], c[i + 1], c[i + 2], c[i + 3]]))
                    };
                    (f(0).powi(2) + f(4).powi(2) + f(8).powi(2)).sqrt() > 20.0
                })
                .count())
        })
        .collect::<Result<_>>()?;
    let expected: usize = (0..n_submaps)
        .map(|i| beyond[i * stride..i * stride + 3].iter().sum::<usize>())
        .sum();
    assert!(expected > 0, "the synthetic scans reach beyond 20 m");
    assert!(
        stderr_r.contains(&format!(
            "dropped 0 non-finite points, {expected} beyond --max-range, 0 outside --crop"
        )),
        "{stderr_r}"
    );
    let metrics_r = lines(&ranged)?.pop().ok_or("no metrics")?;
    assert_eq!(metrics_r["submaps"], m["submaps"]);
    let out = run(&["--max-range", "0"])?;
    assert_one_line_error(&out, "--max-range")?;

    // Mismatched weights: a network of another cell count still describes (the sampler follows
    // the weights), but weights with a broken config must fail with one line.
    let bad = dir.path().join("bad.safetensors");
    std::fs::write(&bad, b"not safetensors")?;
    let out = ndt(&[
        "loop-closure",
        "--weights",
        bad.to_str().ok_or("path")?,
        seq.to_str().ok_or("path")?,
    ])?;
    assert_one_line_error(&out, "bad.safetensors")?;
    let out = ndt(&[
        "loop-closure",
        "--weights",
        weights.to_str().ok_or("path")?,
        "--net-config",
        "paper",
        seq.to_str().ok_or("path")?,
    ])?;
    assert_one_line_error(&out, "tiny.safetensors")?;
    Ok(())
}

fn assert_one_line_error(out: &Output, needle: &str) -> Result<()> {
    let stderr = String::from_utf8(out.stderr.clone())?;
    assert!(!out.status.success(), "{stderr}");
    assert_eq!(stderr.trim_end().lines().count(), 1, "{stderr}");
    assert!(
        stderr.starts_with("error: ") && stderr.contains(needle),
        "{stderr}"
    );
    assert!(out.stdout.is_empty());
    Ok(())
}

#[test]
fn loop_closure_errors_are_one_line() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let weights = save_weights(dir.path(), "tiny.safetensors", tiny_config(16, 8))?;
    let w = weights.to_str().ok_or("path")?;
    // Missing directory.
    let missing = dir.path().join("no_such_seq");
    let out = ndt(&[
        "loop-closure",
        "--weights",
        w,
        missing.to_str().ok_or("path")?,
    ])?;
    assert_one_line_error(&out, "no_such_seq")?;
    // No poses.
    let seq = dir.path().join("seq");
    std::fs::create_dir_all(seq.join("velodyne"))?;
    std::fs::write(seq.join("velodyne/000000.bin"), [0u8; 32])?;
    let s = seq.to_str().ok_or("path")?;
    let out = ndt(&["loop-closure", "--weights", w, s])?;
    assert_one_line_error(&out, "poses.txt")?;
    // Wrong format: a pose line of 11 numbers, then a scan not a multiple of 16 bytes.
    std::fs::write(seq.join("poses.txt"), "1 0 0 0 0 1 0 0 0 0 1\n")?;
    let out = ndt(&["loop-closure", "--weights", w, s])?;
    assert_one_line_error(&out, "poses.txt:1")?;
    std::fs::write(seq.join("poses.txt"), "1 0 0 0 0 1 0 0 0 0 1 0\n")?;
    std::fs::write(seq.join("velodyne/000000.bin"), [0u8; 20])?;
    let out = ndt(&[
        "loop-closure",
        "--weights",
        w,
        s,
        "--scans-per-submap",
        "1",
        "--exclude-frames",
        "0",
    ])?;
    assert_one_line_error(&out, "000000.bin")?;
    // No times.txt with the default --exclude-s.
    std::fs::write(seq.join("velodyne/000000.bin"), [0u8; 32])?;
    let out = ndt(&["loop-closure", "--weights", w, s, "--scans-per-submap", "1"])?;
    assert_one_line_error(&out, "times.txt")?;
    // Missing weights.
    let out = ndt(&["loop-closure", "--weights", "/nonexistent/w.safetensors", s])?;
    assert_one_line_error(&out, "w.safetensors")?;
    Ok(())
}

/// Without `--weights`, loop-closure takes the committed model for its input: the metric-lidar
/// model for cells in metres (the same output as naming its file), the benchmark-cloud model
/// with `--normalise`, each named on stderr; `NDT_MODELS_DIR` naming a folder without the model
/// is one error line naming that folder and `--weights`.
#[test]
fn loop_closure_defaults_to_the_committed_model_for_its_input() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let seq = synthetic_sequence(&dir.path().join("synth"))?;
    let seq = seq.to_str().ok_or("path")?;
    let default = common::check_default_models(
        &[
            "loop-closure",
            seq,
            "--scans-per-submap",
            "5",
            "--stride",
            "4",
        ],
        &["--normalise"],
        &dir.path().join("no_models"),
    )?;
    assert!(!lines(&default)?.is_empty());
    Ok(())
}
