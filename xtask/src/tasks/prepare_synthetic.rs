//! `cargo xtask prepare-synthetic`: generates the synthetic city benchmark (ndt-data `synth`) in
//! the Oxford layouts, with a progress bar, and optionally renders the figure. The
//! implementation is [`ndt_app::synth`], shared with `ndt synth`.

pub use ndt_app::synth::{Args, run};
