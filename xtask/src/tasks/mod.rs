//! One module per xtask subcommand.

pub mod bench;
pub mod bench_approximate;
pub mod bench_pgvector;
pub mod demo;
pub mod eval;
pub mod fuzz;
pub mod grow_descriptors;
pub mod prepare_oxford;
pub mod prepare_synthetic;
pub mod publish_check;
pub mod train;
