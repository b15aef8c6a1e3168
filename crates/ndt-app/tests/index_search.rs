//! `ndt index search` end to end: a database built by `ndt index build`, queries in an npy
//! file, the `.npz` / JSON results read back here and checked against brute force over the
//! same rows, and the refusals (dimension, own inputs, existing output, extension).

mod common;

use std::io::Read;
use std::path::Path;

use common::{Result, assert_ok, assert_one_error, index_build, ndt};
use ndt_index::{Descriptors, brute_force};

const DIM: usize = 16;

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 temp path")
}

fn rows(n: usize, dim: usize, seed: u64) -> Vec<f32> {
    let mut next = common::lcg(seed);
    (0..n * dim).map(|_| (next() * 2.0 - 1.0) as f32).collect()
}

/// The `[rows, cols]` little-endian 8-byte values of an `.npy` member of an npz.
fn member(npz: &[u8], name: &str) -> Result<(String, Vec<[u8; 8]>)> {
    let mut zip = zip::ZipArchive::new(std::io::Cursor::new(npz))?;
    let mut f = zip.by_name(name)?;
    let mut b = Vec::new();
    f.read_to_end(&mut b)?;
    let len = u16::from_le_bytes([b[8], b[9]]) as usize;
    let header = String::from_utf8(b[10..10 + len].to_vec())?;
    let values = b[10 + len..]
        .chunks_exact(8)
        .map(|c| c.try_into().unwrap_or_default())
        .collect();
    Ok((header, values))
}

#[test]
fn index_search_writes_brute_force_neighbours() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let (n, m, k) = (300, 9, 25);
    let db_rows = rows(n, DIM, 1);
    let npy = dir.path().join("db.npy");
    Descriptors::from_vec(db_rows.clone(), DIM, "db")?.write_npy(&npy)?;
    let mut csv = String::from("run,timestamp,northing,easting\n");
    for i in 0..n {
        csv.push_str(&format!("r{},{},{}.0,{}.5\n", i % 2, 1000 + i, 10 * i, i));
    }
    let places = dir.path().join("places.csv");
    std::fs::write(&places, csv)?;
    let db = dir.path().join("db");
    assert_ok(&index_build(&npy, &places, &db, false)?);
    let q_rows = rows(m, DIM, 2);
    let queries = dir.path().join("queries.npy");
    Descriptors::from_vec(q_rows.clone(), DIM, "queries")?.write_npy(&queries)?;

    let npz = dir.path().join("r.npz");
    let out = ndt(&[
        "index",
        "search",
        "--index",
        s(&db),
        "--queries",
        s(&queries),
        "-o",
        s(&npz),
    ])?;
    assert_ok(&out);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("9 queries x top 25 over 300 places (dim 16, exact)"),
        "{stderr}"
    );
    let bytes = std::fs::read(&npz)?;
    let (h_i, indices) = member(&bytes, "indices.npy")?;
    let (h_d, distances) = member(&bytes, "distances.npy")?;
    assert!(
        h_i.contains("'descr': '<i8'") && h_i.contains("'shape': (9, 25)"),
        "{h_i}"
    );
    assert!(
        h_d.contains("'descr': '<f8'") && h_d.contains("'shape': (9, 25)"),
        "{h_d}"
    );
    for (i, q) in q_rows.chunks_exact(DIM).enumerate() {
        let want = brute_force(&db_rows, DIM, q, k);
        for (j, w) in want.iter().enumerate() {
            assert_eq!(i64::from_le_bytes(indices[i * k + j]), w.index as i64);
            let d = f64::from_le_bytes(distances[i * k + j]);
            assert!((d - w.squared_distance.sqrt()).abs() < 1e-9, "{d} vs {w:?}");
        }
    }

    // JSON on stdout and to a file: the same neighbours, with their places.
    let json_file = dir.path().join("r.json");
    let out = ndt(&[
        "index",
        "search",
        "--index",
        s(&db),
        "--queries",
        s(&queries),
        "--top-k",
        "3",
        "--json",
        "-o",
        s(&json_file),
    ])?;
    assert_ok(&out);
    let printed: serde_json::Value = serde_json::from_slice(&out.stdout)?;
    let written: serde_json::Value = serde_json::from_slice(&std::fs::read(&json_file)?)?;
    assert_eq!(printed, written);
    let first = &printed["queries"][4]["neighbours"][0];
    let want = brute_force(&db_rows, DIM, &q_rows[4 * DIM..5 * DIM], 1)[0];
    assert_eq!(first["index"], want.index);
    assert_eq!(first["northing_m"], 10.0 * want.index as f64);
    assert_eq!(first["run"], format!("r{}", want.index % 2));
    assert_eq!(
        printed["queries"][4]["neighbours"].as_array().map(Vec::len),
        Some(3)
    );

    // An existing output needs --force; then it is replaced.
    let again = [
        "index",
        "search",
        "--index",
        s(&db),
        "--queries",
        s(&queries),
        "-o",
        s(&npz),
    ];
    assert_one_error(&ndt(&again)?, &["r.npz", "already exists", "--force"]);
    let mut forced = again.to_vec();
    forced.push("--force");
    assert_ok(&ndt(&forced)?);
    assert_eq!(std::fs::read(&npz)?, bytes);
    Ok(())
}

