//! `ndt-core`: the Normal Distribution Transform cell and its Gaussian maths.
//!
//! Owns: [`Cloud`] (a validated point cloud), [`NdtCell`] (paper eq. 1: mean, unbiased covariance,
//! point count), covariance regularisation, the symmetric KL divergence between cells, covariance
//! propagation under a 3x3 transform (paper eq. 4) and rigid transforms, and the classic voxel-grid
//! NDT. No IO, no candle, no files.

mod cell;
mod cloud;
mod error;

pub use cell::NdtCell;
pub use cloud::Cloud;
pub use error::CoreError;
