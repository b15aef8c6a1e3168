//! `ndt describe`, `ndt index` and `ndt locate` end to end: the binary on a tiny random
//! network (saved by the test), tiny cell files, clouds and databases.

mod common;

use std::path::{Path, PathBuf};
use std::process::Output;

use common::{Result, assert_ok, assert_one_error, lcg, ndt};

use ndt_core::NdtCell;
use ndt_data::cell_io::{CellFile, write_cell_file, write_official_cells};
use ndt_data::cloud_io::write_pointnetvlad_bin;
use ndt_index::{DescriptorDb, Descriptors};
use ndt_net::{NdtTransformer, NetConfig};

const N_CELLS: usize = 16;
const DIM: usize = 8;

fn tiny_config() -> NetConfig {
    common::tiny_net(N_CELLS, DIM, 7)
}

/// Saves random tiny weights in `dir` and returns the path and the network.
fn tiny_weights(dir: &Path) -> Result<(PathBuf, NdtTransformer)> {
    let net = NdtTransformer::new(tiny_config(), &candle_core::Device::Cpu)?;
    let path = dir.join("tiny.safetensors");
    net.save(&path)?;
    Ok((path, net))
}

/// `n` random cells with symmetric positive covariances.
fn random_cells(n: usize, seed: u64) -> Vec<NdtCell> {
    let mut r = lcg(seed);
    (0..n)
        .map(|_| {
            let (a, b, c) = (0.01 + r() * 0.1, 0.01 + r() * 0.1, 0.001 + r() * 0.01);
            let o = r() * 0.005;
            let row = [
                r() * 10.0,
                r() * 10.0,
                r() * 3.0,
                a,
                o,
                0.0,
                o,
                b,
                0.0,
                0.0,
                0.0,
                c,
            ];
            NdtCell::from_row12(&row, 10)
        })
        .collect()
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 temp path")
}

/// Writes three cell files (two official, one own format) and returns their paths.
fn cell_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut paths = Vec::new();
    for i in 0..3u64 {
        let cells = random_cells(N_CELLS, 100 + i);
        let path = if i == 1 {
            let p = dir.join(format!("c{i}.ndt"));
            write_cell_file(&p, &CellFile::from_cells(cells))?;
            p
        } else {
            let p = dir.join(format!("c{i}_ndt.bin"));
            write_official_cells(&p, &cells)?;
            p
        };
        paths.push(path);
    }
    Ok(paths)
}

fn rows_of(cells: &[NdtCell]) -> ndt_net::CellBatch {
    ndt_net::CellBatch::one(cells)
}

#[test]
fn describe_matches_the_network_row_by_row() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let (weights, net) = tiny_weights(dir.path())?;
    let files = cell_files(dir.path())?;
    let out_path = dir.path().join("d.npy");
    let mut args = vec!["describe", "--weights", s(&weights), "--batch", "2"];
    args.extend(files.iter().map(|p| s(p)));
    args.extend(["--output", s(&out_path)]);
    assert_ok(&ndt(&args)?);
    let d = Descriptors::read_npy(&out_path)?;
    assert_eq!((d.rows(), d.dim()), (3, DIM));
    for (i, f) in files.iter().enumerate() {
        let cells = random_cells(N_CELLS, 100 + i as u64);
        let expected = net.describe(&rows_of(&cells))?;
        for (a, b) in d.row(i).iter().zip(&expected) {
            assert!((a - b).abs() <= 1e-5, "{}: {a} vs {b}", f.display());
        }
    }
    // A directory gives the same rows, in name order (c0_ndt.bin, c1.ndt, c2_ndt.bin).
    let out2 = dir.path().join("d2.npy");
    let cells_dir = dir.path().join("cells");
    std::fs::create_dir(&cells_dir)?;
    for f in &files {
        std::fs::copy(f, cells_dir.join(f.file_name().expect("name")))?;
    }
    assert_ok(&ndt(&[
        "describe",
        "--weights",
        s(&weights),
        s(&cells_dir),
        "-o",
        s(&out2),
    ])?);
    let d2 = Descriptors::read_npy(&out2)?;
    for (a, b) in d.as_slice().iter().zip(d2.as_slice()) {
        assert!((a - b).abs() <= 1e-5);
    }
    Ok(())
}

