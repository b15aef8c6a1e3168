//! `cargo xtask eval` end to end on a tiny prepared benchmark made by the test: two runs of six
//! places, own-format cell files, random tiny networks saved as safetensors.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use ndt_core::NdtCell;
use ndt_data::cell_io::{CellFile, write_cell_file};
use ndt_eval::{RecallResults, RunDescriptors, evaluate};
use ndt_net::{NdtTransformer, NetConfig};
use ndt_places::{EvalQuery, EvalSets, Place};

type Result<T> = std::result::Result<T, Box<dyn std::error::Error>>;

const N_CELLS: usize = 16;
const PLACES: usize = 6;
const RUNS: usize = 2;

fn tiny(tnet: bool) -> NetConfig {
    NetConfig {
        tnet,
        ..ndt_testkit::nets::tiny_net(N_CELLS, 8, NetConfig::paper().seed)
    }
}

/// A manifest of a prepared benchmark whose cells live in `<dir>/cells` (own format).
const MANIFEST: &str = r#"{"format": "ndt-data/oxford-prepared", "version": 1,
 "crate_version": "0.1.0",
 "inputs": {"benchmark_root": "/nonexistent", "raw_root": null, "training_runs": ["r0", "r1"],
            "eval_runs": ["r0", "r1"]},
 "settings": {"cells": "benchmark", "naming": "benchmark",
   "training": {"positive_radius_m": 10.0, "negative_radius_m": 50.0, "runs": "all"},
   "eval": {"true_neighbour_radius_m": 25.0, "runs": "all"},
   "sampler": null, "dense": null, "bad_input": "error", "cell_count": "error",
   "expected_cells": 16},
 "cells": {"kind": "prepared", "dir": "cells"},
 "counts": {"training_submaps": 0, "test_submaps": 12, "queries": 12, "queries_per_run": {},
   "database_per_run": {}, "dense_submaps": 0, "cells_written": 12, "cells_reused": 0,
   "cells_official": 0, "cells_wrong_count": [], "skipped": 0},
 "skipped": []}"#;

/// The tests' LCG ([`ndt_testkit::Lcg`]) as a closure, uniform in [0, 1).
fn lcg(seed: u64) -> impl FnMut() -> f64 {
    let mut r = ndt_testkit::Lcg::new(seed);
    move || r.unit_f64()
}

/// The cells of place `i` seen in run `run`: the place's own cells plus a little run noise.
fn cells(i: usize, run: usize) -> Vec<NdtCell> {
    let mut base = lcg(1000 + i as u64);
    let mut noise = lcg(7 + (run * 100 + i) as u64);
    (0..N_CELLS)
        .map(|_| {
            let mut row = [0.0f64; 12];
            for v in row.iter_mut().take(3) {
                *v = base() * 10.0 + (noise() - 0.5) * 0.01;
            }
            let (a, b, c) = (
                0.01 + base() * 0.1,
                0.01 + base() * 0.1,
                0.001 + base() * 0.01,
            );
            row[3] = a;
            row[7] = b;
            row[11] = c;
            NdtCell::from_row12(&row, 10)
        })
        .collect()
}

/// Writes the prepared directory and returns it.
fn prepared(root: &Path) -> Result<PathBuf> {
    let dir = root.join("prepared");
    std::fs::create_dir_all(&dir)?;
    let mut sets = EvalSets {
        run_names: (0..RUNS).map(|r| format!("r{r}")).collect(),
        ..EvalSets::default()
    };
    for run in 0..RUNS {
        let place = |i: usize| {
            Place::new(
                format!("oxford/r{run}/pointcloud_20m/{i}.bin"),
                ndt_places::Position::new(100.0 * i as f64, 0.0),
            )
        };
        for i in 0..PLACES {
            let path = dir.join(format!("cells/oxford/r{run}/pointcloud_20m/{i}.ndt"));
            std::fs::create_dir_all(path.parent().expect("parent"))?;
            write_cell_file(&path, &CellFile::from_cells(cells(i, run)))?;
        }
        sets.databases.push((0..PLACES).map(place).collect());
        sets.queries.push(
            (0..PLACES)
                .map(|i| EvalQuery {
                    place: place(i),
                    true_neighbours: (0..RUNS)
                        .filter(|&m| m != run)
                        .map(|m| (m, vec![i]))
                        .collect::<BTreeMap<_, _>>(),
                })
                .collect(),
        );
    }
    sets.write_json(&dir.join("evaluation.json"))?;
    std::fs::write(dir.join("manifest.json"), MANIFEST)?;
    Ok(dir)
}

