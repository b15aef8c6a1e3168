//! `cargo xtask grow-descriptors`: a benchmark-sized descriptor set grown from real descriptors
//! (`ndt_index::grow_npy`), for timing indexes at 10^6-10^7 rows on this model's distance
//! distribution.
//!
//! ```text
//! cargo xtask grow-descriptors --base BASE.npy --rows 1000000 --out big.npy [--neighbours 8] [--seed 0]
//! ```
//!
//! BASE: real descriptors, e.g. every benchmark cloud of the demo described by the committed
//! model: `cargo xtask demo`, then `ndt describe --weights data/models/small.safetensors
//! out/demo/prepared/cells -o base.npy`. Prints the report as JSON on stdout, with the nearest-
//! neighbour distance percentiles of the base rows and of up to 500 grown rows (by exact search
//! over the whole grown set, when it has at most `--check-rows` rows).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Result, bail};
use ndt_index::{Descriptors, ExactIndex, GrowConfig, deciles_10_50_90};

/// Arguments of `cargo xtask grow-descriptors`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Real descriptors to grow from, `[n, dim]` npy.
    #[arg(long, value_name = "BASE.npy")]
    base: PathBuf,
    /// Rows of the grown set.
    #[arg(long, value_name = "N")]
    rows: usize,
    /// The grown set, `<f4` npy (written atomically).
    #[arg(long, value_name = "FILE.npy")]
    out: PathBuf,
    /// Each new row lies between a base row and one of this many nearest base rows.
    #[arg(long, default_value_t = 8)]
    neighbours: usize,
    /// Seed of every random choice.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Check the grown set's nearest-neighbour distances when it has at most this many rows.
    #[arg(long, default_value_t = 2_000_000)]
    check_rows: usize,
}

pub fn run(args: Args) -> Result<()> {
    ndt_fs::refuse_overwrite(
        &[ndt_fs::Output::File(&args.out)],
        &[("--base", &args.base)],
    )?;
    if !args.base.is_file() {
        bail!("{}: no such file", args.base.display());
    }
    let base = Descriptors::read_npy(&args.base)?;
    let cfg = GrowConfig {
        rows: args.rows,
        neighbours: args.neighbours,
        seed: args.seed,
    };
    let t = Instant::now();
    let step = (args.rows / 10).max(1);
    let mut last = 0;
    let report = ndt_index::grow_npy(&base, &cfg, &args.out, &mut |done| {
        if done / step > last / step || done == args.rows {
            last = done;
            eprintln!("grow-descriptors: {done} / {} rows", args.rows);
        }
    })?;
    let grow_s = t.elapsed().as_secs_f64();
    let grown_check = if args.rows <= args.check_rows && args.rows > report.base_rows {
        let grown = Descriptors::read_npy(&args.out)?;
        let picks: Vec<usize> = (report.base_rows..args.rows)
            .step_by(((args.rows - report.base_rows) / 500).max(1))
            .take(500)
            .collect();
        let mut q = Vec::with_capacity(picks.len() * grown.dim());
        for &i in &picks {
            q.extend_from_slice(grown.row(i));
        }
        let hits = ExactIndex::new(grown.as_slice(), grown.dim())?.search(&q, 2)?;
        let nn: Vec<f64> = picks
            .iter()
            .zip(&hits)
            .filter_map(|(&i, h)| h.iter().find(|n| n.index != i).map(|n| n.distance()))
            .collect();
        Some(deciles_10_50_90(&nn))
    } else {
        None
    };
    println!(
        "{}",
        serde_json::to_string_pretty(&serde_json::json!({
            "report": report,
            "grown_nn_quantiles_10_50_90": grown_check,
            "seconds": grow_s,
            "out": args.out,
        }))?
    );
    Ok(())
}