#[test]
fn describe_errors_are_one_line_and_write_nothing() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let (weights, _) = tiny_weights(dir.path())?;
    let files = cell_files(dir.path())?;
    let out = dir.path().join("d.npy");
    // A cell count the network was not made for.
    let wrong = dir.path().join("wrong_ndt.bin");
    write_official_cells(&wrong, &random_cells(N_CELLS + 4, 1))?;
    let r = ndt(&[
        "describe",
        "--weights",
        s(&weights),
        s(&files[0]),
        s(&wrong),
        "-o",
        s(&out),
    ])?;
    assert_one_error(&r, &["wrong_ndt.bin", "20 cells", "expects 16"]);
    // A missing cell file.
    let r = ndt(&[
        "describe",
        "--weights",
        s(&weights),
        "nope_ndt.bin",
        "-o",
        s(&out),
    ])?;
    assert_one_error(&r, &["nope_ndt.bin", "no such file"]);
    // A truncated cell file.
    let bad = dir.path().join("bad_ndt.bin");
    std::fs::write(&bad, [0u8; 100])?;
    let r = ndt(&["describe", "--weights", s(&weights), s(&bad), "-o", s(&out)])?;
    assert_one_error(&r, &["bad_ndt.bin"]);
    // Missing, malformed and mismatched weights.
    let r = ndt(&[
        "describe",
        "--weights",
        "nope.safetensors",
        s(&files[0]),
        "-o",
        s(&out),
    ])?;
    assert_one_error(&r, &["nope.safetensors"]);
    let junk = dir.path().join("junk.safetensors");
    std::fs::write(&junk, b"not weights at all")?;
    let r = ndt(&[
        "describe",
        "--weights",
        s(&junk),
        s(&files[0]),
        "-o",
        s(&out),
    ])?;
    assert_one_error(&r, &["junk.safetensors"]);
    let r = ndt(&[
        "describe",
        "--weights",
        s(&weights),
        "--net-config",
        "small",
        s(&files[0]),
        "-o",
        s(&out),
    ])?;
    assert_one_error(&r, &["tiny.safetensors"]);
    let r = ndt(&[
        "describe",
        "--weights",
        s(&weights),
        "--net-config",
        "huge",
        s(&files[0]),
        "-o",
        s(&out),
    ])?;
    assert_one_error(&r, &["--net-config", "huge"]);
    assert!(!out.exists(), "nothing may be written on failure");
    let leftovers: Vec<_> = std::fs::read_dir(dir.path())?
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().contains("d.npy"))
        .collect();
    assert!(leftovers.is_empty(), "temporary files left: {leftovers:?}");
    Ok(())
}

/// Writes an `n x DIM` descriptor npy (row `i` all `i`) and a CSV of places (`northing = 10 i`).
fn tiny_db_inputs(dir: &Path, n: usize) -> Result<(PathBuf, PathBuf)> {
    let data: Vec<f32> = (0..n)
        .flat_map(|i| std::iter::repeat_n(i as f32, DIM))
        .collect();
    let npy = dir.join("db.npy");
    Descriptors::from_vec(data, DIM, "test")?.write_npy(&npy)?;
    let mut csv = String::from("timestamp,northing,easting\n");
    for i in 0..n {
        csv.push_str(&format!("{},{}.0,{}.5\n", 1000 + i, 10 * i, i));
    }
    let places = dir.join("places.csv");
    std::fs::write(&places, csv)?;
    Ok((npy, places))
}

