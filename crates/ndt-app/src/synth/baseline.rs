//! `--baseline`: prints the recall of the non-learned baselines (`ndt_synth::baseline`) on the
//! benchmark test sets, official protocol.

use std::path::Path;
use std::time::Instant;

use anyhow::Context;

/// Evaluates and prints [`ndt_synth::baseline::evaluate_baselines`] on the benchmark in `out`.
pub(crate) fn baseline(out: &Path) -> anyhow::Result<()> {
    let t0 = Instant::now();
    let report = ndt_synth::baseline::evaluate_baselines(out)
        .with_context(|| format!("evaluating the baselines on {}", out.display()))?;
    println!(
        "baseline: {} runs, {} database submaps, {} queries inside the test regions",
        report.runs, report.database_submaps, report.queries
    );
    for r in &report.recalls {
        println!(
            "baseline {}: average Recall@1 {:.2}%, Recall@1% {:.2}%",
            r.name, r.recall_at_1, r.recall_at_1_percent
        );
    }
    println!("baseline evaluated in {:.1} s", t0.elapsed().as_secs_f64());
    Ok(())
}
