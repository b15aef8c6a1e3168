//! One module per `ndt` subcommand.

pub mod backend_args;
pub mod cells;
pub mod cloud_args;
pub mod describe;
pub mod dir_inputs;
pub mod export;
pub mod index;
pub mod index_push;
pub mod index_search;
pub mod locate;
pub mod loop_closure;
pub mod net_args;
pub mod recall;
pub mod synth;
pub mod train;
