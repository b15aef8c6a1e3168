//! Table II (the ablations of `method.md` section 3) as markdown, beside the paper's values.

use crate::RecallResults;
use crate::report::PaperRow;

/// The paper's Table II (Oxford, average recall %): -P (means only), -C (covariances only),
/// -noT (no T-Net) and the full model.
pub const PAPER_TABLE_II: [PaperRow; 4] = [
    PaperRow {
        name: "-P",
        recall_at_1: 75.93,
        recall_at_1_percent: 87.89,
    },
    PaperRow {
        name: "-C",
        recall_at_1: 86.88,
        recall_at_1_percent: 94.45,
    },
    PaperRow {
        name: "-noT",
        recall_at_1: 91.82,
        recall_at_1_percent: 96.60,
    },
    PaperRow {
        name: "full",
        recall_at_1: 93.80,
        recall_at_1_percent: 97.65,
    },
];

/// Table II as markdown: one row per variant of [`PAPER_TABLE_II`] (in its order), ours beside
/// the paper's; `ours` pairs a variant name (`-P`, `-C`, `-noT`, `full`) with its results, and a
/// variant without results shows `-`.
pub fn table_ii_markdown(ours: &[(&str, &RecallResults)]) -> String {
    let mut s = String::from(
        "| Variant | AR@1 (ours) | AR@1% (ours) | AR@1 (paper) | AR@1% (paper) |\n\
         |---|---|---|---|---|\n",
    );
    for paper in PAPER_TABLE_II {
        let (r1, r1p) = match ours.iter().find(|(n, _)| *n == paper.name) {
            Some((_, r)) => (
                format!("{:.2}", r.average_recall_at_1()),
                format!("{:.2}", r.average_recall_at_1_percent),
            ),
            None => ("-".to_string(), "-".to_string()),
        };
        s.push_str(&format!(
            "| {} | {r1} | {r1p} | {:.2} | {:.2} |\n",
            paper.name, paper.recall_at_1, paper.recall_at_1_percent
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_follow_the_paper_order_and_mark_missing_variants() {
        let r = RecallResults {
            average_recall_at_n: vec![50.0; 25],
            average_recall_at_1_percent: 60.5,
            average_top1_similarity: 0.0,
            pairs: Vec::new(),
        };
        let md = table_ii_markdown(&[("full", &r)]);
        let lines: Vec<&str> = md.lines().collect();
        assert_eq!(lines.len(), 6);
        assert_eq!(lines[2], "| -P | - | - | 75.93 | 87.89 |");
        assert_eq!(lines[5], "| full | 50.00 | 60.50 | 93.80 | 97.65 |");
    }
}
