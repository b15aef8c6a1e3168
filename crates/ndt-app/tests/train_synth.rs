//! `ndt synth` and `ndt train` end to end with the built binary: the synthetic benchmark's files
//! (and the same bytes as the library makes), the KITTI-style sequence, a two-step training run
//! on a tiny prepared set whose final weights `ndt describe` loads, and the error cases (one
//! error line naming the file, exit 1, nothing written).

mod common;

use std::path::{Path, PathBuf};
use std::process::Output;
use std::sync::OnceLock;

use common::{Result, assert_ok, assert_one_error, ndt};

use ndt_data::oxford::SubmapSet;
use ndt_data::oxford::{CellsMode, EvalOptions, PrepareOptions, RunSelection, TrainingOptions};
use ndt_net::{NdtTransformer, NetConfig};
use ndt_sample::SamplerConfig;
use ndt_synth::{Outputs, SynthConfig};

fn s(p: &Path) -> Result<&str> {
    Ok(p.to_str().ok_or("not a UTF-8 path")?)
}

/// Every file under `dir`, relative, sorted.
fn files_under(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d)? {
            let p = e?.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push(p.strip_prefix(dir)?.to_path_buf());
            }
        }
    }
    out.sort();
    Ok(out)
}

/// The tiny network the prepared fixture's cells are made for.
fn tiny_net() -> NetConfig {
    common::tiny_net(64, 16, 3)
}

/// The run config of the tiny network: one epoch of two steps of 1 + 1 + 2 + 1 clouds.
fn tiny_run_config() -> String {
    let net = tiny_net();
    format!(
        "seed = 7\nepochs = 1\nmax_steps_per_epoch = 2\n\n[batch]\nqueries_per_step = 1\n\
         positives_per_query = 1\nnegatives_per_query = 2\n\n[mining]\nhard_negatives = 1\n\n[validation]\nbatch = 16\n\n\
         [net]\npreset = \"paper\"\nn_cells = {}\nd_model = {}\nheads = {}\nfeed_forward = {}\n\
         layers = {}\nemb_dims = {}\nclusters = {}\noutput_dim = {}\nseed = {}\n",
        net.n_cells,
        net.d_model,
        net.heads,
        net.feed_forward,
        net.layers,
        net.emb_dims,
        net.clusters,
        net.output_dim,
        net.seed
    )
}

/// The `tiny` synthetic benchmark (2 runs) made by `ndt synth` and its cells (64 per submap,
/// PointNetVLAD sampler preset) prepared by `ndt_data::oxford::prepare`, once per test binary
/// under Cargo's temporary directory. Returns `(synthetic dir, prepared dir)`.
fn fixture() -> Result<&'static (PathBuf, PathBuf)> {
    static FIXTURE: OnceLock<std::result::Result<(PathBuf, PathBuf), String>> = OnceLock::new();
    let made = FIXTURE.get_or_init(|| make_fixture().map_err(|e| e.to_string()));
    made.as_ref().map_err(|e| e.clone().into())
}

fn make_fixture() -> Result<(PathBuf, PathBuf)> {
    let root = Path::new(env!("CARGO_TARGET_TMPDIR")).join("ndt-app-train-synth");
    if root.exists() {
        std::fs::remove_dir_all(&root)?;
    }
    let synthetic = root.join("synthetic");
    let out = ndt(&[
        "synth",
        "--preset",
        "tiny",
        "--runs",
        "2",
        "--outputs",
        "benchmark",
        "--out",
        s(&synthetic)?,
    ])?;
    assert_ok(&out);
    let prepared = root.join("prepared");
    prepare_tiny(&synthetic, &prepared, RunSelection::All)?;
    Ok((synthetic, prepared))
}

/// Prepares the synthetic benchmark's cells (64 per submap, PointNetVLAD sampler preset) into
/// `out`, training on `training_runs`, evaluating on every run.
fn prepare_tiny(synthetic: &Path, out: &Path, training_runs: RunSelection) -> Result<()> {
    let mut options = PrepareOptions::new(synthetic.join("benchmark_datasets"), out);
    options.cells = CellsMode::Benchmark;
    options.sampler = Some(SamplerConfig {
        n_cells: tiny_net().n_cells,
        ..SamplerConfig::pointnetvlad()
    });
    options.training = TrainingOptions {
        runs: training_runs,
        ..TrainingOptions::default()
    };
    options.eval = EvalOptions {
        runs: RunSelection::All,
        ..EvalOptions::default()
    };
    ndt_data::oxford::prepare(&options)?;
    Ok(())
}

