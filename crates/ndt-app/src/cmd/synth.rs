//! `ndt synth`: the synthetic city benchmark and KITTI-style lidar sequences. The implementation
//! is [`ndt_app::synth`], shared with `cargo xtask prepare-synthetic`.

pub use ndt_app::synth::{Args, run};