fn xtask(args: &[&Path]) -> Result<Output> {
    Ok(Command::new(env!("CARGO_BIN_EXE_xtask"))
        .arg("eval")
        .args(args)
        .output()?)
}

#[test]
fn eval_writes_tables_results_and_rescorable_descriptors() -> Result<()> {
    let root = tempfile::tempdir()?;
    let data = prepared(root.path())?;
    let weights = root.path().join("w.safetensors");
    NdtTransformer::new(tiny(true), &candle_core::Device::Cpu)?.save(&weights)?;
    let ablations = root.path().join("ablations");
    std::fs::create_dir(&ablations)?;
    NdtTransformer::new(tiny(true), &candle_core::Device::Cpu)?
        .save(ablations.join("full.safetensors"))?;
    NdtTransformer::new(tiny(false), &candle_core::Device::Cpu)?
        .save(ablations.join("noT.safetensors"))?;
    let out = root.path().join("out");
    let run = xtask(&[
        Path::new("--data"),
        &data,
        Path::new("--weights"),
        &weights,
        Path::new("--ablations"),
        &ablations,
        Path::new("--out"),
        &out,
        Path::new("--batch"),
        Path::new("4"),
    ])?;
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let stdout = String::from_utf8(run.stdout)?;
    assert!(
        stdout.contains("| NDT-Transformer (paper) | 93.80 | 97.65 |"),
        "{stdout}"
    );

    let results = RecallResults::read_json(&out.join("results.json"))?;
    assert_eq!(results.pairs.len(), RUNS * (RUNS - 1));
    // The descriptor files re-score to the same results (what `ndt recall` does).
    let sets = EvalSets::read_json(&data.join("evaluation.json"))?;
    let descriptors = RunDescriptors::load_dir(&out.join("descriptors"), &sets)?;
    assert_eq!(evaluate(&sets, &descriptors)?, results);
    // Row 0 of run 1's database is the network's descriptor of those cells.
    let net = NdtTransformer::load(&weights, &candle_core::Device::Cpu)?;
    let expected = net.describe(&ndt_net::CellBatch::one(&cells(0, 1)))?;
    for (a, b) in descriptors.database[1].row(0).iter().zip(&expected) {
        assert!((a - b).abs() <= 1e-5, "{a} vs {b}");
    }
    // Every query is a database place of its run: each of the 12 clouds is described once and
    // a query's row is its place's row; the last query of run 1 is the network's descriptor of
    // its cells (the expansion maps slots to the right clouds).
    assert!(stdout.contains("12 clouds"), "{stdout}");
    for run in 0..RUNS {
        for i in 0..PLACES {
            assert_eq!(
                descriptors.queries[run].row(i),
                descriptors.database[run].row(i),
                "run {run} query {i}"
            );
        }
    }
    let expected = net.describe(&ndt_net::CellBatch::one(&cells(PLACES - 1, 1)))?;
    for (a, b) in descriptors.queries[1].row(PLACES - 1).iter().zip(&expected) {
        assert!((a - b).abs() <= 1e-5, "{a} vs {b}");
    }
    for f in [
        "table_i.md",
        "recall_curve.png",
        "retrieval_map_0_1.png",
        "table_ii.md",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let table_ii = std::fs::read_to_string(out.join("table_ii.md"))?;
    assert!(
        table_ii.contains("| -P | - | - | 75.93 | 87.89 |"),
        "{table_ii}"
    );
    let full = RecallResults::read_json(&out.join("ablation_full.json"))?;
    assert!(table_ii.contains(&format!("| full | {:.2} |", full.average_recall_at_1())));
    assert!(out.join("ablation_noT.json").is_file());
    Ok(())
}

#[test]
fn eval_errors_name_the_problem() -> Result<()> {
    let root = tempfile::tempdir()?;
    let data = prepared(root.path())?;
    let weights = root.path().join("w.safetensors");
    // A network for 20 cells against 16-cell files.
    let cfg = NetConfig {
        n_cells: 20,
        ..tiny(true)
    };
    NdtTransformer::new(cfg, &candle_core::Device::Cpu)?.save(&weights)?;
    let out = root.path().join("out");
    let run = xtask(&[
        Path::new("--data"),
        &data,
        Path::new("--weights"),
        &weights,
        Path::new("--out"),
        &out,
    ])?;
    assert!(!run.status.success());
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(
        stderr.contains("16 cells, the network expects 20"),
        "{stderr}"
    );
    assert!(!out.join("results.json").exists());
    let run = xtask(&[
        Path::new("--data"),
        &root.path().join("none"),
        Path::new("--weights"),
        &weights,
    ])?;
    assert!(!run.status.success());
    assert!(String::from_utf8_lossy(&run.stderr).contains("none"));
    Ok(())
}