/// `ndt synth` writes the benchmark layout: one folder per run with both CSVs, a `.bin` per CSV
/// row, the config; byte for byte what `ndt_synth::generate` writes for the same flags.
#[test]
fn synth_writes_the_benchmark_layout_of_the_library() -> Result<()> {
    let (synthetic, _) = fixture()?;
    let oxford = synthetic.join("benchmark_datasets/oxford");
    let mut runs: Vec<PathBuf> = std::fs::read_dir(&oxford)?
        .map(|e| e.map(|e| e.path()))
        .collect::<std::result::Result<_, _>>()?;
    runs.sort();
    assert_eq!(runs.len(), 2, "{runs:?}");
    for run in &runs {
        for (csv, dir) in [
            (SubmapSet::Test.csv_name(), SubmapSet::Test.cloud_dir()),
            (
                "pointcloud_locations_20m_10overlap.csv",
                "pointcloud_20m_10overlap",
            ),
        ] {
            let text = std::fs::read_to_string(run.join(csv))?;
            let rows: Vec<&str> = text.lines().skip(1).collect();
            assert!(!rows.is_empty(), "{}", run.join(csv).display());
            for row in rows {
                let stamp = row.split(',').next().ok_or("empty row")?;
                let bin = run.join(dir).join(format!("{stamp}.bin"));
                // 4096 points x 3 float64 (the PointNetVLAD layout).
                assert_eq!(
                    std::fs::metadata(&bin)?.len(),
                    4096 * 3 * 8,
                    "{}",
                    bin.display()
                );
            }
        }
    }
    // The same files and bytes as the library with the flags' config.
    let mut cfg = SynthConfig::tiny(0);
    cfg.runs.n_runs = 2;
    cfg.outputs = Outputs {
        raw: false,
        benchmark: true,
        dense: false,
    };
    let dir = tempfile::tempdir()?;
    ndt_synth::generate(&cfg, dir.path(), &|_| {})?;
    let files = files_under(synthetic)?;
    assert_eq!(files, files_under(dir.path())?);
    for f in &files {
        assert!(
            std::fs::read(synthetic.join(f))? == std::fs::read(dir.path().join(f))?,
            "{} differs",
            f.display()
        );
    }
    Ok(())
}

/// `ndt synth --lidar velodyne32 --outputs raw` writes the KITTI-odometry sequence that
/// `ndt loop-closure` reads (a JSON config keeps it small: one short run, 256 azimuths).
#[test]
fn synth_writes_a_kitti_sequence() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let mut cfg = SynthConfig::tiny(5);
    cfg.route.nodes = vec![[7, 4], [7, 5]];
    cfg.sensor.velodyne_azimuths = 256;
    cfg.sensor.velodyne_rate_hz = 1.0;
    let config = dir.path().join("synth.json");
    std::fs::write(&config, serde_json::to_string(&cfg)?)?;
    let out_dir = dir.path().join("synth");
    let out = ndt(&[
        "synth",
        "--config",
        s(&config)?,
        "--seed",
        "5",
        "--runs",
        "1",
        "--lidar",
        "velodyne32",
        "--outputs",
        "raw",
        "--out",
        s(&out_dir)?,
    ])?;
    assert_ok(&out);
    let seq = out_dir.join("kitti/sequences/00");
    let poses = std::fs::read_to_string(seq.join("poses.txt"))?;
    let times = std::fs::read_to_string(seq.join("times.txt"))?;
    let n = poses.lines().count();
    assert!(n >= 5, "{n} scans");
    assert_eq!(times.lines().count(), n);
    assert!(poses.lines().all(|l| l.split_whitespace().count() == 12));
    let scans = std::fs::read_dir(seq.join("velodyne"))?.count();
    assert_eq!(scans, n);
    let opened = ndt_data::kitti_odometry::KittiSequence::open(&seq)?;
    assert_eq!(opened.len(), n);
    assert!(!out_dir.join("benchmark_datasets").exists());
    Ok(())
}

