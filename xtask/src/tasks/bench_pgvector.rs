//! The PostgreSQL + pgvector rows of `cargo xtask bench-approximate --pgvector URL`: the rows
//! pushed into a fresh places table (`ndt_mapdb::MapDb`, binary COPY), the index asked for built
//! (`ndt_mapdb::PgIndex`: HNSW, by default m 16 / ef_construction 64, or IVFFlat), then per
//! search width (HNSW `ef_search` or IVFFlat `probes`) the recall against the exact top k and
//! the latency of one query at a time, and a load test of N concurrent clients for S seconds.

use std::time::{Duration, Instant};

use anyhow::Result;
use ndt_index::{Descriptors, Neighbour, PlaceMeta, Position, Timestamp, squared_distance};
use ndt_mapdb::{MapDb, PgIndex, SearchWidth};
use serde_json::{Value, json};

use super::bench_approximate::{p50_and, recall};

/// What to measure.
pub struct PgBench<'a> {
    pub url: &'a str,
    pub table: &'a str,
    pub index: PgIndex,
    /// HNSW `ef_search` or IVFFlat `probes` values, by the index kind.
    pub widths: &'a [u32],
    pub clients: usize,
    pub seconds: f64,
}

/// Row `i` of the database as a place: file `"{i}"` (the search maps matches back to rows by
/// it), a unique timestamp.
fn place(i: usize) -> PlaceMeta {
    PlaceMeta {
        run: "bench".into(),
        file: i.to_string(),
        timestamp: Timestamp::from_micros(i as i64 + 1),
        position: Position::new(i as f64, 0.0),
    }
}

/// The pgvector rows of the report.
pub fn run(
    bench: &PgBench<'_>,
    db: &Descriptors,
    q: &Descriptors,
    truth: &[Vec<Neighbour>],
    k: usize,
) -> Result<Vec<Value>> {
    let (n, dim) = (db.rows(), db.dim());
    let mut map = MapDb::create(bench.url, bench.table, dim)?;
    let mut push_s = None;
    if map.len()? != n as u64 {
        map.drop_table()?;
        map = MapDb::create(bench.url, bench.table, dim)?;
        let places: Vec<PlaceMeta> = (0..n).map(place).collect();
        let t = Instant::now();
        let step = (n / 10).max(1);
        map.push(db, &places, 10_000, &mut |done| {
            if done % step < 10_000 {
                eprintln!("pgvector: pushed {done} / {n}");
            }
        })?;
        push_s = Some(t.elapsed().as_secs_f64());
    }
    let t = Instant::now();
    let index = map.build_index_with(bench.index)?;
    let index_s = t.elapsed().as_secs_f64();
    let label = format!("pgvector {}", ndt_app::pg_args::index_label(index));
    let (width_key, width) = match index {
        PgIndex::Hnsw { .. } => (
            "ef_search",
            SearchWidth::ef_search as fn(u32) -> SearchWidth,
        ),
        PgIndex::IvfFlat { .. } => ("probes", SearchWidth::probes as fn(u32) -> SearchWidth),
    };
    let (table_bytes, index_bytes) = map.disk_bytes()?;
    eprintln!(
        "pgvector: {n} rows, push {push_s:?} s, {label} build {index_s:.1} s (0 when it was \
         there), table {:.0} MB, index {:.0} MB",
        table_bytes as f64 / 1e6,
        index_bytes as f64 / 1e6
    );
    let mut rows = Vec::new();
    let m = q.rows();
    let last = bench.widths.last().copied().unwrap_or(40);
    let mut best_ef = last;
    for &ef in bench.widths {
        let mut lat = Vec::with_capacity(m);
        let mut got = Vec::with_capacity(m);
        for i in 0..m {
            let start = Instant::now();
            let found = map.search(q.row(i), k, None, width(ef))?;
            lat.push(start.elapsed().as_secs_f64() * 1e3);
            // The row of each match (its file is the row index), at its exact distance.
            got.push(
                found
                    .iter()
                    .map(|g| {
                        let row: usize = g.place.file.parse().unwrap_or(usize::MAX);
                        let squared_distance = if row < n {
                            squared_distance(q.row(i), db.row(row))
                        } else {
                            f64::INFINITY
                        };
                        Neighbour {
                            index: row,
                            squared_distance,
                        }
                    })
                    .collect::<Vec<_>>(),
            );
        }
        let (r1, rk) = recall(&got, &truth[..m]);
        let mean = lat.iter().sum::<f64>() / m as f64;
        let (p50, p90) = p50_and(&mut lat, 0.9);
        eprintln!(
            "{label} {width_key} {ef}: recall@1 {r1:.4}, recall@{k} {rk:.4}, p50 {p50:.2} ms"
        );
        if r1 >= 0.99 && best_ef == last {
            best_ef = ef;
        }
        rows.push(json!({
            "method": label, width_key: ef, "recall_at_1": r1, "recall_at_k": rk,
            "single_ms_p50": p50, "single_ms_p90": p90, "batch_ms_per_query": mean,
            "build_s": index_s, "push_s": push_s,
            "index_mb": index_bytes as f64 / 1e6, "table_mb": table_bytes as f64 / 1e6,
        }));
    }
    if bench.clients > 0 && bench.seconds > 0.0 {
        rows.push(load_test(bench, q, k, width_key, width(best_ef))?);
    }
    Ok(rows)
}

