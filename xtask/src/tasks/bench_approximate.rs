//! `cargo xtask bench-approximate`: recall, latency, memory and build time of the exact search
//! and the approximate index ([`ndt_index::IvfIndex`]) over one descriptor set, for issue #17's
//! table (10^5-10^7 rows grown by `cargo xtask grow-descriptors`).
//!
//! ```text
//! cargo xtask bench-approximate --db BIG.npy --queries Q.npy [--skip-queries 2489] [--top-k 25]
//!     [--nprobe 8,16,32,64] [--lists N] [--single 200] --out DIR [--reuse-index]
//!     [--pgvector URL [--pg-table T] [--pg-index hnsw|ivfflat] [--hnsw-m 16]
//!      [--hnsw-ef-construction 64] [--ivf-lists N] [--ef-search 40,100,200]
//!      [--probes 8,16,32,64] [--pg-clients 8 --pg-seconds 60]]
//! ```
//!
//! With `--pgvector`, the same rows go into a places table of the map database (PostgreSQL +
//! pgvector, [`super::bench_pgvector`]) and its index (HNSW or IVFFlat) is measured beside ours, with a
//! load test of `--pg-clients` concurrent clients.
//!
//! - Queries: rows of Q.npy after the first `--skip-queries` (a set grown with another seed
//!   starts with the same base rows; the rows after them are new descriptors near the base).
//! - Ground truth: the exact search's top k, written to `DIR/exact.npz` (`indices`,
//!   `distances`) so that the faiss and pgvector scripts (`benches/approximate_faiss.py`,
//!   `benches/approximate_pgvector.py`) score themselves against the same neighbours.
//! - Recall@1: the approximate first neighbour is at the exact first neighbour's distance
//!   (ties count as found); recall@k: the share of the returned k within the exact k-th
//!   distance (the distances are exact on both sides, so that is the share of the exact top k
//!   found, ties counted as found).
//! - Latency: the whole batch (all queries at once, both cores), and single queries one at a
//!   time (median and 90th percentile over `--single` queries).
//! - Memory: the index's own bytes (the exact search's 8-bit copy, or the lists), and the
//!   process's peak RSS (`VmHWM`; the descriptor file is memory-mapped, so its touched pages
//!   count there too) and anonymous RSS (`RssAnon`) at the end.
//!
//! The report goes to `DIR/report.json` and a markdown table to stdout.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Result, bail};
use ndt_index::{
    Descriptors, ExactIndex, IvfConfig, IvfIndex, IvfParams, Neighbour, SearchResults,
};
use serde_json::json;

/// Arguments of `cargo xtask bench-approximate`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The database rows, `[n, dim]` npy.
    #[arg(long, value_name = "BIG.npy")]
    db: PathBuf,
    /// Query rows, `[m, dim]` npy (see --skip-queries).
    #[arg(long, value_name = "Q.npy")]
    queries: PathBuf,
    /// Leading rows of --queries that are not queries (the base rows of a grown set).
    #[arg(long, default_value_t = 0)]
    skip_queries: usize,
    /// At most this many queries.
    #[arg(long, default_value_t = 1000)]
    max_queries: usize,
    /// Neighbours per query.
    #[arg(long, default_value_t = 25)]
    top_k: usize,
    /// Lists probed, comma-separated.
    #[arg(long, value_delimiter = ',', default_values_t = vec![8usize, 16, 32, 64])]
    nprobe: Vec<usize>,
    /// Lists of the index (default: 2 sqrt(rows)).
    #[arg(long)]
    lists: Option<usize>,
    /// Single queries timed one at a time.
    #[arg(long, default_value_t = 200)]
    single: usize,
    /// Output directory (exact.npz, approximate.ivf, report.json).
    #[arg(long)]
    out: PathBuf,
    /// Reuse DIR/approximate.ivf when it matches the rows (skips the build).
    #[arg(long)]
    reuse_index: bool,
    /// Skip our approximate index (e.g. a run for pgvector only).
    #[arg(long)]
    no_ivf: bool,
    /// Also measure pgvector: a PostgreSQL URL (`scripts/pgvector-server.sh url`).
    #[arg(long, value_name = "URL")]
    pgvector: Option<String>,
    /// The places table of --pgvector (created; replaced when it holds another row count).
    #[arg(long, default_value = "bench_places")]
    pg_table: String,
    /// The pgvector index built on the table.
    #[command(flatten)]
    pg_index: ndt_app::pg_args::PgIndexArgs,
    /// pgvector's hnsw.ef_search values, comma-separated (HNSW).
    #[arg(long, value_delimiter = ',', default_values_t = vec![40u32, 100, 200])]
    ef_search: Vec<u32>,
    /// pgvector's ivfflat.probes values, comma-separated (IVFFlat).
    #[arg(long, value_delimiter = ',', default_values_t = vec![8u32, 16, 32, 64])]
    probes: Vec<u32>,
    /// Concurrent clients of the pgvector load test (0: none).
    #[arg(long, default_value_t = 8)]
    pg_clients: usize,
    /// Seconds of the pgvector load test.
    #[arg(long, default_value_t = 60.0)]
    pg_seconds: f64,
}