#[test]
fn synth_errors_are_one_line() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let out_dir = dir.path().join("never");
    let out_s = s(&out_dir)?;
    let out = ndt(&["synth", "--preset", "enormous", "--out", out_s])?;
    assert_one_error(&out, &["enormous"]);
    let out = ndt(&[
        "synth",
        "--preset",
        "tiny",
        "--outputs",
        "raw,nope",
        "--out",
        out_s,
    ])?;
    assert_one_error(&out, &["nope"]);
    let missing = dir.path().join("missing.json");
    let out = ndt(&["synth", "--config", s(&missing)?, "--out", out_s])?;
    assert_one_error(&out, &["missing.json"]);
    assert!(!out_dir.exists());
    Ok(())
}

/// Two training steps on the tiny prepared set, with validation: the run directory holds the
/// network config, the run config, a checkpoint, metrics, summary and final weights, which
/// `ndt describe` loads and uses on the prepared cells. A second run into the same directory
/// without `--resume` is refused before anything is touched.
#[test]
fn train_two_steps_writes_weights_that_describe_loads() -> Result<()> {
    let (_, prepared) = fixture()?;
    let dir = tempfile::tempdir()?;
    let config = tiny_run_config_file(dir.path())?;
    let run_dir = dir.path().join("run");
    let args = [
        "train",
        "--data",
        s(prepared)?,
        "--config",
        s(&config)?,
        "--out",
        s(&run_dir)?,
    ];
    let out = ndt(&args)?;
    assert_ok(&out);
    for f in [
        "net.toml",
        "config.toml",
        "metrics.jsonl",
        "summary.json",
        "weights.safetensors",
        "checkpoints/latest.safetensors",
    ] {
        assert!(run_dir.join(f).is_file(), "{f} missing");
    }
    let net: NetConfig = toml::from_str(&std::fs::read_to_string(run_dir.join("net.toml"))?)?;
    assert_eq!(net, tiny_net());
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("summary.json"))?)?;
    let metrics = std::fs::read_to_string(run_dir.join("metrics.jsonl"))?;
    let records: Vec<serde_json::Value> = metrics
        .lines()
        .map(serde_json::from_str)
        .collect::<std::result::Result<_, _>>()?;
    let steps = records.iter().filter(|r| r["kind"] == "step").count();
    assert_eq!(steps, 2, "{metrics}");
    let epoch = records
        .iter()
        .find(|r| r["kind"] == "epoch")
        .ok_or("no epoch record")?;
    assert!(epoch["recall_at_1"].is_f64(), "validation ran: {epoch}");
    let weights = run_dir.join("weights.safetensors");
    let trained = NdtTransformer::load(&weights, &candle_core::Device::Cpu)?;
    assert_eq!(trained.config(), &tiny_net());

    // `ndt describe` with the final weights on two prepared cell files.
    let cells = prepared.join(ndt_data::oxford::CELLS_DIR);
    let mut files: Vec<PathBuf> = Vec::new();
    let mut stack = vec![cells];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d)? {
            let p = e?.path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|x| x == "ndt") {
                files.push(p);
            }
        }
    }
    files.sort();
    assert!(files.len() >= 2, "{summary}");
    let npy = dir.path().join("d.npy");
    let out = ndt(&[
        "describe",
        "--weights",
        s(&weights)?,
        s(&files[0])?,
        s(&files[1])?,
        "--output",
        s(&npy)?,
    ])?;
    assert_ok(&out);
    let d = ndt_index::Descriptors::read_npy(&npy)?;
    assert_eq!((d.rows(), d.dim()), (2, tiny_net().output_dim));
    assert!(d.as_slice().iter().all(|x| x.is_finite()));

    // Again without --resume: refused, the run directory untouched.
    let before = std::fs::read(&weights)?;
    let listing = files_under(&run_dir)?;
    let out = ndt(&args)?;
    assert_one_error(&out, &["latest.safetensors", "--resume"]);
    assert_eq!(std::fs::read(&weights)?, before);
    assert_eq!(files_under(&run_dir)?, listing);

    // The best validation's weights are kept; starting a run in the same directory from them
    // would overwrite its input, so it is refused before anything is touched.
    let best = run_dir.join("best.safetensors");
    assert!(best.is_file());
    assert!(
        summary["best_validation"]["score"]["recall_at_1"].is_f64(),
        "{summary}"
    );
    let out = run_train(prepared, &config, &run_dir, &["--init", s(&best)?])?;
    assert_one_error(&out, &["best.safetensors", "--init"]);
    assert_eq!(files_under(&run_dir)?, listing);
    Ok(())
}

