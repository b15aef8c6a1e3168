//! Loop-closure candidates and their scoring: for each submap of a sequence, the nearest
//! earlier submaps in descriptor space outside a temporal exclusion window, and
//! precision / recall / max-F1 over descriptor-distance thresholds against ground-truth
//! positions.
//!
//! Protocol (as in Scan Context / OverlapNet evaluations): submap `i` is a query if some earlier
//! submap `j` is outside the window (`key[i] - key[j] > window`, keys being times in seconds or
//! scan indices). Its best candidate (rank 1) is predicted a loop at threshold `t` when its
//! descriptor distance is `<= t`; it is a true loop when the two positions are within
//! `gt_radius_m`. Precision = TP / predicted (1 when nothing is predicted), recall = TP /
//! queries that have at least one true loop among their allowed submaps, F1 = 2PR / (P + R)
//! (0 when both are 0). Thresholds are every distinct best-candidate distance, so the maximum
//! F1 is exact.

use serde::Serialize;

use crate::EvalError;

/// One candidate pair: `query` and an earlier `candidate` (submap indices).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LoopCandidate {
    /// The later submap.
    pub query: usize,
    /// The earlier submap.
    pub candidate: usize,
    /// 1-based rank among the query's candidates.
    pub rank: usize,
    /// Euclidean descriptor distance.
    pub distance: f32,
}

/// For every submap with earlier submaps outside the window, its `top_k` nearest earlier
/// submaps (Euclidean distance, ties broken by the lower index), allowed when
/// `keys[query] - keys[candidate] > window`. `descriptors`: `[n, dim]` row-major; `keys`:
/// `[n]`, non-decreasing (times in seconds or scan indices). Result: by query, then rank.
pub fn loop_candidates(
    descriptors: &[f32],
    dim: usize,
    keys: &[f64],
    window: f64,
    top_k: usize,
) -> Result<Vec<LoopCandidate>, EvalError> {
    let n = keys.len();
    if dim == 0 || descriptors.len() != n * dim {
        return Err(EvalError::Mismatch(format!(
            "loop closure: {} descriptor values for {n} submaps of dimension {dim}",
            descriptors.len()
        )));
    }
    if top_k == 0 {
        return Err(EvalError::Mismatch(
            "loop closure: top-k must be at least 1".into(),
        ));
    }
    if keys.windows(2).any(|w| w[1] < w[0]) || keys.iter().any(|k| !k.is_finite()) {
        return Err(EvalError::Mismatch(
            "loop closure: submap times/indices must be finite and non-decreasing".into(),
        ));
    }
    let row = |i: usize| &descriptors[i * dim..(i + 1) * dim];
    let mut out = Vec::new();
    for i in 0..n {
        let q = row(i);
        let mut scored: Vec<(f32, usize)> = (0..i)
            .take_while(|&j| keys[i] - keys[j] > window)
            .map(|j| {
                let d2: f32 = q.iter().zip(row(j)).map(|(a, b)| (a - b) * (a - b)).sum();
                (d2.sqrt(), j)
            })
            .collect();
        scored.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        out.extend(
            scored
                .iter()
                .take(top_k)
                .enumerate()
                .map(|(r, &(distance, j))| LoopCandidate {
                    query: i,
                    candidate: j,
                    rank: r + 1,
                    distance,
                }),
        );
    }
    Ok(out)
}

/// Precision and recall at one descriptor-distance threshold.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PrPoint {
    /// Descriptor-distance threshold (a pair is predicted a loop if its distance is `<=` it).
    pub threshold: f32,
    /// TP / predicted, in [0, 1] (1 when nothing is predicted).
    pub precision: f64,
    /// TP / queries with a true loop, in [0, 1] (0 when there is none).
    pub recall: f64,
    /// Harmonic mean of precision and recall (0 when both are 0).
    pub f1: f64,
}

