//! The Oxford evaluation protocol (`oxford.md` section 4, PointNetVLAD's `evaluate.py`),
//! reproduced operation by operation; [`evaluate`]'s doc lists the operations.

use ndt_index::search_exact;
use ndt_places::EvalSets;

use crate::numpy_sum::pairwise_sum;
use crate::{EvalError, RunDescriptors};

/// Results kept per query (`Recall@1..25`).
pub const NUM_NEIGHBOURS: usize = 25;

/// What happened to one query of a pair.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum QueryOutcome {
    /// No true neighbour in the database run: not evaluated.
    Skipped,
    /// No true neighbour among the 25 results.
    Miss,
    /// First true neighbour at this rank (1-based, 1..=25).
    Hit(u8),
}

/// The result of one (database run, query run) pair.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PairResult {
    /// Database run `m`.
    pub database_run: usize,
    /// Query run `n`.
    pub query_run: usize,
    /// Queries evaluated (with at least one true neighbour in `m`).
    pub evaluated: usize,
    /// The Recall@1% cut-off rank.
    pub threshold: usize,
    /// `Recall@N` for N = 1..=25, percent (empty when `evaluated == 0`).
    pub recall_at_n: Vec<f64>,
    /// Recall@1%, percent (NaN never appears: 0 evaluated gives `None`).
    pub recall_at_1_percent: Option<f64>,
    /// Dot products of the correct top-1 matches, in query order (float32 as numpy).
    pub top1_similarities: Vec<f32>,
    /// Per query of run `n`, in order.
    pub outcomes: Vec<QueryOutcome>,
}

/// The evaluation of a model: every pair and the averages.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RecallResults {
    /// Average `Recall@N`, N = 1..=25, percent.
    pub average_recall_at_n: Vec<f64>,
    /// Average Recall@1%, percent.
    pub average_recall_at_1_percent: f64,
    /// Mean dot product of the correct top-1 matches pooled over pairs (float32 as numpy;
    /// NaN if there is none, as `np.mean([])`).
    pub average_top1_similarity: f32,
    /// Pairs in evaluation order.
    pub pairs: Vec<PairResult>,
}

/// Python 3's `max(round(len / 100.0), 1)`.
pub fn one_percent_threshold(database_len: usize) -> usize {
    ((database_len as f64 / 100.0).round_ties_even() as usize).max(1)
}

/// A float32 dot product as `np.dot` on two float32 vectors computes it for the golden data:
/// accumulated in f32, in index order.
pub fn dot_f32(a: &[f32], b: &[f32]) -> f32 {
    let mut s = 0f32;
    for (&x, &y) in a.iter().zip(b) {
        s += x * y;
    }
    s
}

/// Evaluates one pair (`m` = database run, `n` = query run).
pub fn evaluate_pair(
    sets: &EvalSets,
    descriptors: &RunDescriptors,
    m: usize,
    n: usize,
) -> PairResult {
    let db = &descriptors.database[m];
    let qd = &descriptors.queries[n];
    let dim = db.dim().max(qd.dim());
    let threshold = one_percent_threshold(db.rows());
    let empty: Vec<usize> = Vec::new();
    let truth: Vec<&Vec<usize>> = sets.queries[n]
        .iter()
        .map(|q| q.true_neighbours.get(&m).unwrap_or(&empty))
        .collect();
    let evaluated: Vec<usize> = (0..truth.len()).filter(|&i| !truth[i].is_empty()).collect();
    let mut batch = Vec::with_capacity(evaluated.len() * dim);
    for &i in &evaluated {
        batch.extend_from_slice(qd.row(i));
    }
    let results = if dim == 0 {
        vec![Vec::new(); evaluated.len()]
    } else {
        search_exact(db.as_slice(), &batch, dim, NUM_NEIGHBOURS)
    };
    let mut counts = [0usize; NUM_NEIGHBOURS];
    let mut one_percent = 0usize;
    let mut sims = Vec::new();
    let mut outcomes = vec![QueryOutcome::Skipped; truth.len()];
    for (&i, hits) in evaluated.iter().zip(&results) {
        let t = truth[i];
        outcomes[i] = QueryOutcome::Miss;
        for (j, nb) in hits.iter().enumerate() {
            if t.contains(&nb.index) {
                if j == 0 {
                    sims.push(dot_f32(qd.row(i), db.row(nb.index)));
                }
                counts[j] += 1;
                outcomes[i] = QueryOutcome::Hit((j + 1) as u8);
                break;
            }
        }
        if hits.iter().take(threshold).any(|nb| t.contains(&nb.index)) {
            one_percent += 1;
        }
    }
    let ne = evaluated.len();
    let (recall_at_n, recall_at_1_percent) = if ne == 0 {
        (Vec::new(), None)
    } else {
        let mut cum = 0usize;
        let curve = counts
            .iter()
            .map(|&c| {
                cum += c;
                (cum as f64 / ne as f64) * 100.0
            })
            .collect();
        (curve, Some((one_percent as f64 / ne as f64) * 100.0))
    };
    PairResult {
        database_run: m,
        query_run: n,
        evaluated: ne,
        threshold,
        recall_at_n,
        recall_at_1_percent,
        top1_similarities: sims,
        outcomes,
    }
}