/// Errors before training: one stderr line naming the file, exit 1, no run directory.
#[test]
fn train_errors_are_one_line_and_write_nothing() -> Result<()> {
    let (_, prepared) = fixture()?;
    let dir = tempfile::tempdir()?;
    let good = dir.path().join("run.toml");
    std::fs::write(&good, tiny_run_config())?;
    let run_dir = dir.path().join("run");
    let train = run_train;

    // A missing prepared directory.
    let missing = dir.path().join("no-such-prepared");
    let out = train(&missing, &good, &run_dir, &[])?;
    assert_one_error(&out, &["no-such-prepared", "manifest.json"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        stderr.matches("os error").count(),
        1,
        "cause once: {stderr}"
    );

    // Bad keys and values in the config: the file, line and key.
    for (name, text, needles) in [
        (
            "key.toml",
            "epochs = 1\nepohcs = 2\n",
            &["key.toml:2:1:", "epohcs"][..],
        ),
        (
            "value.toml",
            "[optimizer]\nlr = \"fast\"\n",
            &["value.toml:2:6:", "invalid type"],
        ),
        (
            "net.toml",
            "[net]\nn_celsl = 64\n",
            &["net.toml:2:1:", "n_celsl"],
        ),
        (
            "range.toml",
            "[optimizer]\nlr = -1.0\n",
            &["range.toml", "optimizer.lr must be > 0"],
        ),
    ] {
        let config = dir.path().join(name);
        std::fs::write(&config, text)?;
        let out = train(prepared, &config, &run_dir, &[])?;
        assert_one_error(&out, needles);
    }
    let out = train(prepared, &dir.path().join("absent.toml"), &run_dir, &[])?;
    assert_one_error(&out, &["absent.toml"]);

    // --init weights of another network config.
    let other = dir.path().join("other.safetensors");
    NdtTransformer::new(
        NetConfig {
            d_model: 16,
            feed_forward: 32,
            ..tiny_net()
        },
        &candle_core::Device::Cpu,
    )?
    .save(&other)?;
    let out = train(prepared, &good, &run_dir, &["--init", s(&other)?])?;
    assert_one_error(
        &out,
        &[
            "--init",
            "other.safetensors",
            "do not match the network config",
        ],
    );

    // A network of another cell count than the prepared cells.
    let cells = dir.path().join("cells.toml");
    std::fs::write(
        &cells,
        tiny_run_config().replace("n_cells = 64", "n_cells = 32"),
    )?;
    let out = train(prepared, &cells, &run_dir, &[])?;
    assert_one_error(&out, &["64 cells per submap", "expects 32"]);

    // --resume without a checkpoint.
    let out = train(prepared, &good, &run_dir, &["--resume"])?;
    assert_one_error(&out, &["nothing to resume"]);

    // An --out that cannot be a directory (inside a regular file), and no --out at all.
    let file = dir.path().join("a-file");
    std::fs::write(&file, "x")?;
    let out = train(prepared, &good, &file.join("run"), &[])?;
    assert_one_error(&out, &["a-file"]);
    let out = train(prepared, &good, &file, &[])?;
    assert_one_error(&out, &["a-file", "not a directory"]);
    let out = ndt(&["train", "--data", s(prepared)?, "--config", s(&good)?])?;
    assert_one_error(&out, &["--out"]);

    assert!(!run_dir.exists(), "a failed run left {}", run_dir.display());
    assert_eq!(std::fs::read(&file)?, b"x");
    Ok(())
}

/// [`tiny_run_config`] written to `dir/run.toml`.
fn tiny_run_config_file(dir: &Path) -> Result<PathBuf> {
    let config = dir.join("run.toml");
    std::fs::write(&config, tiny_run_config())?;
    Ok(config)
}

/// `ndt train --data DATA --config CONFIG --out OUT EXTRA...`.
fn run_train(data: &Path, config: &Path, out: &Path, extra: &[&str]) -> Result<Output> {
    let mut args = vec![
        "train",
        "--data",
        s(data)?,
        "--config",
        s(config)?,
        "--out",
        s(out)?,
    ];
    args.extend_from_slice(extra);
    ndt(&args)
}

/// Step records of a run directory's metrics, through the library's reader.
fn step_records(run_dir: &Path) -> Result<Vec<ndt_net::train::StepRecord>> {
    Ok(
        ndt_net::train::read_metrics(&run_dir.join("metrics.jsonl"))?
            .into_iter()
            .filter_map(|r| match r {
                ndt_net::train::Record::Step(s) => Some(s),
                ndt_net::train::Record::Epoch(_) => None,
            })
            .collect(),
    )
}

/// Whole lines of the metrics file that parse (a torn last line does not).
fn metrics_steps_so_far(path: &Path) -> usize {
    std::fs::read_to_string(path)
        .map(|t| {
            t.lines()
                .filter(|l| l.contains("\"kind\":\"step\""))
                .count()
        })
        .unwrap_or(0)
}

/// `ndt train` SIGKILLed between checkpoints (twice, at seeded step counts that are not
/// checkpoint steps) and once with a half-written last metrics line (what a kill during the
/// append leaves), each time resumed with `--resume`: the final weights are byte for byte those
/// of an uninterrupted run, the step losses are the same, every step is recorded once, and no
/// temporary file remains.
#[cfg(unix)]
#[test]
fn train_killed_between_checkpoints_and_resumed_ends_identical() -> Result<()> {
    use std::process::{Command, Stdio};

    let (_, prepared) = fixture()?;
    let dir = tempfile::tempdir()?;
    let config = dir.path().join("run.toml");
    // 2 epochs of 5 steps, a checkpoint every 3 steps (and at each epoch end): global steps 3,
    // 5, 6, 9 and 10; validation only after the last epoch.
    let text = tiny_run_config()
        .replace(
            "epochs = 1\nmax_steps_per_epoch = 2\n",
            "epochs = 2\nmax_steps_per_epoch = 5\n",
        )
        .replace(
            "[validation]\n",
            "[checkpoint]\nevery_steps = 3\n\n[validation]\nevery_epochs = 0\n",
        );
    assert!(text.contains("every_steps = 3") && text.contains("epochs = 2"));
    std::fs::write(&config, &text)?;
    let args = |out: &Path, resume: bool| -> Result<Vec<String>> {
        let mut a: Vec<String> = ["train", "--data", s(prepared)?, "--config", s(&config)?]
            .iter()
            .map(|x| x.to_string())
            .collect();
        a.extend(["--out".to_string(), s(out)?.to_string()]);
        if resume {
            a.push("--resume".into());
        }
        Ok(a)
    };
    let run = |out: &Path, resume: bool| -> Result<Output> {
        let a = args(out, resume)?;
        ndt(&a.iter().map(String::as_str).collect::<Vec<_>>())
    };

    let clean = dir.path().join("clean");
    assert_ok(&run(&clean, false)?);
    let clean_steps = step_records(&clean)?;
    assert_eq!(clean_steps.len(), 10);

    // Kill when the metrics show `target` steps: 4 and 8 are past the checkpoints at 3 and 6.
    let killed = dir.path().join("killed");
    let metrics = killed.join("metrics.jsonl");
    let mut dropped_records = 0;
    for (target, resume) in [(4, false), (8, true)] {
        let mut child = Command::new(env!("CARGO_BIN_EXE_ndt"))
            .args(args(&killed, resume)?)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()?;
        let start = std::time::Instant::now();
        while metrics_steps_so_far(&metrics) < target {
            if child.try_wait()?.is_some() {
                return Err(format!("the run ended before step {target}").into());
            }
            if start.elapsed() > std::time::Duration::from_secs(300) {
                child.kill()?;
                return Err(format!("no step {target} within 300 s").into());
            }
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        child.kill()?; // SIGKILL on Unix
        child.wait()?;
        let state = ndt_net::train::read_state(&killed.join("checkpoints/latest.safetensors"))?;
        let seen = step_records(&killed)?.len();
        eprintln!(
            "killed at {seen} recorded steps, checkpoint at global step {}",
            state.global_step
        );
        dropped_records += seen.saturating_sub(state.global_step);
    }
    // The resumed runs must have dropped step records past the checkpoint (the case the
    // in-process resume test never reaches).
    assert!(
        dropped_records > 0,
        "every kill landed on a checkpoint: the test did not kill between checkpoints"
    );
    // A kill during a metrics append leaves a torn last line.
    let mut torn = std::fs::read(&metrics)?;
    torn.extend_from_slice(b"{\"kind\":\"step\",\"epoch\":1,\"step\":3,\"glob");
    std::fs::write(&metrics, &torn)?;
    assert_ok(&run(&killed, true)?);

    assert_eq!(
        std::fs::read(killed.join("weights.safetensors"))?,
        std::fs::read(clean.join("weights.safetensors"))?,
        "the resumed run's weights differ from the uninterrupted run's"
    );
    let resumed_steps = step_records(&killed)?;
    let key = |v: &[ndt_net::train::StepRecord]| -> Vec<(usize, u64)> {
        v.iter()
            .map(|s| (s.global_step, s.loss.to_bits()))
            .collect()
    };
    assert_eq!(key(&resumed_steps), key(&clean_steps), "step records");
    assert_eq!(
        files_under(&killed)?,
        files_under(&clean)?,
        "files (no temporaries)"
    );
    Ok(())
}

/// Every training recipe committed under `data/models/` parses and validates as `ndt train`
/// reads it (`[net]` table included).
#[test]
fn committed_training_recipes_parse() -> Result<()> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../data/models");
    let mut seen = Vec::new();
    for entry in std::fs::read_dir(&dir)? {
        let path = entry?.path();
        if path.extension().is_some_and(|e| e == "toml") {
            let text = std::fs::read_to_string(&path)?;
            let (config, net) = ndt_app::run_train::parse_run_config(&text, &path)
                .map_err(|e| format!("{}: {e:#}", path.display()))?;
            assert!(config.epochs > 0 && net.n_cells > 0, "{}", path.display());
            seen.push(path.file_name().map(|n| n.to_string_lossy().into_owned()));
        }
    }
    seen.sort();
    assert!(
        seen.contains(&Some("small_synth.toml".into()))
            && seen.contains(&Some("small_smoothap.toml".into())),
        "{seen:?}"
    );
    Ok(())
}

/// `ndt train` with two `--data`: both training sets as one (the second prepared from one run
/// only), validated on the first; the same benchmark twice is refused before anything is
/// written.
#[cfg(unix)]
#[test]
fn train_on_two_prepared_benchmarks() -> Result<()> {
    let (synthetic, prepared) = fixture()?;
    let dir = tempfile::tempdir()?;
    let second = dir.path().join("second");
    prepare_tiny(synthetic, &second, RunSelection::Indices(vec![0]))?;
    let n_first = ndt_data::oxford::Prepared::open(prepared)?
        .training_set()?
        .len();
    let n_second = ndt_data::oxford::Prepared::open(&second)?
        .training_set()?
        .len();
    assert!(
        n_second > 0 && n_second < n_first,
        "{n_second} vs {n_first}"
    );

    let config = tiny_run_config_file(dir.path())?;
    let run_dir = dir.path().join("run");
    let out = ndt(&[
        "train",
        "--data",
        s(prepared)?,
        "--data",
        s(&second)?,
        "--config",
        s(&config)?,
        "--out",
        s(&run_dir)?,
    ])?;
    assert_ok(&out);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains(&format!(
            "training set: {} clouds from 2 prepared benchmark(s)",
            n_first + n_second
        )),
        "{stderr}"
    );
    assert!(run_dir.join("weights.safetensors").is_file());

    let again = dir.path().join("again");
    let twice = dir.path().join("twice");
    std::fs::create_dir(&twice)?;
    std::os::unix::fs::symlink(prepared, twice.join("same"))?;
    let out = ndt(&[
        "train",
        "--data",
        s(prepared)?,
        "--data",
        s(&twice.join("same"))?,
        "--config",
        s(&config)?,
        "--out",
        s(&again)?,
    ])?;
    assert_one_error(&out, &["are the same prepared benchmark"]);
    assert!(!again.exists());
    Ok(())
}

