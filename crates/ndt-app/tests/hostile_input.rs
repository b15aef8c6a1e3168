//! `ndt` on careless input (#15): errors that say where and print their cause once, places CSVs
//! read with the `csv` crate, pickles of every protocol in `ndt recall`.

mod common;

use std::path::{Path, PathBuf};

use common::{Result, assert_ok, assert_one_error, ndt};
use ndt_core::NdtCell;
use ndt_data::cell_io::write_official_cells;
use ndt_index::Descriptors;
use ndt_net::NdtTransformer;

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 test path")
}

/// `n x 4` descriptors, row `i` all `i`.
fn descriptors(path: &Path, n: usize) -> Result<()> {
    let data: Vec<f32> = (0..n).flat_map(|i| [i as f32; 4]).collect();
    Descriptors::from_vec(data, 4, "test")?.write_npy(path)?;
    Ok(())
}

#[test]
fn places_csv_takes_a_bom_and_quotes_and_refuses_huge_timestamps_and_repeated_columns() -> Result<()>
{
    let dir = tempfile::tempdir()?;
    let npy = dir.path().join("d.npy");
    descriptors(&npy, 2)?;
    let write = |name: &str, text: &[u8]| -> Result<PathBuf> {
        let p = dir.path().join(name);
        std::fs::write(&p, text)?;
        Ok(p)
    };
    let good = write(
        "good.csv",
        b"\xEF\xBB\xBFfile,run,timestamp,northing,easting\n\"scan, 0.pcd\",day1,1,10.5,20.5\n\
          \"scan \"\"1\"\".pcd\",day1,2,11.5,21.5\n",
    )?;
    let db = dir.path().join("db");
    assert_ok(&common::index_build(&npy, &good, &db, false)?);
    let loaded = ndt_index::DescriptorDb::load(&db)?;
    assert_eq!(loaded.places()[0].file, "scan, 0.pcd");
    assert_eq!(loaded.places()[1].file, "scan \"1\".pcd");

    let huge = write(
        "huge.csv",
        b"timestamp,northing,easting\n1e30,10.5,20.5\n2,11.5,21.5\n",
    )?;
    let out = common::index_build(&npy, &huge, &dir.path().join("db2"), false)?;
    assert_one_error(&out, &["huge.csv:2:", "timestamp \"1e30\" is out of range"]);
    let dup = write("dup.csv", b"northing,easting,northing\n1,2,3\n4,5,6\n")?;
    let out = common::index_build(&npy, &dup, &dir.path().join("db3"), false)?;
    assert_one_error(&out, &["dup.csv:1:", "`northing` appears twice"]);
    assert!(!dir.path().join("db2").exists() && !dir.path().join("db3").exists());
    Ok(())
}

/// The protocol fixtures of ndt-data (`make_protocol_pickles.py`).
fn protocol_pickle(name: &str, proto: u8) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../ndt-data/tests/data/pickle/protocols")
        .join(format!("{name}_p{proto}.pickle"))
}

#[test]
fn recall_reads_official_pickles_of_protocol_0_and_1() -> Result<()> {
    let dir = tempfile::tempdir()?;
    // The fixture sets: databases of 2 and 2 places, queries of 2 and 1.
    for (name, n) in [
        ("database_descriptors_0", 2),
        ("database_descriptors_1", 2),
        ("query_descriptors_0", 2),
        ("query_descriptors_1", 1),
    ] {
        descriptors(&dir.path().join(format!("{name}.npy")), n)?;
    }
    for proto in [0, 1] {
        let out = ndt(&[
            "recall",
            "--database-sets",
            s(&protocol_pickle("evaluation_database", proto)),
            "--query-sets",
            s(&protocol_pickle("evaluation_query", proto)),
            "--descriptors",
            s(dir.path()),
        ])?;
        assert_ok(&out);
    }
    Ok(())
}

/// Sets every value of every F32 tensor of safetensors file `bytes` to NaN.
fn poison_tensors(bytes: &mut [u8]) -> Result<()> {
    let n = u64::from_le_bytes(bytes[..8].try_into()?) as usize;
    let header: serde_json::Map<String, serde_json::Value> =
        serde_json::from_slice(&bytes[8..8 + n])?;
    for (name, t) in &header {
        if name == "__metadata__" || t["dtype"] != "F32" {
            continue;
        }
        let (a, b) = (
            t["data_offsets"][0].as_u64().ok_or("offset")? as usize,
            t["data_offsets"][1].as_u64().ok_or("offset")? as usize,
        );
        for chunk in bytes[8 + n + a..8 + n + b].chunks_exact_mut(4) {
            chunk.copy_from_slice(&f32::NAN.to_le_bytes());
        }
    }
    Ok(())
}

