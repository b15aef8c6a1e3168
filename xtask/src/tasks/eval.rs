//! `cargo xtask eval`: Table I of a network on a prepared benchmark. The implementation is
//! [`ndt_app::eval`], shared with `ndt eval` (flags and outputs are documented there).

pub use ndt_app::eval::{Args, run};
