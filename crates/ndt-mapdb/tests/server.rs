//! `ndt-mapdb` against a real PostgreSQL + pgvector server on loopback: the one
//! `scripts/pgvector-server.sh` starts (or `NDT_PG_URL`). Push, re-push, an interrupted push
//! finished, search against brute force (exact scan, then HNSW, then IVFFlat), the position prior, errors
//! naming the table, concurrent clients and a server restart between queries. Skipped, with
//! the reason printed, only when the script says the server cannot be installed (exit 3).

use std::path::PathBuf;
use std::sync::Mutex;

use ndt_index::{Descriptors, PlaceMeta, brute_force};
use ndt_mapdb::{MapDb, MapDbError, PgIndex, SearchWidth};
use ndt_places::{Position, Timestamp};
use ndt_testkit::Lcg;

type Result<T> = std::result::Result<T, Box<dyn std::error::Error>>;

/// The tests share one server; the restart test must not run beside the others.
static SERVER: Mutex<()> = Mutex::new(());

fn server_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("pgvector")
}

fn server() -> Result<Option<String>> {
    Ok(ndt_testkit::pgvector::server(&server_dir())?)
}

fn run_script(action: &str) -> Result<(i32, String, String)> {
    Ok(ndt_testkit::pgvector::run_script(action, &server_dir())?)
}

fn rows(n: usize, dim: usize, seed: u64) -> Vec<f32> {
    let mut rng = Lcg::new(seed);
    (0..n * dim).map(|_| rng.signed_f32()).collect()
}

fn places(n: usize) -> Vec<PlaceMeta> {
    (0..n)
        .map(|i| PlaceMeta {
            run: format!("run{}", i % 4),
            file: format!("{i:05}.bin"),
            timestamp: Timestamp::from_micros(1_000_000 + i as i64),
            position: Position::new(10.0 * (i % 50) as f64, 7.0 * (i / 50) as f64),
        })
        .collect()
}

fn row_of(m: &ndt_mapdb::MapMatch) -> usize {
    m.place.file[..5].parse().unwrap_or(usize::MAX)
}