#[test]
fn index_build_round_trips_and_refuses_bad_input() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let (npy, places) = tiny_db_inputs(dir.path(), 5)?;
    let db_dir = dir.path().join("db");
    let build = |places: &Path, out: &Path| {
        ndt(&[
            "index",
            "build",
            "--descriptors",
            s(&npy),
            "--places",
            s(places),
            "--output",
            s(out),
        ])
    };
    assert_ok(&build(&places, &db_dir)?);
    let db = DescriptorDb::load(&db_dir)?;
    assert_eq!((db.len(), db.dim()), (5, DIM));
    assert_eq!(db.places()[3].timestamp.as_micros(), 1003);
    assert_eq!(db.places()[3].position.northing_m, 30.0);
    assert_eq!(db.places()[3].position.easting_m, 3.5);
    assert_eq!(db.descriptors().row(3), &[3.0f32; DIM]);
    let info = ndt(&["index", "info", s(&db_dir)])?;
    assert_ok(&info);
    assert!(String::from_utf8_lossy(&info.stdout).contains("5 places, dim 8"));

    // JSON places.
    let json = dir.path().join("places.json");
    let rows: Vec<_> = (0..5)
        .map(|i| serde_json::json!({"run": "r", "file": format!("f{i}"), "northing": i, "easting_m": 0.0}))
        .collect();
    std::fs::write(&json, serde_json::to_vec(&rows)?)?;
    let db2 = dir.path().join("db2");
    assert_ok(&build(&json, &db2)?);
    assert_eq!(DescriptorDb::load(&db2)?.places()[4].file, "f4");

    // Existing output, row-count mismatch, bad CSV, missing file: one line, nothing written.
    assert_one_error(&build(&places, &db_dir)?, &["already exists"]);
    let short = dir.path().join("short.csv");
    std::fs::write(&short, "northing,easting\n1,2\n")?;
    let db3 = dir.path().join("db3");
    assert_one_error(&build(&short, &db3)?, &["5 rows", "1 places"]);
    let bad = dir.path().join("bad.csv");
    std::fs::write(&bad, "northing,easting\n1,2\nx,3\n")?;
    assert_one_error(&build(&bad, &db3)?, &["bad.csv:3", "\"x\""]);
    let nohead = dir.path().join("nohead.csv");
    std::fs::write(&nohead, "1,2\n")?;
    assert_one_error(&build(&nohead, &db3)?, &["nohead.csv:1", "northing"]);
    assert_one_error(&build(&dir.path().join("none.csv"), &db3)?, &["none.csv"]);
    assert!(!db3.exists());
    let tmp_left = std::fs::read_dir(dir.path())?
        .filter_map(|e| e.ok())
        .any(|e| e.file_name().to_string_lossy().contains(".tmp-"));
    assert!(!tmp_left, "a temporary database directory was left behind");
    assert_one_error(&ndt(&["index", "info", "no_db"])?, &["no_db"]);
    Ok(())
}

/// Tiny weights, a cloud, and a 6-place database whose row 4 is the cloud's own descriptor
/// (through `ndt cells` + `ndt describe`): `(weights, cloud, descriptors npy, places csv)`.
fn locate_fixture(dir: &Path) -> Result<(PathBuf, PathBuf, PathBuf, PathBuf)> {
    let (weights, _) = tiny_weights(dir)?;
    let cloud_path = dir.join("query.bin");
    write_pointnetvlad_bin(&cloud_path, &common::scene(2000, 3)?)?;
    // The same cloud through `ndt cells` + `ndt describe` gives the database row it must find.
    let cells = dir.join("query_ndt.bin");
    assert_ok(&ndt(&[
        "cells",
        s(&cloud_path),
        "--cells",
        "16",
        "-o",
        s(&cells),
    ])?);
    let own = dir.join("own.npy");
    assert_ok(&ndt(&[
        "describe",
        "--weights",
        s(&weights),
        s(&cells),
        "-o",
        s(&own),
    ])?);
    let own = Descriptors::read_npy(&own)?;
    // Database: 6 random rows with the cloud's own descriptor at row 4.
    let mut r = lcg(9);
    let mut data: Vec<f32> = (0..6 * DIM).map(|_| (r() * 2.0 - 1.0) as f32).collect();
    data[4 * DIM..5 * DIM].copy_from_slice(own.row(0));
    let (npy, places) = place_db_inputs(dir, data, DIM)?;
    Ok((weights, cloud_path, npy, places))
}

/// `dir/db.npy` (the rows of `data`, `dim` wide) and `dir/places.csv` (place `i` is file `p<i>`
/// at northing `100 i` m): the inputs of `ndt index build`.
fn place_db_inputs(dir: &Path, data: Vec<f32>, dim: usize) -> Result<(PathBuf, PathBuf)> {
    let rows = data.len() / dim;
    let npy = dir.join("db.npy");
    Descriptors::from_vec(data, dim, "test")?.write_npy(&npy)?;
    let places = dir.join("places.csv");
    let mut csv = String::from("file,northing,easting\n");
    for i in 0..rows {
        csv.push_str(&format!("p{i},{}.0,0.0\n", 100 * i));
    }
    std::fs::write(&places, csv)?;
    Ok((npy, places))
}

