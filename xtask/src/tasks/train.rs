//! `cargo xtask train`: trains a network on a prepared benchmark (`prepare-oxford` /
//! `prepare-synthetic`). The implementation is [`ndt_app::run_train`], shared with `ndt train`
//! (flags, config format and run directory are documented there).
//!
//! ```text
//! cargo xtask train --data PREPARED --config CONFIG.toml --out RUN_DIR [--resume]
//! cargo xtask train --config CONFIG.toml --time-steps 3     # time training steps, no data
//! ```

pub use ndt_app::run_train::{Args, run};
