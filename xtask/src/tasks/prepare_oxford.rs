//! `cargo xtask prepare-oxford`: a benchmark to a prepared directory. The implementation is
//! [`ndt_app::prepare_oxford`], shared with `ndt prepare-oxford` (flags documented there).

pub use ndt_app::prepare_oxford::{Args, run};
