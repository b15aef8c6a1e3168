//! `ndt train`: a training run on a prepared benchmark. The implementation is
//! [`ndt_app::run_train`], shared with `cargo xtask train`.

pub use ndt_app::run_train::{Args, run};
