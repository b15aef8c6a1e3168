//! Which clouds make each training step (`method.md` section 4): per query `P` positives, `N`
//! negatives (the nearest `hard_negatives` in descriptor space once mining is on, the rest
//! random) and one "other negative"; `Q` queries per step. For in-batch losses the plan also
//! holds the 10 m / 50 m relations between all of the step's clouds ([`PairRelations`]).
//!
//! Planning is a pure function of `(config, epoch, step, latent cache)` drawn from counter-based
//! streams ([`super::rng`]), so it can run ahead on the loader thread and after a resume.

use std::collections::BTreeSet;

use rand::Rng;
use rand::seq::{SliceRandom, index};

use super::config::{BatchSampler, TrainConfig};
use super::mining::LatentCache;
use super::rng::{self, Purpose};
use super::smooth_ap::PairMasks;
use super::source::TrainingSource;

/// One query with the clouds it is compared with.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct QueryTuple {
    /// The query.
    pub query: usize,
    /// Sampled positives (`batch.positives_per_query` of them).
    pub positives: Vec<usize>,
    /// Sampled negatives (`batch.negatives_per_query`), hard ones first.
    pub negatives: Vec<usize>,
    /// The other negative: no positive of the query nor of any chosen negative, and none of the
    /// tuple's clouds. `None` when the batch has no other negative.
    pub other_negative: Option<usize>,
}

impl QueryTuple {
    /// The tuple's clouds in batch order: query, positives, negatives, other negative.
    pub fn items(&self) -> Vec<usize> {
        let mut v = Vec::with_capacity(2 + self.positives.len() + self.negatives.len());
        v.push(self.query);
        v.extend_from_slice(&self.positives);
        v.extend_from_slice(&self.negatives);
        v.extend(self.other_negative);
        v
    }
}

/// The queries of one epoch, shuffled, and what was left out.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EpochPlan {
    /// 0-based epoch.
    pub epoch: usize,
    /// The usable queries in this epoch's order.
    pub order: Vec<usize>,
    /// Steps in this epoch (`order.len() / queries_per_step`, capped by `max_steps_per_epoch`).
    pub steps: usize,
    /// Queries skipped for having fewer than `positives_per_query` positives.
    pub skipped_few_positives: usize,
    /// Queries skipped for having fewer than `negatives_per_query` negatives.
    pub skipped_few_negatives: usize,
    /// The `place_pairs` sampler's pairs (cloud, partner) in step order; empty with tuples.
    pub pairs: Vec<(usize, usize)>,
}

/// The tuples of one step.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StepPlan {
    /// 0-based epoch.
    pub epoch: usize,
    /// 0-based step within the epoch.
    pub step: usize,
    /// The query tuples (normally `queries_per_step`).
    pub tuples: Vec<QueryTuple>,
    /// Tuples dropped because no other negative exists.
    pub dropped_no_other_negative: usize,
    /// Hard negatives used in this step (0 before mining starts).
    pub hard_negatives: usize,
    /// How every cloud of the step relates to every other, for in-batch losses (`None` for the
    /// tuple losses).
    pub relations: Option<PairRelations>,
}

/// How the `n` clouds of a step relate: `labels[i * n + j]` is 1 when cloud `j` is a positive
/// of cloud `i` (within the positive radius), -1 when a negative (beyond the negative radius),
/// 0 otherwise (`i == j`, the same cloud twice, or between the radii).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PairRelations {
    /// Clouds in the step.
    pub n: usize,
    /// Row-major `[n, n]` labels.
    pub labels: Vec<i8>,
}

impl PairRelations {
    /// The relations of `items` (training-set indices, batch order) from the dataset
    /// (`n^2` [`TrainingSource::is_negative`] queries).
    pub fn from_source(source: &dyn TrainingSource, items: &[usize]) -> Self {
        let n = items.len();
        let mut labels = vec![0i8; n * n];
        for (i, &a) in items.iter().enumerate() {
            let positives: BTreeSet<usize> = source.positives(a).iter().copied().collect();
            for (j, &b) in items.iter().enumerate() {
                if a == b {
                    continue;
                }
                labels[i * n + j] = if positives.contains(&b) {
                    1
                } else if source.is_negative(a, b) {
                    -1
                } else {
                    0
                };
            }
        }
        Self { n, labels }
    }

