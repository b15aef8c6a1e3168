//! `ndt-eval`: the Oxford benchmark evaluation protocol (Recall@N, Recall@1%, average similarity),
//! results JSON, Table I rendering and recall plots. Never depends on `ndt-net`: it scores
//! descriptor matrices from any model.
//!
//! - [`RunDescriptors`]: per-run database/query descriptor matrices
//!   (`database_descriptors_<run>.npy`, `query_descriptors_<run>.npy`).
//! - [`evaluate`]: the protocol of `oxford.md` section 4 (its doc lists the protocol step by step),
//!   giving [`RecallResults`] (per pair and averaged).
//! - [`report`]: results JSON and the Table I markdown beside the paper's rows.
//! - [`plot`]: Recall@1..25 curves (PNG/SVG, several models) and the retrieval map.
//! - [`loop_closure`]: loop-closure candidates outside a temporal window, precision/recall and
//!   max-F1 against ground-truth positions (`ndt loop-closure`).

// The README's example runs as a doc test, so it cannot rot.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
struct ReadmeDoctest;

mod error;
mod inputs;
pub mod loop_closure;
mod numpy_sum;
pub mod plot;
mod protocol;
pub mod report;
mod table_ii;

pub use error::EvalError;
pub use inputs::{
    DistinctPlaces, RunDescriptors, database_file_name, places_in_eval_order, query_file_name,
};
pub use protocol::{
    NUM_NEIGHBOURS, PairResult, QueryOutcome, RecallResults, average, dot_f32, evaluate,
    evaluate_pair, one_percent_threshold,
};
pub use table_ii::{PAPER_TABLE_II, table_ii_markdown};