#[test]
fn index_search_refuses_bad_requests_before_writing() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let npy = dir.path().join("db.npy");
    Descriptors::from_vec(rows(20, DIM, 1), DIM, "db")?.write_npy(&npy)?;
    let places = dir.path().join("places.csv");
    let mut csv = String::from("northing,easting\n");
    for i in 0..20 {
        csv.push_str(&format!("{i},0\n"));
    }
    std::fs::write(&places, csv)?;
    let db = dir.path().join("db");
    assert_ok(&index_build(&npy, &places, &db, false)?);
    let wrong_dim = dir.path().join("q8.npy");
    Descriptors::from_vec(rows(3, 8, 2), 8, "q")?.write_npy(&wrong_dim)?;
    let queries = dir.path().join("q.npy");
    Descriptors::from_vec(rows(3, DIM, 2), DIM, "q")?.write_npy(&queries)?;
    let before = std::fs::read(&queries)?;
    let search = |q: &Path, extra: &[&str]| {
        let mut args = vec!["index", "search", "--index", s(&db), "--queries", s(q)];
        args.extend_from_slice(extra);
        ndt(&args)
    };
    let out_npz = dir.path().join("out.npz");
    assert_one_error(
        &search(&wrong_dim, &["-o", s(&out_npz)])?,
        &["q8.npy", "dimension 8", "holds dimension 16"],
    );
    // The queries file as output, or a file inside the database: refused, input untouched.
    let as_npz = dir.path().join("q.npz");
    std::fs::copy(&queries, &as_npz)?;
    assert_one_error(
        &search(&as_npz, &["-o", s(&as_npz), "--force"])?,
        &["q.npz", "--queries"],
    );
    let inside = db.join("places.json");
    assert_one_error(
        &search(&queries, &["-o", s(&inside), "--force"])?,
        &["places.json", "--index places"],
    );
    assert_one_error(
        &search(&queries, &["-o", s(&dir.path().join("r.txt"))])?,
        &[".npz or .json"],
    );
    assert_one_error(&search(&queries, &[])?, &["--output", "--json"]);
    assert_one_error(
        &search(&queries, &["--top-k", "0", "--json"])?,
        &["--top-k"],
    );
    assert_one_error(
        &search(&dir.path().join("none.npy"), &["--json"])?,
        &["none.npy", "no such file"],
    );
    assert!(!out_npz.exists());
    assert_eq!(std::fs::read(&queries)?, before);
    // A database smaller than k: padded with -1.
    let out = search(&queries, &["--top-k", "30", "-o", s(&out_npz)])?;
    assert_ok(&out);
    let (_, indices) = member(&std::fs::read(&out_npz)?, "indices.npy")?;
    assert_eq!(indices.len(), 90);
    assert!(indices[20..30].iter().all(|b| i64::from_le_bytes(*b) == -1));
    Ok(())
}