/// The precision/recall curve of the best candidates and its maximum F1.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LoopMetrics {
    /// Queries scored (submaps with at least one allowed earlier submap).
    pub queries: usize,
    /// Queries with at least one true loop among their allowed submaps.
    pub positives: usize,
    /// One point per distinct best-candidate distance, increasing threshold.
    pub curve: Vec<PrPoint>,
    /// The point of maximum F1 (the first one on ties); None without queries.
    pub max_f1: Option<PrPoint>,
}

/// One query for [`pr_curve`]: its best candidate's distance, whether that candidate is a true
/// loop, and whether the query has any true loop among its allowed submaps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScoredQuery {
    /// Descriptor distance of the best candidate.
    pub distance: f32,
    /// The best candidate is within the ground-truth radius.
    pub correct: bool,
    /// Some allowed earlier submap is within the ground-truth radius.
    pub has_loop: bool,
}

fn f1(p: f64, r: f64) -> f64 {
    if p + r > 0.0 {
        2.0 * p * r / (p + r)
    } else {
        0.0
    }
}

/// Precision/recall at every distinct distance of `queries` and the maximum F1.
pub fn pr_curve(queries: &[ScoredQuery]) -> LoopMetrics {
    let positives = queries.iter().filter(|q| q.has_loop).count();
    let mut sorted: Vec<ScoredQuery> = queries.to_vec();
    sorted.sort_by(|a, b| a.distance.total_cmp(&b.distance));
    let mut curve = Vec::new();
    let (mut tp, mut predicted) = (0usize, 0usize);
    let mut i = 0;
    while i < sorted.len() {
        let t = sorted[i].distance;
        while i < sorted.len() && sorted[i].distance <= t {
            predicted += 1;
            // A correct candidate implies the query has a loop; count it only then.
            if sorted[i].correct && sorted[i].has_loop {
                tp += 1;
            }
            i += 1;
        }
        let precision = tp as f64 / predicted as f64;
        let recall = if positives > 0 {
            tp as f64 / positives as f64
        } else {
            0.0
        };
        curve.push(PrPoint {
            threshold: t,
            precision,
            recall,
            f1: f1(precision, recall),
        });
    }
    let max_f1 = curve
        .iter()
        .copied()
        .fold(None, |best: Option<PrPoint>, p| match best {
            Some(b) if b.f1 >= p.f1 => Some(b),
            _ => Some(p),
        });
    LoopMetrics {
        queries: queries.len(),
        positives,
        curve,
        max_f1,
    }
}

