//! `ndt-data`: everything that touches files and datasets.
//!
//! Point cloud readers ([`cloud_io`]), NDT cell files ([`cell_io`]), Python pickles ([`pickle`]),
//! the benchmark sets ([`sets`]), the Oxford RobotCar benchmark ([`oxford`]), KITTI-odometry
//! sequences and their submaps ([`kitti_odometry`]) and the ground-plane removal of submaps
//! ([`ground`]). The synthetic city is the crate `ndt-synth`, built on this one.

// The README's example runs as a doc test, so it cannot rot.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
struct ReadmeDoctest;

mod atomic;
pub mod cell_io;
pub mod cloud_io;
mod error;
pub mod ground;
pub mod kitti_odometry;
pub mod oxford;
pub mod sets;
pub mod sets_pickle;

pub use error::DataError;
/// The pickle reader and writer (`ndt-pickle`), under its old path.
pub use ndt_pickle as pickle;
/// The places, positions, timestamps and evaluation sets this crate reads and writes.
pub use ndt_places;