fn cells(n: usize) -> Vec<NdtCell> {
    (0..n)
        .map(|i| {
            let x = i as f64;
            NdtCell::from_row12(
                &[
                    x,
                    0.5 * x,
                    0.1,
                    0.02,
                    0.0,
                    0.0,
                    0.0,
                    0.03,
                    0.0,
                    0.0,
                    0.0,
                    0.01,
                ],
                5,
            )
        })
        .collect()
}

#[test]
fn a_nan_descriptor_names_the_cell_file_and_the_weights() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let cfg = common::tiny_net(16, 8, 7);
    let weights = dir.path().join("nan.safetensors");
    NdtTransformer::new(cfg, &candle_core::Device::Cpu)?.save(&weights)?;
    let mut bytes = std::fs::read(&weights)?;
    poison_tensors(&mut bytes)?;
    std::fs::write(&weights, &bytes)?;
    let cells_dir = dir.path().join("cells");
    std::fs::create_dir(&cells_dir)?;
    for k in 0..2 {
        write_official_cells(&cells_dir.join(format!("cloud_{k}_ndt.bin")), &cells(16))?;
    }
    let out = ndt(&[
        "describe",
        "--weights",
        s(&weights),
        s(&cells_dir),
        "-o",
        s(&dir.path().join("d.npy")),
    ])?;
    assert_one_error(
        &out,
        &[
            "cloud_0_ndt.bin",
            "nan.safetensors",
            "non-finite descriptor",
        ],
    );
    Ok(())
}

/// `ndt locate` with broken weights names the cloud and the weights (before: "query: row 0,
/// column 0 is NaN").
#[test]
fn a_nan_descriptor_in_locate_names_the_cloud_and_the_weights() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let weights = dir.path().join("nan.safetensors");
    NdtTransformer::new(common::tiny_net(16, 8, 7), &candle_core::Device::Cpu)?.save(&weights)?;
    let mut bytes = std::fs::read(&weights)?;
    poison_tensors(&mut bytes)?;
    std::fs::write(&weights, &bytes)?;
    let npy = dir.path().join("db.npy");
    Descriptors::from_vec(vec![0.5; 2 * 8], 8, "test")?.write_npy(&npy)?;
    let places = dir.path().join("places.csv");
    std::fs::write(&places, "northing,easting\n0,0\n1,0\n")?;
    let db = dir.path().join("db");
    assert_ok(&common::index_build(&npy, &places, &db, false)?);
    let cloud = dir.path().join("cloud.bin");
    ndt_data::cloud_io::write_pointnetvlad_bin(&cloud, &common::scene(2000, 1)?)?;
    let out = ndt(&[
        "locate",
        "--weights",
        s(&weights),
        "--index",
        s(&db),
        s(&cloud),
    ])?;
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    let line = stderr
        .lines()
        .find(|l| l.contains("cloud.bin"))
        .ok_or("no error line names the cloud")?;
    for needle in ["nan.safetensors", "non-finite descriptor"] {
        assert!(line.contains(needle), "{needle:?} not in {line:?}");
    }
    Ok(())
}

#[test]
fn a_cloud_error_in_a_directory_run_prints_its_cause_once() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let clouds = dir.path().join("clouds");
    std::fs::create_dir(&clouds)?;
    let mut bytes = Vec::new();
    for k in 0..100 {
        let x = if k == 3 { f64::NAN } else { k as f64 * 0.01 };
        for v in [x, 0.5, 0.25] {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
    }
    // Two bad clouds: a directory run reports each on its own line, then fails.
    std::fs::write(clouds.join("a.bin"), &bytes)?;
    std::fs::write(clouds.join("b.bin"), &bytes)?;
    let out = ndt(&[
        "cells",
        s(&clouds),
        "-o",
        s(&dir.path().join("out")),
        "--cells",
        "8",
    ])?;
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    let line = stderr
        .lines()
        .find(|l| l.contains("a.bin"))
        .ok_or_else(|| format!("no line names a.bin: {stderr}"))?;
    let cause = line.rsplit(": ").next().unwrap_or_default();
    assert_eq!(
        line.matches(cause).count(),
        1,
        "cause printed twice: {line}"
    );
    Ok(())
}
