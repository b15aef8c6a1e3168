//! `ndt index push` against the real PostgreSQL + pgvector server of the tests
//! (`ndt_testkit::pgvector`): a push, an idempotent re-push, the rows as pushed, the index
//! replaced by another kind, and one-line errors. Skipped, saying why, only when the server cannot be installed here.

mod common;

use std::path::{Path, PathBuf};

use common::{Result, assert_ok, assert_one_error, ndt};
use ndt_index::Descriptors;
use ndt_mapdb::{MapDb, PgIndex, SearchWidth};
use ndt_places::Position;

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 temp path")
}

#[test]
fn index_push_fills_the_map_database_once() -> Result<()> {
    let dir_pg = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("pgvector");
    let Some(url) = ndt_testkit::pgvector::server(&dir_pg)? else {
        return Ok(());
    };
    let dir = tempfile::tempdir()?;
    let (n, dim) = (50, 16);
    let mut next = common::lcg(4);
    let data: Vec<f32> = (0..n * dim).map(|_| next() as f32).collect();
    let npy = dir.path().join("d.npy");
    Descriptors::from_vec(data.clone(), dim, "d")?.write_npy(&npy)?;
    let mut csv = String::from("file,run,timestamp,northing,easting\n");
    for i in 0..n {
        csv.push_str(&format!("s{i}.pcd,day1,{},{}.0,5.5\n", 1000 + i, 10 * i));
    }
    let places = dir.path().join("places.csv");
    std::fs::write(&places, csv)?;
    let table = format!("t_cli_{}", std::process::id());
    let push = |extra: &[&str]| {
        let mut args = vec![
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
            "--batch-rows",
            "20",
        ];
        args.extend_from_slice(extra);
        ndt(&args)
    };
    let out = push(&[])?;
    assert_ok(&out);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("50 new of 50 places"), "{err}");
    assert!(err.contains("index HNSW m16 efc64"), "{err}");
    let out = push(&["--no-index"])?;
    assert_ok(&out);
    assert!(String::from_utf8_lossy(&out.stderr).contains("0 new of 50 places"));
    let mut db = MapDb::open(&url, &table)?;
    assert_eq!((db.len()?, db.dim()), (50, dim));
    let hit = &db.search(&data[7 * dim..8 * dim], 1, None, SearchWidth::default())?[0];
    assert_eq!(hit.place.file, "s7.pcd");
    assert_eq!(hit.place.position, Position::new(70.0, 5.5));
    assert_eq!(hit.place.timestamp.as_micros(), 1007);
    assert_eq!(
        db.read_index()?,
        Some(PgIndex::Hnsw {
            m: 16,
            ef_construction: 64
        })
    );

    // Another index asked for replaces the graph; its options are checked.
    let out = push(&["--pg-index", "ivfflat", "--ivf-lists", "4"])?;
    assert_ok(&out);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("0 new of 50 places") && err.contains("index IVFFlat 4"),
        "{err}"
    );
    assert_eq!(db.read_index()?, Some(PgIndex::IvfFlat { lists: 4 }));
    let hit = &db.search(&data[9 * dim..10 * dim], 1, None, SearchWidth::probes(4))?[0];
    assert_eq!(hit.place.file, "s9.pcd");
    let out = push(&["--pg-index", "ivfflat", "--hnsw-m", "32"])?;
    assert_one_error(&out, &["--hnsw-m", "--pg-index hnsw"]);
    let out = push(&["--hnsw-m", "1"])?;
    assert_one_error(&out, &[&table, "m = 1"]);

    // Bad input: one line naming the problem, nothing pushed.
    let out = ndt(&[
        "index",
        "push",
        "--postgres",
        &url,
        "--descriptors",
        s(&npy),
        "--places",
        s(&places),
        "--table",
        "Bad-Name",
    ])?;
    assert_one_error(&out, &["Bad-Name", "table name"]);
    let out = ndt(&[
        "index",
        "push",
        "--postgres",
        "postgresql://postgres:pw@127.0.0.1:1/postgres",
        "--descriptors",
        s(&npy),
        "--places",
        s(&places),
    ])?;
    assert_one_error(&out, &["cannot connect"]);
    assert!(!String::from_utf8_lossy(&out.stderr).contains("pw@"));
    db.drop_table()?;
    Ok(())
}