    /// `n` clouds as consecutive pairs (`2k`, `2k + 1`) of one place each, every other pair a
    /// negative: the layout of a step of queries with one positive each, for timing and tests.
    pub fn consecutive_pairs(n: usize) -> Self {
        let mut labels = vec![0i8; n * n];
        for i in 0..n {
            for j in 0..n {
                if i != j {
                    labels[i * n + j] = if i / 2 == j / 2 { 1 } else { -1 };
                }
            }
        }
        Self { n, labels }
    }

    /// The relations as Smooth-AP's pair masks (label 1 = positive, -1 = negative).
    pub fn pair_masks(&self) -> PairMasks {
        PairMasks {
            n: self.n,
            positives: self.labels.iter().map(|&l| l == 1).collect(),
            negatives: self.labels.iter().map(|&l| l == -1).collect(),
        }
    }

    /// The label of the pair `(i, j)`.
    pub fn label(&self, i: usize, j: usize) -> i8 {
        self.labels[i * self.n + j]
    }
}

impl StepPlan {
    /// Every cloud of the step in batch order (`tuples` concatenated).
    pub fn items(&self) -> Vec<usize> {
        self.tuples.iter().flat_map(QueryTuple::items).collect()
    }
}

/// The shuffled usable queries of `epoch` (and, with the `place_pairs` sampler, its pairs).
pub fn plan_epoch(source: &dyn TrainingSource, config: &TrainConfig, epoch: usize) -> EpochPlan {
    if config.batch.sampler == BatchSampler::PlacePairs {
        return plan_pairs_epoch(source, config, epoch);
    }
    let b = &config.batch;
    let mut order = Vec::with_capacity(source.len());
    let (mut few_pos, mut few_neg) = (0, 0);
    for item in 0..source.len() {
        if source.positives(item).len() < b.positives_per_query {
            few_pos += 1;
        } else if source.negative_count(item) < b.negatives_per_query {
            few_neg += 1;
        } else {
            order.push(item);
        }
    }
    let mut rng = rng::stream(config.seed, Purpose::EpochOrder, epoch, 0, 0);
    order.shuffle(&mut rng);
    let mut steps = order.len() / b.queries_per_step;
    if let Some(max) = config.max_steps_per_epoch {
        steps = steps.min(max);
    }
    EpochPlan {
        epoch,
        order,
        steps,
        skipped_few_positives: few_pos,
        skipped_few_negatives: few_neg,
        pairs: Vec::new(),
    }
}

/// The `place_pairs` epoch ([`BatchSampler::PlacePairs`]): the clouds with a positive,
/// shuffled; each cloud not yet used takes a random unused positive as its partner (any
/// positive when every one is used), both become used; `queries_per_step` pairs per step.
fn plan_pairs_epoch(source: &dyn TrainingSource, config: &TrainConfig, epoch: usize) -> EpochPlan {
    let mut order: Vec<usize> = (0..source.len())
        .filter(|&i| !source.positives(i).is_empty())
        .collect();
    let few_pos = source.len() - order.len();
    let mut rng = rng::stream(config.seed, Purpose::EpochOrder, epoch, 0, 0);
    order.shuffle(&mut rng);
    let mut used = vec![false; source.len()];
    let mut pairs = Vec::with_capacity(order.len() / 2 + 1);
    for &a in &order {
        if used[a] {
            continue;
        }
        used[a] = true;
        let positives = source.positives(a);
        let unused: Vec<usize> = positives
            .iter()
            .copied()
            .filter(|&p| p < used.len() && !used[p])
            .collect();
        let partner = if unused.is_empty() {
            positives[rng.random_range(0..positives.len())]
        } else {
            unused[rng.random_range(0..unused.len())]
        };
        if let Some(u) = used.get_mut(partner) {
            *u = true;
        }
        pairs.push((a, partner));
    }
    let q = config.batch.queries_per_step.max(1);
    let mut steps = pairs.len() / q;
    if let Some(max) = config.max_steps_per_epoch {
        steps = steps.min(max);
    }
    EpochPlan {
        epoch,
        order: pairs.iter().map(|&(a, _)| a).collect(),
        steps,
        skipped_few_positives: few_pos,
        skipped_few_negatives: 0,
        pairs,
    }
}