/// `ndt index build --approximate` writes `approximate.ivf`; `ndt index search --approximate`
/// probing every list gives the exact results byte for byte, a single probe still gives exact
/// distances of real rows; a database without the index, `--nprobe 0` and `--exact` with
/// `--approximate` are one-line errors.
#[test]
fn index_search_approximate_probing_every_list_equals_exact() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let n = 400;
    let db_rows = rows(n, DIM, 3);
    let npy = dir.path().join("db.npy");
    Descriptors::from_vec(db_rows.clone(), DIM, "db")?.write_npy(&npy)?;
    let mut csv = String::from("northing,easting\n");
    for i in 0..n {
        csv.push_str(&format!("{i}.0,0.0\n"));
    }
    let places = dir.path().join("places.csv");
    std::fs::write(&places, csv)?;
    let db = dir.path().join("db");
    let out = ndt(&[
        "index",
        "build",
        "--descriptors",
        s(&npy),
        "--places",
        s(&places),
        "-o",
        s(&db),
        "--approximate",
        "--lists",
        "8",
    ])?;
    assert_ok(&out);
    assert!(db.join(ndt_index::IVF_FILE).is_file());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("approximate index: 8 lists over 400 places"),
        "{stderr}"
    );
    let info = ndt(&["index", "info", s(&db)])?;
    assert_ok(&info);
    let text = String::from_utf8_lossy(&info.stdout);
    assert!(
        text.contains("approximate index: 8 lists") && text.contains("default search: exact"),
        "{text}"
    );
    let queries = dir.path().join("q.npy");
    let q_rows = rows(7, DIM, 4);
    Descriptors::from_vec(q_rows.clone(), DIM, "q")?.write_npy(&queries)?;
    let search = |extra: &[&str], out_name: &str| -> Result<Vec<u8>> {
        let path = dir.path().join(out_name);
        let mut a = vec![
            "index",
            "search",
            "--index",
            s(&db),
            "--queries",
            s(&queries),
        ];
        a.extend_from_slice(&["--top-k", "5", "-o", s(&path)]);
        a.extend_from_slice(extra);
        let out = ndt(&a)?;
        assert_ok(&out);
        Ok(std::fs::read(&path)?)
    };
    let exact = search(&["--exact"], "exact.npz")?;
    // 400 places < 10^6: exact by default even with an index.
    assert_eq!(search(&[], "default.npz")?, exact);
    assert_eq!(
        search(&["--approximate", "--nprobe", "8"], "all.npz")?,
        exact
    );
    let one = search(&["--nprobe", "1"], "one.npz")?;
    let (_, idx) = member(&one, "indices.npy")?;
    let (_, dist) = member(&one, "distances.npy")?;
    for (i, q) in q_rows.chunks_exact(DIM).enumerate() {
        let want = brute_force(&db_rows, DIM, q, 1)[0];
        let first = i64::from_le_bytes(idx[i * 5]) as usize;
        let d = f64::from_le_bytes(dist[i * 5]);
        let row = &db_rows[first * DIM..(first + 1) * DIM];
        assert_eq!(d, ndt_index::squared_distance(q, row).sqrt());
        assert!(d >= want.distance(), "never nearer than the true nearest");
    }

    let plain = dir.path().join("plain");
    assert_ok(&index_build(&npy, &places, &plain, false)?);
    let json_search = |db: &Path, extra: &[&str]| {
        let mut a = vec![
            "index",
            "search",
            "--index",
            s(db),
            "--queries",
            s(&queries),
        ];
        a.push("--json");
        a.extend_from_slice(extra);
        ndt(&a)
    };
    assert_one_error(
        &json_search(&plain, &["--approximate"])?,
        &["no approximate index", "--approximate"],
    );
    assert_one_error(
        &json_search(&db, &["--nprobe", "0"])?,
        &["--nprobe must be at least 1"],
    );
    let out = json_search(&db, &["--exact", "--approximate"])?;
    assert!(!out.status.success());
    Ok(())
}