/// Evaluates every ordered pair of runs and averages them, operation by operation as
/// PointNetVLAD's `evaluate.py`:
///
/// - every ordered pair (database run `m`, query run `n`), `m != n`, in the order
///   `for m: for n:`;
/// - queries of run `n` with no true neighbour in `m` are skipped and not counted (a missing key
///   counts as none);
/// - the 25 nearest database descriptors (exact Euclidean, ties by lower index); `recall[j] += 1`
///   for the first rank `j` holding a true neighbour, and when `j == 0` the float32 dot product
///   of the two descriptors is kept as a top-1 similarity;
/// - `Recall@N = (cumsum(recall) / evaluated) * 100` in f64, in that order;
/// - `Recall@1%`: `threshold = max(round(len(db_m) / 100), 1)` with round half to even; a hit if
///   any of the top `threshold` (at most 25) results is a true neighbour;
/// - averages: `Recall@N` = (sum of the pair curves in pair order) / pairs; `Recall@1%` =
///   `np.mean` of the pair values; top-1 similarity = `np.mean` (float32) of all pairs' pooled
///   similarities; both means in numpy's pairwise summation order (`numpy_sum.rs`).
///
/// Two cases make `evaluate.py` fail and are defined here instead: a pair with no evaluated
/// query (Python divides by zero) is reported with `evaluated = 0` and empty curves and left
/// out of the averages; a database with fewer than 25 rows (scikit-learn refuses `k > n`)
/// returns all its rows.
pub fn evaluate(sets: &EvalSets, descriptors: &RunDescriptors) -> Result<RecallResults, EvalError> {
    descriptors.check(sets, "descriptors")?;
    let runs = sets.databases.len();
    let pairs: Vec<(usize, usize)> = (0..runs)
        .flat_map(|m| (0..runs).filter(move |&n| n != m).map(move |n| (m, n)))
        .collect();
    let pairs: Vec<PairResult> = {
        use rayon::prelude::*;
        pairs
            .par_iter()
            .map(|&(m, n)| evaluate_pair(sets, descriptors, m, n))
            .collect()
    };
    Ok(average(pairs))
}

/// The averages over `pairs` (pairs with no evaluated query are left out).
pub fn average(pairs: Vec<PairResult>) -> RecallResults {
    let counted: Vec<&PairResult> = pairs.iter().filter(|p| p.evaluated > 0).collect();
    let mut sum = vec![0f64; NUM_NEIGHBOURS];
    for p in &counted {
        for (s, r) in sum.iter_mut().zip(&p.recall_at_n) {
            *s += r;
        }
    }
    let count = counted.len() as f64;
    let average_recall_at_n = sum.into_iter().map(|s| s / count).collect();
    let opr: Vec<f64> = counted
        .iter()
        .filter_map(|p| p.recall_at_1_percent)
        .collect();
    let average_recall_at_1_percent = pairwise_sum(&opr) / opr.len() as f64;
    let sims: Vec<f32> = pairs
        .iter()
        .flat_map(|p| p.top1_similarities.iter().copied())
        .collect();
    let average_top1_similarity = pairwise_sum(&sims) / sims.len() as f32;
    RecallResults {
        average_recall_at_n,
        average_recall_at_1_percent,
        average_top1_similarity,
        pairs,
    }
}