/// `clients` threads, each on its own connection, searching queries in turn for `seconds`.
fn load_test(
    bench: &PgBench<'_>,
    q: &Descriptors,
    k: usize,
    width_key: &str,
    width: SearchWidth,
) -> Result<Value> {
    let ef = width.ef_search.or(width.probes).unwrap_or(0);
    let until = Instant::now() + Duration::from_secs_f64(bench.seconds);
    let results: Vec<(usize, usize, Vec<f64>, Option<String>)> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..bench.clients)
            .map(|c| {
                s.spawn(move || {
                    let mut map = match MapDb::open(bench.url, bench.table) {
                        Ok(m) => m,
                        Err(e) => return (0, 1, Vec::new(), Some(e.to_string())),
                    };
                    let (mut done, mut errors, mut lat, mut first) = (0, 0, Vec::new(), None);
                    let mut i = c * 37;
                    while Instant::now() < until {
                        let t = Instant::now();
                        match map.search(q.row(i % q.rows()), k, None, width) {
                            Ok(_) => {
                                done += 1;
                                lat.push(t.elapsed().as_secs_f64() * 1e3);
                            }
                            Err(e) => {
                                errors += 1;
                                first.get_or_insert(e.to_string());
                            }
                        }
                        i += 1;
                    }
                    (done, errors, lat, first)
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or((0, 1, Vec::new(), Some("client panicked".into())))
            })
            .collect()
    });
    let done: usize = results.iter().map(|r| r.0).sum();
    let errors: usize = results.iter().map(|r| r.1).sum();
    let first_error = results.iter().find_map(|r| r.3.clone());
    let mut lat: Vec<f64> = results.into_iter().flat_map(|r| r.2).collect();
    let (p50, p99) = if lat.is_empty() {
        (f64::NAN, f64::NAN)
    } else {
        p50_and(&mut lat, 0.99)
    };
    eprintln!(
        "pgvector load: {} clients x {:.0} s at {width_key} {ef}: {done} queries ({:.0}/s), {errors} errors, p50 {p50:.2} ms, p99 {p99:.2} ms",
        bench.clients,
        bench.seconds,
        done as f64 / bench.seconds
    );
    Ok(json!({
        "method": "pgvector load test", "clients": bench.clients, "seconds": bench.seconds,
        width_key: ef, "queries": done, "errors": errors, "first_error": first_error,
        "queries_per_s": done as f64 / bench.seconds, "latency_ms_p50": p50, "latency_ms_p99": p99,
    }))
}
