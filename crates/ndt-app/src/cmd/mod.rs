//! One module per `ndt` subcommand.

pub mod cells;
pub mod recall;