/// `--validate` scores the model on another prepared benchmark's evaluation sets, not the first
/// `--data`'s: the validation benchmark here has a true-neighbour radius of 100 km, so every
/// database place is a true neighbour and Recall@1 is 100 % for any model, while validating on
/// the trained-on benchmark (25 m) gives less. Contradicting or missing `--validate` is one
/// error line and writes nothing.
#[test]
fn train_validates_on_the_validate_benchmark() -> Result<()> {
    let (synthetic, prepared) = fixture()?;
    let dir = tempfile::tempdir()?;
    let wide = dir.path().join("wide");
    let mut options = PrepareOptions::new(synthetic.join("benchmark_datasets"), &wide);
    options.cells = CellsMode::Benchmark;
    options.sampler = Some(SamplerConfig {
        n_cells: tiny_net().n_cells,
        ..SamplerConfig::pointnetvlad()
    });
    options.eval = EvalOptions {
        runs: RunSelection::All,
        true_neighbour_radius_m: 100_000.0,
    };
    ndt_data::oxford::prepare(&options)?;

    let config = tiny_run_config_file(dir.path())?;
    let last_recall = |run_dir: &Path| -> Result<f64> {
        let summary: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(run_dir.join("summary.json"))?)?;
        summary["last_validation"]["recall_at_1"]
            .as_f64()
            .ok_or_else(|| format!("no validation in {summary}").into())
    };

    let train = |extra: &[&str], out_dir: &Path| run_train(prepared, &config, out_dir, extra);
    let run_own = dir.path().join("own");
    assert_ok(&train(&[], &run_own)?);
    let own = last_recall(&run_own)?;

    let run_wide = dir.path().join("wide_run");
    let out = train(&["--validate", s(&wide)?], &run_wide)?;
    assert_ok(&out);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains(&format!("of the evaluation sets of {}", wide.display())),
        "{stderr}"
    );
    let validated = last_recall(&run_wide)?;
    assert_eq!(validated, 100.0, "every place is a true neighbour");
    assert!(own < 100.0, "the 25 m sets give less: {own}");
    // Training is the same either way: the same final weights.
    assert_eq!(
        std::fs::read(run_own.join("weights.safetensors"))?,
        std::fs::read(run_wide.join("weights.safetensors"))?
    );

    let refused = dir.path().join("refused");
    let out = train(&["--validate", s(&wide)?, "--no-validation"], &refused)?;
    assert_one_error(&out, &["--validate and --no-validation"]);
    let missing = dir.path().join("missing");
    let out = train(&["--validate", s(&missing)?], &refused)?;
    assert_one_error(&out, &["--validate", "missing"]);
    assert!(!refused.exists());
    Ok(())
}