#[test]
fn locate_finds_the_place_whose_cells_match() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let (weights, cloud_path, npy, places) = locate_fixture(dir.path())?;
    let db = dir.path().join("db");
    assert_ok(&common::index_build(&npy, &places, &db, false)?);

    let out = ndt(&[
        "locate",
        "--weights",
        s(&weights),
        "--index",
        s(&db),
        s(&cloud_path),
        "--top-k",
        "3",
        "--timings",
    ])?;
    assert_ok(&out);
    let stdout = String::from_utf8(out.stdout)?;
    let lines: Vec<&str> = stdout.lines().collect();
    assert_eq!(lines.len(), 1);
    let v: serde_json::Value = serde_json::from_str(lines[0])?;
    let matches = v["matches"].as_array().expect("matches");
    assert_eq!(matches.len(), 3);
    assert_eq!(matches[0]["index"], 4);
    assert_eq!(matches[0]["file"], "p4");
    assert_eq!(matches[0]["northing_m"], 400.0);
    assert!(matches[0]["distance"].as_f64().expect("distance") < 1e-4);
    assert!(matches[1]["distance"].as_f64() > matches[0]["distance"].as_f64());
    for key in ["read", "cells", "network", "search", "total"] {
        assert!(v["timings_ms"][key].as_f64().is_some(), "timing {key}");
    }

    // Restricted to 150 m around northing 0: only p0 and p1 qualify.
    let out = ndt(&[
        "locate",
        "--weights",
        s(&weights),
        "--index",
        s(&db),
        s(&cloud_path),
        "--radius-m",
        "150",
        "--near",
        "0,0",
    ])?;
    assert_ok(&out);
    let v: serde_json::Value = serde_json::from_str(String::from_utf8(out.stdout)?.trim())?;
    let idx: Vec<u64> = v["matches"]
        .as_array()
        .expect("matches")
        .iter()
        .filter_map(|m| m["index"].as_u64())
        .collect();
    let mut sorted = idx.clone();
    sorted.sort();
    assert_eq!(sorted, vec![0, 1]);

    // Errors: missing cloud, unreadable cloud, missing index, index of another dimension.
    let base = ["locate", "--weights", s(&weights), "--index"];
    let with = |extra: &[&str]| -> Result<Output> {
        let mut a: Vec<&str> = base.to_vec();
        a.extend_from_slice(extra);
        ndt(&a)
    };
    assert_one_error(&with(&[s(&db), "missing.bin"])?, &["missing.bin"]);
    let junk = dir.path().join("junk.bin");
    std::fs::write(&junk, [1u8; 13])?;
    assert_one_error(&with(&[s(&db), s(&junk)])?, &["junk.bin"]);
    assert_one_error(&with(&["nodb", s(&cloud_path)])?, &["nodb"]);
    let (npy4, places4) = {
        let n = dir.path().join("d4.npy");
        Descriptors::from_vec(vec![0.0; 4], 4, "t")?.write_npy(&n)?;
        let p = dir.path().join("p4.csv");
        std::fs::write(&p, "northing,easting\n0,0\n")?;
        (n, p)
    };
    let db4 = dir.path().join("db4");
    assert_ok(&ndt(&[
        "index",
        "build",
        "--descriptors",
        s(&npy4),
        "--places",
        s(&places4),
        "-o",
        s(&db4),
    ])?);
    assert_one_error(&with(&[s(&db4), s(&cloud_path)])?, &["8-d", "4-d"]);
    Ok(())
}

#[test]
fn export_refuses_to_overwrite_its_weights() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let (weights, _) = tiny_weights(dir.path())?;
    let before = std::fs::read(&weights)?;
    let out = ndt(&[
        "export",
        "--weights",
        s(&weights),
        "--format",
        "pth",
        "--output",
        s(&weights),
    ])?;
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("is the --weights file itself"), "{stderr}");
    assert_eq!(std::fs::read(&weights)?, before);
    Ok(())
}