/// `(VmHWM, RssAnon)` of this process in MiB.
fn memory_mib() -> (f64, f64) {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let field = |name: &str| {
        status
            .lines()
            .find(|l| l.starts_with(name))
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|v| v.parse::<f64>().ok())
            .map_or(f64::NAN, |kb| kb / 1024.0)
    };
    (field("VmHWM:"), field("RssAnon:"))
}

/// Median and the `p` quantile of `v` (sorted here; not empty).
pub(super) fn p50_and(v: &mut [f64], p: f64) -> (f64, f64) {
    v.sort_by(f64::total_cmp);
    let at = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    (at(0.5), at(p))
}

/// Recall@1 and recall@k of `got` against the exact `truth` (`got`'s distances exact too).
pub(super) fn recall(got: &[Vec<Neighbour>], truth: &[Vec<Neighbour>]) -> (f64, f64) {
    let (mut one, mut found, mut total) = (0usize, 0usize, 0usize);
    for (g, t) in got.iter().zip(truth) {
        if let (Some(a), Some(b)) = (g.first(), t.first()) {
            one += usize::from(a.squared_distance <= b.squared_distance);
        }
        // A returned row within the exact k-th distance is one of the exact top k (or tied
        // with its last): the distances are exact on both sides.
        let kth = t.last().map_or(f64::INFINITY, |n| n.squared_distance);
        found += g.iter().filter(|n| n.squared_distance <= kth).count();
        total += t.len();
    }
    let m = truth.len().max(1) as f64;
    (one as f64 / m, found as f64 / total.max(1) as f64)
}

/// The ground truth written into `--out`.
const EXACT_FILE: &str = "exact.npz";
/// The report written into `--out`.
const REPORT_FILE: &str = "report.json";