/// Scores the rank-1 candidates of [`loop_candidates`] against ground-truth submap positions
/// (`[n]` metres, any common frame): builds the [`ScoredQuery`] list and calls [`pr_curve`].
pub fn loop_metrics(
    candidates: &[LoopCandidate],
    positions_m: &[[f64; 3]],
    keys: &[f64],
    window: f64,
    gt_radius_m: f64,
) -> Result<LoopMetrics, EvalError> {
    if positions_m.len() != keys.len() {
        return Err(EvalError::Mismatch(format!(
            "loop closure: {} positions for {} submaps",
            positions_m.len(),
            keys.len()
        )));
    }
    if !(gt_radius_m.is_finite() && gt_radius_m >= 0.0) {
        return Err(EvalError::Mismatch(format!(
            "loop closure: ground-truth radius {gt_radius_m} must be finite and >= 0"
        )));
    }
    let near = |a: usize, b: usize| {
        let (p, q) = (positions_m[a], positions_m[b]);
        let d2: f64 = (0..3).map(|k| (p[k] - q[k]) * (p[k] - q[k])).sum();
        d2.sqrt() <= gt_radius_m
    };
    let mut queries = Vec::new();
    for c in candidates.iter().filter(|c| c.rank == 1) {
        if c.query >= keys.len() || c.candidate >= c.query {
            return Err(EvalError::Mismatch(format!(
                "loop closure: candidate pair ({}, {}) outside the {} submaps",
                c.query,
                c.candidate,
                keys.len()
            )));
        }
        let has_loop = (0..c.query)
            .take_while(|&j| keys[c.query] - keys[j] > window)
            .any(|j| near(c.query, j));
        queries.push(ScoredQuery {
            distance: c.distance,
            correct: near(c.query, c.candidate),
            has_loop,
        });
    }
    Ok(pr_curve(&queries))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn q(distance: f32, correct: bool, has_loop: bool) -> ScoredQuery {
        ScoredQuery {
            distance,
            correct,
            has_loop,
        }
    }

    #[test]
    fn max_f1_of_a_hand_made_case() {
        // Sorted: 0.1 T, 0.2 F, 0.3 T, 0.4 F(no loop), 0.5 F(has loop). Positives: 3.
        let m = pr_curve(&[
            q(0.3, true, true),
            q(0.1, true, true),
            q(0.5, false, true),
            q(0.2, false, false),
            q(0.4, false, false),
        ]);
        assert_eq!(m.positives, 3);
        assert_eq!(m.queries, 5);
        let pr: Vec<(f64, f64)> = m.curve.iter().map(|p| (p.precision, p.recall)).collect();
        let expect = [
            (1.0, 1.0 / 3.0),
            (0.5, 1.0 / 3.0),
            (2.0 / 3.0, 2.0 / 3.0),
            (0.5, 2.0 / 3.0),
            (0.4, 2.0 / 3.0),
        ];
        for (a, b) in pr.iter().zip(expect) {
            assert!(
                (a.0 - b.0).abs() < 1e-12 && (a.1 - b.1).abs() < 1e-12,
                "{pr:?}"
            );
        }
        let best = m.max_f1.expect("queries");
        // F1 at t = 0.3: P = R = 2/3.
        assert!((best.f1 - 2.0 / 3.0).abs() < 1e-12, "{best:?}");
        assert_eq!(best.threshold, 0.3);
    }

    #[test]
    fn ties_share_one_threshold_and_empty_is_none() {
        let m = pr_curve(&[q(0.2, true, true), q(0.2, false, true)]);
        assert_eq!(m.curve.len(), 1);
        assert_eq!((m.curve[0].precision, m.curve[0].recall), (0.5, 0.5));
        assert!(pr_curve(&[]).max_f1.is_none());
    }

    #[test]
    fn candidates_respect_the_window_and_rank_by_distance() -> Result<(), EvalError> {
        // 1-d descriptors; keys are seconds.
        let d = [0.0, 5.0, 1.0, 0.9, 4.8];
        let keys = [0.0, 10.0, 20.0, 30.0, 40.0];
        let c = loop_candidates(&d, 1, &keys, 15.0, 2)?;
        for x in &c {
            assert!(keys[x.query] - keys[x.candidate] > 15.0);
        }
        let pairs: Vec<(usize, usize, usize)> =
            c.iter().map(|x| (x.query, x.candidate, x.rank)).collect();
        // Query 2 may use 0; 3 may use 0, 1; 4 may use 0, 1, 2.
        assert_eq!(
            pairs,
            vec![(2, 0, 1), (3, 0, 1), (3, 1, 2), (4, 1, 1), (4, 2, 2)]
        );
        assert!((c[3].distance - 0.2).abs() < 1e-6);
        let pos = [
            [0.0; 3],
            [100.0, 0.0, 0.0],
            [50.0, 0.0, 0.0],
            [2.0, 0.0, 0.0],
            [99.0, 0.0, 0.0],
        ];
        let m = loop_metrics(&c, &pos, &keys, 15.0, 5.0)?;
        // Queries 2, 3, 4; true loops: 3 -> 0, 4 -> 1; both rank-1 candidates correct.
        assert_eq!((m.queries, m.positives), (3, 2));
        let best = m.max_f1.expect("queries");
        assert_eq!((best.precision, best.recall), (1.0, 1.0));
        assert!(loop_candidates(&d, 2, &keys, 15.0, 1).is_err());
        Ok(())
    }
}
