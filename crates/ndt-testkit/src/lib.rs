//! Test fixtures of the ndt-transformer workspace, in one place. A dev-dependency only
//! (`publish = false`): no library crate depends on it.
//!
//! - [`golden`]: the shared golden files (copies of `../shared/golden`: the official small
//!   checkpoint, its tensors and cell files, the recall golden folder) and the repository's
//!   committed model. Every crate's tests read them through these paths; no crate keeps its
//!   own copy and no test reads another crate's `tests/data`.
//! - [`Lcg`]: the deterministic generator tests use for inputs (no RNG crate, the same stream
//!   on every platform and dependency version).
//! - [`nets`] (feature `net`): tiny network configs for fast end-to-end tests.
//! - [`scratch`]: scratch folders in RAM, and per-process fixture folders that the next run
//!   removes (a `static` fixture is never dropped).
//!
//! ```
//! let mut r = ndt_testkit::Lcg::new(7);
//! let x = r.unit_f64();
//! assert!((0.0..1.0).contains(&x));
//! assert!(ndt_testkit::golden::recall_dir().join("expected_recall.json").is_file());
//! ```

pub mod golden;
mod lcg;
#[cfg(feature = "net")]
pub mod nets;
pub mod pgvector;
pub mod scratch;

pub use lcg::Lcg;
