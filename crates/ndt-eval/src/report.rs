//! Results JSON (atomic write, read back) and the Table I markdown (`method.md` section 5).

use std::path::Path;

use crate::{EvalError, RecallResults};

/// A published Table I row: average Recall@1 and Recall@1%, percent.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PaperRow {
    /// Network name.
    pub name: &'static str,
    /// Average Recall@1, percent.
    pub recall_at_1: f64,
    /// Average Recall@1%, percent.
    pub recall_at_1_percent: f64,
}

/// The paper's Table I (Oxford, average recall %), from `method.md` section 5.
pub const PAPER_TABLE_I: [PaperRow; 3] = [
    PaperRow {
        name: "PointNetVLAD",
        recall_at_1: 62.76,
        recall_at_1_percent: 81.01,
    },
    PaperRow {
        name: "LPD-Net",
        recall_at_1: 86.28,
        recall_at_1_percent: 94.92,
    },
    PaperRow {
        name: "NDT-Transformer",
        recall_at_1: 93.80,
        recall_at_1_percent: 97.65,
    },
];

impl RecallResults {
    /// Average Recall@1, percent (NaN if no pair was evaluated).
    pub fn average_recall_at_1(&self) -> f64 {
        self.average_recall_at_n
            .first()
            .copied()
            .unwrap_or(f64::NAN)
    }

    /// Writes the results as pretty JSON, atomically.
    pub fn write_json(&self, path: &Path) -> Result<(), EvalError> {
        let bytes = serde_json::to_vec_pretty(self).map_err(|e| EvalError::Json {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        Ok(ndt_fs::write(path, &bytes)?)
    }

    /// Reads results written by [`RecallResults::write_json`].
    pub fn read_json(path: &Path) -> Result<Self, EvalError> {
        let bytes = std::fs::read(path).map_err(|source| EvalError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        serde_json::from_slice(&bytes).map_err(|e| EvalError::Json {
            path: path.to_path_buf(),
            message: e.to_string(),
        })
    }

    /// A plain-text summary: one line per pair, then the averages.
    pub fn summary(&self) -> String {
        let mut s = String::from("db  query  evaluated  R@1     R@1%\n");
        for p in &self.pairs {
            match (p.recall_at_n.first(), p.recall_at_1_percent) {
                (Some(r1), Some(r1p)) => s.push_str(&format!(
                    "{:<3} {:<6} {:<10} {:<7.2} {:.2}\n",
                    p.database_run, p.query_run, p.evaluated, r1, r1p
                )),
                _ => s.push_str(&format!(
                    "{:<3} {:<6} 0          (no query with a true neighbour: not averaged)\n",
                    p.database_run, p.query_run
                )),
            }
        }
        s.push_str(&format!(
            "average Recall@1 {:.2}  Recall@1% {:.2}  top-1 similarity {:.4}\n",
            self.average_recall_at_1(),
            self.average_recall_at_1_percent,
            self.average_top1_similarity
        ));
        s
    }
}

/// Table I as markdown: the paper's rows, then ours (`name`, results).
pub fn table_i_markdown(ours: &[(&str, &RecallResults)]) -> String {
    let mut s = String::from("| Network | AR@1 | AR@1% |\n|---|---|---|\n");
    for r in PAPER_TABLE_I {
        s.push_str(&format!(
            "| {} (paper) | {:.2} | {:.2} |\n",
            r.name, r.recall_at_1, r.recall_at_1_percent
        ));
    }
    for (name, r) in ours {
        s.push_str(&format!(
            "| {} | {:.2} | {:.2} |\n",
            name,
            r.average_recall_at_1(),
            r.average_recall_at_1_percent
        ));
    }
    s
}