#[test]
fn push_and_search_match_brute_force() -> Result<()> {
    let _one = SERVER.lock().unwrap_or_else(|e| e.into_inner());
    let Some(url) = server()? else { return Ok(()) };
    let (n, dim) = (400, 32);
    let data = rows(n, dim, 1);
    let descriptors = Descriptors::from_vec(data.clone(), dim, "db")?;
    let places = places(n);
    let table = format!("t_push_{}", std::process::id());
    let mut db = MapDb::create(&url, &table, dim)?;
    // An interrupted push (the first 150 places), then the whole push: nothing twice, nothing
    // missing; then a re-push adds nothing.
    let first = Descriptors::from_vec(data[..150 * dim].to_vec(), dim, "first")?;
    assert_eq!(db.push(&first, &places[..150], 64, &mut |_| {})?, 150);
    let mut seen = Vec::new();
    assert_eq!(
        db.push(&descriptors, &places, 64, &mut |d| seen.push(d))?,
        250
    );
    assert_eq!(seen, [64, 128, 192, 256, 320, 384, 400]);
    assert_eq!(db.len()?, n as u64);
    assert_eq!(db.push(&descriptors, &places, 1000, &mut |_| {})?, 0);
    assert_eq!(db.len()?, n as u64);

    // No index yet: an exact scan, the same top 5 as brute force (pgvector computes in f32, so
    // compare where brute force's gaps are clear).
    let queries = rows(20, dim, 2);
    for q in queries.chunks_exact(dim) {
        let want = brute_force(&data, dim, q, 6);
        let got = db.search(q, 5, None, SearchWidth::default())?;
        for (r, m) in got.iter().enumerate() {
            if (want[r + 1].distance() - want[r].distance()) > 1e-4 {
                assert_eq!(row_of(m), want[r].index, "rank {r}");
            }
            assert!(
                (m.distance - want[r].distance()).abs() < 1e-4,
                "{m:?} vs {:?}",
                want[r]
            );
        }
    }
    // The prior: only places within 60 m of (100, 14), nearest of them first.
    let at = Position::new(100.0, 14.0);
    let q = &queries[..dim];
    let got = db.search(q, 3, Some((at, 60.0)), SearchWidth::default())?;
    let inside: Vec<usize> = (0..n)
        .filter(|&i| {
            let p = places[i].position;
            (p.northing_m - 100.0).powi(2) + (p.easting_m - 14.0).powi(2) <= 3600.0
        })
        .collect();
    let mut best: Vec<(f64, usize)> = inside
        .iter()
        .map(|&i| {
            (
                ndt_index::squared_distance(q, &data[i * dim..(i + 1) * dim]),
                i,
            )
        })
        .collect();
    best.sort_by(|a, b| a.0.total_cmp(&b.0));
    assert_eq!(
        got.iter().map(row_of).collect::<Vec<_>>(),
        best.iter().take(3).map(|b| b.1).collect::<Vec<_>>()
    );
    assert_eq!(got[0].place, places[best[0].1]);

    // With the HNSW index: recall@1 against exact over 20 queries.
    let (table_bytes, no_index) = db.disk_bytes()?;
    assert!(
        table_bytes >= 400 * dim as u64 * 4 && no_index == 0,
        "{table_bytes} {no_index}"
    );
    let plan = db.search_plan(&queries[..dim], 5)?;
    assert!(!plan.contains("hnsw"), "no index yet: {plan}");
    db.build_index()?;
    // The search must be served by the index (an ORDER BY with a second key is not).
    let plan = db.search_plan(&queries[..dim], 5)?;
    assert!(
        plan.contains(&format!("Index Scan using {table}_hnsw")),
        "{plan}"
    );
    let (_, index_bytes) = db.disk_bytes()?;
    assert!(
        index_bytes >= 400 * dim as u64 * 4,
        "HNSW index of {index_bytes} bytes"
    );
    let mut hits = 0;
    for q in queries.chunks_exact(dim) {
        let want = brute_force(&data, dim, q, 1)[0].index;
        hits +=
            usize::from(row_of(&db.search(q, 1, None, SearchWidth::ef_search(100))?[0]) == want);
    }
    assert!(hits >= 19, "HNSW recall@1 {hits}/20");
    eprintln!("HNSW (m 16, ef_construction 64, ef_search 100) recall@1 on 400 rows: {hits}/20");

    // Concurrent clients: 4 connections, 10 searches each, every answer the exact one.
    let threads: Vec<_> = (0..4)
        .map(|t| {
            let (url, table, data) = (url.clone(), table.clone(), data.clone());
            std::thread::spawn(move || -> std::result::Result<usize, MapDbError> {
                let mut db = MapDb::open(&url, &table)?;
                let mut right = 0;
                for q in rows(10, dim, 10 + t).chunks_exact(dim) {
                    let want = brute_force(&data, dim, q, 1)[0].index;
                    right += usize::from(
                        row_of(&db.search(q, 1, None, SearchWidth::ef_search(200))?[0]) == want,
                    );
                }
                Ok(right)
            })
        })
        .collect();
    let mut right = 0;
    for t in threads {
        right += t.join().map_err(|_| "a client panicked")??;
    }
    assert!(right >= 38, "{right}/40 concurrent answers exact");
    db.drop_table()?;
    Ok(())
}