/// The tuples of `step` of `epoch`; `cache` is the latent cache when mining is active.
pub fn plan_step(
    source: &dyn TrainingSource,
    config: &TrainConfig,
    epoch: &EpochPlan,
    step: usize,
    cache: Option<&LatentCache>,
) -> StepPlan {
    let q = config.batch.queries_per_step;
    let queries = &epoch.order[step * q..(step + 1) * q];
    let mut plan = StepPlan {
        epoch: epoch.epoch,
        step,
        tuples: Vec::with_capacity(q),
        dropped_no_other_negative: 0,
        hard_negatives: 0,
        relations: None,
    };
    if config.batch.sampler == BatchSampler::PlacePairs {
        plan.tuples = epoch.pairs[step * q..(step + 1) * q]
            .iter()
            .map(|&(a, b)| QueryTuple {
                query: a,
                positives: vec![b],
                negatives: Vec::new(),
                other_negative: None,
            })
            .collect();
        plan.relations = Some(PairRelations::from_source(source, &plan.items()));
        return plan;
    }
    for (slot, &query) in queries.iter().enumerate() {
        let mut rng = rng::stream(config.seed, Purpose::Tuple, epoch.epoch, step, slot);
        let (tuple, hard) = plan_tuple(source, config, query, cache, &mut rng);
        match tuple {
            Some(t) => {
                plan.hard_negatives += hard;
                plan.tuples.push(t);
            }
            None => plan.dropped_no_other_negative += 1,
        }
    }
    if config.loss.kind.in_batch() {
        plan.relations = Some(PairRelations::from_source(source, &plan.items()));
    }
    plan
}

/// `k` distinct elements of `from`, in random order.
fn sample<R: Rng>(rng: &mut R, from: &[usize], k: usize) -> Vec<usize> {
    index::sample(rng, from.len(), k.min(from.len()))
        .into_iter()
        .map(|i| from[i])
        .collect()
}

fn plan_tuple<R: Rng>(
    source: &dyn TrainingSource,
    config: &TrainConfig,
    query: usize,
    cache: Option<&LatentCache>,
    rng: &mut R,
) -> (Option<QueryTuple>, usize) {
    let b = &config.batch;
    let positives = sample(rng, source.positives(query), b.positives_per_query);
    let all_negatives = source.negatives(query);
    let (negatives, hard) = match cache {
        Some(cache) if config.mining.hard_negatives > 0 => {
            let pool = sample(rng, &all_negatives, config.mining.sample_negatives);
            let mut negs = cache.nearest(query, &pool, config.mining.hard_negatives);
            let hard = negs.len();
            let chosen: BTreeSet<usize> = negs.iter().copied().collect();
            let rest: Vec<usize> = all_negatives
                .iter()
                .copied()
                .filter(|n| !chosen.contains(n))
                .collect();
            negs.extend(sample(rng, &rest, b.negatives_per_query - hard));
            (negs, hard)
        }
        _ => (sample(rng, &all_negatives, b.negatives_per_query), 0),
    };
    let other_negative = if b.other_negative {
        let mut excluded: BTreeSet<usize> = BTreeSet::new();
        excluded.insert(query);
        excluded.extend(source.positives(query).iter().copied());
        for &n in &negatives {
            excluded.insert(n);
            excluded.extend(source.positives(n).iter().copied());
        }
        match pick_other_negative(source.len(), &excluded, rng) {
            Some(o) => Some(o),
            None => return (None, 0),
        }
    } else {
        None
    };
    let tuple = QueryTuple {
        query,
        positives,
        negatives,
        other_negative,
    };
    (Some(tuple), hard)
}

/// A uniformly random index of `0..n` not in `excluded`, if any.
fn pick_other_negative<R: Rng>(n: usize, excluded: &BTreeSet<usize>, rng: &mut R) -> Option<usize> {
    if n == 0 {
        return None;
    }
    // Rejection sampling is fast when most clouds are allowed (the usual case) ...
    for _ in 0..64 {
        let c = rng.random_range(0..n);
        if !excluded.contains(&c) {
            return Some(c);
        }
    }
    // ... otherwise draw among the allowed ones explicitly.
    let allowed: Vec<usize> = (0..n).filter(|c| !excluded.contains(c)).collect();
    if allowed.is_empty() {
        None
    } else {
        Some(allowed[rng.random_range(0..allowed.len())])
    }
}