/// `--ablation` trains a Table II variant of the config's network: `P` sees means only (3
/// input channels) with the T-Net, `noT` the full cell without it; the run's network config and
/// weights are the variant's, and an unknown name is refused before anything is written.
#[test]
fn train_ablation_trains_the_table_ii_variant() -> Result<()> {
    let (_, prepared) = fixture()?;
    let dir = tempfile::tempdir()?;
    let config = tiny_run_config_file(dir.path())?;
    for (stem, input, tnet) in [
        ("P", ndt_net::InputMode::MeansOnly, true),
        ("noT", ndt_net::InputMode::Full, false),
    ] {
        let run_dir = dir.path().join(stem);
        let out = run_train(
            prepared,
            &config,
            &run_dir,
            &["--ablation", stem, "--no-validation"],
        )?;
        assert_ok(&out);
        let expected = NetConfig {
            input,
            tnet,
            ..tiny_net()
        };
        let net: NetConfig = toml::from_str(&std::fs::read_to_string(run_dir.join("net.toml"))?)?;
        assert_eq!(net, expected, "{stem}");
        let trained = NdtTransformer::load(
            run_dir.join("weights.safetensors"),
            &candle_core::Device::Cpu,
        )?;
        assert_eq!(trained.config(), &expected, "{stem}");
    }
    let bad = dir.path().join("bad");
    let out = run_train(prepared, &config, &bad, &["--ablation", "noP"])?;
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("give full, P, C or noT"), "{stderr}");
    assert!(!bad.exists());
    Ok(())
}