/// IVFFlat: probing every list is an exact search (brute force's top 5 for every query); a
/// few lists keep most top-1s; an index of another kind or other parameters is replaced, the
/// same one is kept, and the search plan and disk size follow the index.
#[test]
fn ivfflat_index_searches_and_replaces_the_graph() -> Result<()> {
    let _one = SERVER.lock().unwrap_or_else(|e| e.into_inner());
    let Some(url) = server()? else { return Ok(()) };
    let (n, dim) = (600, 16);
    // Clustered rows, as revisits of places are: 30 centres, 20 noisy copies each.
    let centres = rows(30, dim, 5);
    let mut rng = Lcg::new(6);
    let data: Vec<f32> = (0..n)
        .flat_map(|i| {
            let c = &centres[(i % 30) * dim..(i % 30 + 1) * dim];
            c.iter()
                .map(|v| v + 0.05 * rng.signed_f32())
                .collect::<Vec<_>>()
        })
        .collect();
    let descriptors = Descriptors::from_vec(data.clone(), dim, "db")?;
    let table = format!("t_ivf_{}", std::process::id());
    if let Ok(db) = MapDb::open(&url, &table) {
        db.drop_table()?;
    }
    let mut db = MapDb::create(&url, &table, dim)?;
    db.push(&descriptors, &places(n), 1000, &mut |_| {})?;
    assert_eq!(db.read_index()?, None);

    db.build_index_with(PgIndex::Hnsw {
        m: 8,
        ef_construction: 32,
    })?;
    assert_eq!(
        db.read_index()?,
        Some(PgIndex::Hnsw {
            m: 8,
            ef_construction: 32
        })
    );
    // Lists 0 asks for pgvector's advice: rows / 1000, at least 1.
    assert_eq!(PgIndex::ivf_lists_for(0, 600), 1);
    assert_eq!(PgIndex::ivf_lists_for(0, 250_000), 250);
    assert_eq!(PgIndex::ivf_lists_for(0, 4_000_000), 2000);
    db.build_index_with(PgIndex::IvfFlat { lists: 12 })?;
    assert_eq!(db.read_index()?, Some(PgIndex::IvfFlat { lists: 12 }));
    let plan = db.search_plan(&data[..dim], 5)?;
    assert!(
        plan.contains(&format!("Index Scan using {table}_ivfflat")),
        "{plan}"
    );
    assert!(!plan.contains("hnsw"), "the graph was dropped: {plan}");
    let (_, index_bytes) = db.disk_bytes()?;
    assert!(index_bytes >= (n * dim * 4) as u64, "{index_bytes}");

    // A second connection reads the index the first one built.
    assert_eq!(
        MapDb::open(&url, &table)?.read_index()?,
        Some(PgIndex::IvfFlat { lists: 12 })
    );
    // The same index again is kept (no rebuild: the same relation, by its oid).
    let mut sql = postgres::Client::connect(&url, postgres::NoTls)?;
    let oid_query = format!("SELECT oid::bigint FROM pg_class WHERE relname = '{table}_ivfflat'");
    let before: i64 = sql.query_one(&oid_query, &[])?.get(0);
    db.build_index_with(PgIndex::IvfFlat { lists: 12 })?;
    let after: i64 = sql.query_one(&oid_query, &[])?.get(0);
    assert_eq!(after, before, "the same index was rebuilt");
    // Other lists: rebuilt.
    db.build_index_with(PgIndex::IvfFlat { lists: 6 })?;
    let other: i64 = sql.query_one(&oid_query, &[])?.get(0);
    assert_ne!(other, before);
    db.build_index_with(PgIndex::IvfFlat { lists: 12 })?;

    let queries = rows(20, dim, 7);
    let (mut top1_few, mut all_exact) = (0, true);
    for q in queries.chunks_exact(dim) {
        let want: Vec<usize> = brute_force(&data, dim, q, 5)
            .iter()
            .map(|b| b.index)
            .collect();
        let all = db.search(q, 5, None, SearchWidth::probes(12))?;
        all_exact &= all.iter().map(row_of).collect::<Vec<_>>() == want;
        let few = db.search(q, 1, None, SearchWidth::probes(3))?;
        top1_few += usize::from(row_of(&few[0]) == want[0]);
    }
    assert!(all_exact, "probing all 12 lists must be exact");
    assert!(top1_few >= 14, "3 of 12 lists: top-1 {top1_few}/20");
    eprintln!("IVFFlat 12 lists on 600 clustered rows: top-1 with 3 probes {top1_few}/20");

    // Bad parameters are refused before any SQL, naming the table.
    for bad in [
        PgIndex::Hnsw {
            m: 1,
            ef_construction: 64,
        },
        PgIndex::Hnsw {
            m: 32,
            ef_construction: 40,
        },
        PgIndex::IvfFlat { lists: 40_000 },
    ] {
        let e = db.build_index_with(bad).expect_err("bad index parameters");
        assert!(e.to_string().contains(&table), "{e}");
    }
    db.drop_table()?;
    Ok(())
}