/// `ndt locate --postgres`: the same place found through the map database on the tests'
/// PostgreSQL + pgvector server (pushed by `ndt index push`), the prior as a SQL filter, the
/// table's ids; `--approximate` with `--postgres` and a table of another dimension are one-line
/// errors. Also `ndt locate --approximate` over an index built with `--approximate`: the same
/// matches as exact (6 places, every list probed). Skipped, saying why, only when the server
/// cannot be installed here.
#[test]
fn locate_through_postgres_and_the_approximate_index() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let (weights, cloud_path, npy, places) = locate_fixture(dir.path())?;
    let db = dir.path().join("db");
    assert_ok(&ndt(&[
        "index",
        "build",
        "--descriptors",
        s(&npy),
        "--places",
        s(&places),
        "-o",
        s(&db),
        "--approximate",
    ])?);
    let locate = |extra: &[&str]| -> Result<serde_json::Value> {
        let mut a = vec![
            "locate",
            "--weights",
            s(&weights),
            s(&cloud_path),
            "--top-k",
            "3",
        ];
        a.extend_from_slice(extra);
        let out = ndt(&a)?;
        assert_ok(&out);
        Ok(serde_json::from_str(String::from_utf8(out.stdout)?.trim())?)
    };
    let exact = locate(&["--index", s(&db), "--exact"])?;
    assert_eq!(exact["matches"][0]["index"], 4);
    assert_eq!(locate(&["--index", s(&db), "--approximate"])?, exact);

    let dir_pg = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("pgvector");
    let Some(url) = ndt_testkit::pgvector::server(&dir_pg)? else {
        return Ok(());
    };
    let table = format!("t_locate_{}", std::process::id());
    assert_ok(&ndt(&[
        "index",
        "push",
        "--postgres",
        &url,
        "--descriptors",
        s(&npy),
        "--places",
        s(&places),
        "--table",
        &table,
    ])?);
    let pg = locate(&["--postgres", &url, "--table", &table, "--ef-search", "40"])?;
    let files = |v: &serde_json::Value| -> Vec<String> {
        v["matches"]
            .as_array()
            .into_iter()
            .flatten()
            .map(|m| m["file"].as_str().unwrap_or("?").to_string())
            .collect()
    };
    assert_eq!(files(&pg), files(&exact));
    for (a, b) in pg["matches"]
        .as_array()
        .into_iter()
        .flatten()
        .zip(exact["matches"].as_array().into_iter().flatten())
    {
        let (da, db) = (
            a["distance"].as_f64().unwrap_or(-1.0),
            b["distance"].as_f64().unwrap_or(-2.0),
        );
        assert!(
            (da - db).abs() < 1e-4,
            "pgvector computes in f32: {da} vs {db}"
        );
        assert!(a["id"].as_i64().is_some(), "{a}");
        assert_eq!(a["northing_m"], b["northing_m"]);
    }
    let near = locate(&[
        "--postgres",
        &url,
        "--table",
        &table,
        "--radius-m",
        "150",
        "--near",
        "0,0",
    ])?;
    let mut f = files(&near);
    f.sort();
    assert_eq!(f, vec!["p0", "p1"]);

    let out = ndt(&[
        "locate",
        "--weights",
        s(&weights),
        s(&cloud_path),
        "--postgres",
        &url,
        "--table",
        &table,
        "--approximate",
    ])?;
    assert_one_error(&out, &["--postgres", "--approximate"]);
    let other = format!("t_locate4_{}", std::process::id());
    let npy4 = dir.path().join("d4.npy");
    Descriptors::from_vec(vec![0.0; 4], 4, "t")?.write_npy(&npy4)?;
    let p4 = dir.path().join("p4.csv");
    std::fs::write(&p4, "northing,easting\n0,0\n")?;
    assert_ok(&ndt(&[
        "index",
        "push",
        "--postgres",
        &url,
        "--descriptors",
        s(&npy4),
        "--places",
        s(&p4),
        "--table",
        &other,
    ])?);
    let out = ndt(&[
        "locate",
        "--weights",
        s(&weights),
        s(&cloud_path),
        "--postgres",
        &url,
        "--table",
        &other,
    ])?;
    assert_one_error(&out, &[&other, "8-d", "vector(4)"]);
    for t in [&table, &other] {
        ndt_mapdb::MapDb::open(&url, t)?.drop_table()?;
    }
    Ok(())
}

/// Without `--weights`, `ndt locate` takes the committed model for `--preset`'s clouds: the
/// metric-lidar model for the paper preset (clouds in metres; the same JSON as naming its
/// file), the benchmark-cloud model for `--preset pointnetvlad`, each named on stderr; with
/// `NDT_MODELS_DIR` naming a folder without it, one error line before any cloud.
#[test]
fn locate_defaults_to_the_committed_model_for_the_preset() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let cloud = dir.path().join("street.bin");
    write_pointnetvlad_bin(&cloud, &common::scene(30_000, 5)?)?;
    let dim = 256;
    let mut r = lcg(4);
    let rows: Vec<f32> = (0..6 * dim).map(|_| (r() * 2.0 - 1.0) as f32).collect();
    let (npy, places) = place_db_inputs(dir.path(), rows, dim)?;
    let db = dir.path().join("db");
    assert_ok(&common::index_build(&npy, &places, &db, false)?);
    let default = common::check_default_models(
        &["locate", "--index", s(&db), s(&cloud), "--top-k", "6"],
        &["--preset", "pointnetvlad"],
        &dir.path().join("no_models"),
    )?;
    let v: serde_json::Value = serde_json::from_str(String::from_utf8(default.stdout)?.trim())?;
    assert_eq!(v["matches"].as_array().map(Vec::len), Some(6));
    Ok(())
}