pub fn run(args: Args) -> Result<()> {
    // The files written into --out must not be the rows or the queries.
    let outputs = [
        args.out.join(EXACT_FILE),
        args.out.join(REPORT_FILE),
        args.out.join(ndt_index::IVF_FILE),
    ];
    ndt_fs::refuse_overwrite(
        &outputs.each_ref().map(|p| ndt_fs::Output::File(p)),
        &[("--db", &args.db), ("--queries", &args.queries)],
    )?;
    let [truth_path, _, ivf_path] = outputs;
    for (name, p) in [("--db", &args.db), ("--queries", &args.queries)] {
        if !p.is_file() {
            bail!("{name} {}: no such file", p.display());
        }
    }
    std::fs::create_dir_all(&args.out)?;
    let db = Descriptors::read_npy(&args.db)?;
    let all_q = Descriptors::read_npy(&args.queries)?;
    if all_q.dim() != db.dim() {
        bail!("queries of dimension {} vs db {}", all_q.dim(), db.dim());
    }
    let dim = db.dim();
    let end = (args.skip_queries + args.max_queries).min(all_q.rows());
    if end <= args.skip_queries {
        bail!("no query rows after --skip-queries {}", args.skip_queries);
    }
    let q = Descriptors::from_vec(
        all_q.as_slice()[args.skip_queries * dim..end * dim].to_vec(),
        dim,
        "queries",
    )?;
    let m = q.rows();
    let k = args.top_k;
    let cpu = ndt_cpu::describe();
    eprintln!(
        "bench-approximate: {} rows x {dim}, {m} queries, top {k}; {cpu}",
        db.rows()
    );

    // Exact: build (the 8-bit copy), batch, single queries.
    let t = Instant::now();
    let exact = ExactIndex::new(db.as_slice(), dim)?;
    let exact_build_s = t.elapsed().as_secs_f64();
    let exact_bytes = exact.quantised().bytes();
    let t = Instant::now();
    let truth = exact.search(q.as_slice(), k)?;
    let exact_batch_s = t.elapsed().as_secs_f64();
    SearchResults::new(truth.clone(), k)?.write_npz(&truth_path)?;
    let singles = args.single.min(m);
    let mut lat = Vec::with_capacity(singles);
    for i in 0..singles {
        let t = Instant::now();
        let _ = exact.search(q.row(i), k)?;
        lat.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let (e50, e90) = p50_and(&mut lat, 0.9);
    drop(exact);
    let mut rows = vec![json!({
        "method": "exact", "build_s": exact_build_s, "index_mb": exact_bytes as f64 / 1e6,
        "recall_at_1": 1.0, "recall_at_k": 1.0, "batch_ms_per_query": exact_batch_s * 1e3 / m as f64,
        "single_ms_p50": e50, "single_ms_p90": e90,
    })];
    eprintln!(
        "exact: batch {:.3} ms/query, single p50 {e50:.2} ms",
        exact_batch_s * 1e3 / m as f64
    );

    // Approximate.
    let config = IvfConfig {
        lists: args.lists,
        ..IvfConfig::default()
    };
    if args.no_ivf {
        return finish(&args, &db, &q, &truth, rows, m, k, &cpu);
    }
    let reused = args.reuse_index && ivf_path.is_file();
    let t = Instant::now();
    let index = if reused {
        IvfIndex::open(&ivf_path, &db)?
    } else {
        let mut last = Instant::now();
        let built = IvfIndex::build(&db, &config, &mut |stage| {
            if last.elapsed().as_secs_f64() > 10.0 {
                last = Instant::now();
                eprintln!("build: {stage:?} ({:.0} s)", t.elapsed().as_secs_f64());
            }
        })?;
        built.save(&ivf_path)?;
        built
    };
    let build_s = t.elapsed().as_secs_f64();
    let (hwm_build, _) = memory_mib();
    eprintln!(
        "approximate: {} lists, {:.1} MB, {} in {build_s:.1} s (VmHWM {hwm_build:.0} MiB)",
        index.lists(),
        index.bytes() as f64 / 1e6,
        if reused { "opened" } else { "built" }
    );
    for &nprobe in &args.nprobe {
        let p = IvfParams { nprobe };
        let t = Instant::now();
        let got = index.search(&db, &q, k, p)?;
        let batch_s = t.elapsed().as_secs_f64();
        let (r1, rk) = recall(&got, &truth);
        let mut lat = Vec::with_capacity(singles);
        for i in 0..singles {
            let one = Descriptors::from_vec(q.row(i).to_vec(), dim, "query")?;
            let t = Instant::now();
            let _ = index.search(&db, &one, k, p)?;
            lat.push(t.elapsed().as_secs_f64() * 1e3);
        }
        let (a50, a90) = p50_and(&mut lat, 0.9);
        eprintln!(
            "nprobe {nprobe}: recall@1 {r1:.4}, recall@{k} {rk:.4}, batch {:.3} ms/query, single p50 {a50:.2} ms",
            batch_s * 1e3 / m as f64
        );
        rows.push(json!({
            "method": "ours IVF", "lists": index.lists(), "nprobe": nprobe,
            "build_s": if reused { serde_json::Value::Null } else { json!(build_s) },
            "index_mb": index.bytes() as f64 / 1e6, "recall_at_1": r1, "recall_at_k": rk,
            "batch_ms_per_query": batch_s * 1e3 / m as f64, "single_ms_p50": a50, "single_ms_p90": a90,
        }));
    }
    drop(index);
    finish(&args, &db, &q, &truth, rows, m, k, &cpu)
}

/// The pgvector rows (with `--pgvector`), then the report and the table.
#[allow(clippy::too_many_arguments)]
fn finish(
    args: &Args,
    db: &Descriptors,
    q: &Descriptors,
    truth: &[Vec<Neighbour>],
    mut rows: Vec<serde_json::Value>,
    m: usize,
    k: usize,
    cpu: &str,
) -> Result<()> {
    let dim = db.dim();
    if let Some(url) = &args.pgvector {
        let index = args.pg_index.index()?;
        let bench = super::bench_pgvector::PgBench {
            url,
            table: &args.pg_table,
            index,
            widths: match index {
                ndt_mapdb::PgIndex::Hnsw { .. } => &args.ef_search,
                ndt_mapdb::PgIndex::IvfFlat { .. } => &args.probes,
            },
            clients: args.pg_clients,
            seconds: args.pg_seconds,
        };
        rows.extend(super::bench_pgvector::run(&bench, db, q, truth, k)?);
    }
    let (hwm, anon) = memory_mib();
    let report = json!({
        "rows": db.rows(), "dim": dim, "queries": m, "top_k": k, "cpu": cpu,
        "threads": rayon::current_num_threads(), "vm_hwm_mib": hwm, "rss_anon_mib": anon,
        "results": rows,
    });
    ndt_fs::write(
        &args.out.join(REPORT_FILE),
        serde_json::to_string_pretty(&report)?.as_bytes(),
    )?;
    println!(
        "| method | lists | nprobe / ef_search | recall@1 | recall@{k} | single p50 / p90 ms | batch ms/query | index MB | build s |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for r in report["results"].as_array().into_iter().flatten() {
        let f = |key: &str, d: usize| {
            r[key]
                .as_f64()
                .map_or("-".to_string(), |v| format!("{v:.d$}"))
        };
        println!(
            "| {} | {} | {} | {} | {} | {} / {} | {} | {} | {} |",
            r["method"].as_str().unwrap_or("?"),
            r["lists"].as_u64().map_or("-".into(), |v| v.to_string()),
            r["nprobe"]
                .as_u64()
                .or(r["ef_search"].as_u64())
                .or(r["probes"].as_u64())
                .map_or("-".into(), |v| v.to_string()),
            f("recall_at_1", 4),
            f("recall_at_k", 4),
            f("single_ms_p50", 2),
            f("single_ms_p90", 2),
            f("batch_ms_per_query", 3),
            f("index_mb", 0),
            f("build_s", 1),
        );
    }
    eprintln!("peak RSS {hwm:.0} MiB, anonymous RSS {anon:.0} MiB at the end");
    Ok(())
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        args: super::Args,
    }

    /// An input named like one of the files written into --out is refused before anything
    /// is read or written, and stays as it was.
    #[test]
    fn outputs_never_overwrite_the_inputs() -> anyhow::Result<()> {
        let dir = tempfile::tempdir()?;
        let queries = dir.path().join("q.npy");
        ndt_index::Descriptors::from_vec(vec![0.5; 16], 8, "q")?.write_npy(&queries)?;
        let before = std::fs::read(&queries)?;
        for name in [super::EXACT_FILE, super::REPORT_FILE, ndt_index::IVF_FILE] {
            let db = dir.path().join(name);
            std::fs::copy(&queries, &db)?;
            let cli = Cli::try_parse_from([
                "bench-approximate".as_ref(),
                "--db".as_ref(),
                db.as_os_str(),
                "--queries".as_ref(),
                queries.as_os_str(),
                "--out".as_ref(),
                dir.path().as_os_str(),
            ])?;
            let err = super::run(cli.args).expect_err("an output is the --db file");
            assert!(
                err.to_string().contains("refusing to write over an input"),
                "{err}"
            );
            assert_eq!(std::fs::read(&db)?, before, "{name} was written");
        }
        Ok(())
    }
}