#[test]
fn bad_requests_name_the_table() -> Result<()> {
    let _one = SERVER.lock().unwrap_or_else(|e| e.into_inner());
    let Some(url) = server()? else { return Ok(()) };
    let table = format!("t_bad_{}", std::process::id());
    let mut db = MapDb::create(&url, &table, 8)?;
    let e = db
        .search(&[0.0; 4], 1, None, SearchWidth::default())
        .expect_err("dimension 4");
    assert!(
        e.to_string().contains(&table) && e.to_string().contains("vector(8)"),
        "{e}"
    );
    let wrong = Descriptors::from_vec(vec![0.0; 6], 3, "wrong")?;
    let e = db
        .push(&wrong, &places(2), 10, &mut |_| {})
        .expect_err("dimension 3");
    assert!(e.to_string().contains("dimension 3"), "{e}");
    let e = MapDb::create(&url, &table, 16).expect_err("another dimension");
    assert!(
        e.to_string().contains(&table) && e.to_string().contains("dimension 8"),
        "{e}"
    );
    let e = MapDb::open(&url, "t_missing_table").expect_err("no such table");
    assert!(e.to_string().contains("t_missing_table"), "{e}");
    let e = MapDb::create("postgresql://postgres:pw@127.0.0.1:1/postgres", "x", 8)
        .expect_err("nothing listens on port 1");
    assert!(
        e.to_string().contains("cannot connect") && !e.to_string().contains("pw"),
        "{e}"
    );
    db.drop_table()?;
    Ok(())
}

/// A server without pgvector (the script's bare server: the same PostgreSQL, the extension's
/// files removed): creating a map table is an error that names the table and says what to
/// install; opening one says there is no map database.
#[test]
fn a_server_without_pgvector_is_a_clear_error_naming_the_table() -> Result<()> {
    let _one = SERVER.lock().unwrap_or_else(|e| e.into_inner());
    let Some(url) = ndt_testkit::pgvector::bare_server(&server_dir())? else {
        return Ok(());
    };
    let table = format!("t_noext_{}", std::process::id());
    let e = MapDb::create(&url, &table, 8).expect_err("no extension");
    assert!(matches!(e, MapDbError::NoExtension { .. }), "{e:?}");
    let msg = e.to_string();
    assert!(
        msg.contains(&table) && msg.contains("pgvector") && msg.contains("install"),
        "{msg}"
    );
    let e = MapDb::open(&url, &table).expect_err("no map database");
    assert!(
        e.to_string().contains(&table) && e.to_string().contains("no map database here"),
        "{e}"
    );
    let (code, _, err) = run_script("stop-bare")?;
    assert_eq!(code, 0, "{err}");
    Ok(())
}

#[test]
fn a_server_restart_between_queries_is_an_error_then_recovers() -> Result<()> {
    let _one = SERVER.lock().unwrap_or_else(|e| e.into_inner());
    if std::env::var("NDT_PG_URL").is_ok() {
        eprintln!("not restarting a server given by NDT_PG_URL");
        return Ok(());
    }
    let Some(url) = server()? else { return Ok(()) };
    let dim = 8;
    let table = format!("t_restart_{}", std::process::id());
    let mut db = MapDb::create(&url, &table, dim)?;
    let data = rows(20, dim, 3);
    db.push(
        &Descriptors::from_vec(data.clone(), dim, "db")?,
        &places(20),
        100,
        &mut |_| {},
    )?;
    assert_eq!(
        db.search(&data[..dim], 1, None, SearchWidth::default())?[0]
            .place
            .file,
        "00000.bin"
    );
    let (code, _, err) = run_script("stop")?;
    assert_eq!(code, 0, "{err}");
    let e = db
        .search(&data[..dim], 1, None, SearchWidth::default())
        .expect_err("the server is down");
    assert!(e.to_string().contains(&table), "{e}");
    let url = server()?.ok_or("the server does not start again")?;
    let mut db = MapDb::open(&url, &table)?;
    assert_eq!(
        db.search(&data[dim..2 * dim], 1, None, SearchWidth::default())?[0]
            .place
            .file,
        "00001.bin"
    );
    db.drop_table()?;
    Ok(())
}
