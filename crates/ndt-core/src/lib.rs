//! `ndt-core`: the Normal Distribution Transform cell and its Gaussian maths.
//!
//! Owns: [`Cloud`] (a validated point cloud), [`NdtCell`] (paper eq. 1: mean, unbiased covariance,
//! point count) and its estimation ([`NdtCell::from_points`], [`MomentAccumulator`]), covariance
//! regularisation ([`Regularisation`]), the check that a matrix read from a file is a covariance
//! ([`check_covariance`]: finite, symmetric, positive semi-definite within tolerance), the
//! (symmetric) KL divergence between cells ([`GaussianCell`], [`symmetric_kl`]), covariance
//! propagation under a 3x3 transform (paper eq. 4,
//! [`NdtCell::transform_row_vector`]) and rigid transforms, and the classic voxel-grid NDT
//! ([`voxel_ndt`]). No IO, no candle, no files.
//!
//! ```
//! use nalgebra::Point3;
//! use ndt_core::{GaussianCell, NdtCell, Regularisation, symmetric_kl};
//! let pts: Vec<_> = (0..10).map(|i| Point3::new(i as f64, (i * i % 7) as f64, 0.0)).collect();
//! let cell = NdtCell::from_points(&pts).unwrap();
//! let g = GaussianCell::new(&cell, &Regularisation::default()).unwrap();
//! assert!(symmetric_kl(&g, &g).abs() < 1e-12);
//! ```

// The README's example runs as a doc test, so it cannot rot.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
struct ReadmeDoctest;

/// The linear algebra crate of the public API (`Point3`, `Vector3`, `Matrix3`), re-exported so
/// that users need not pin the same version.
pub use nalgebra;

mod cell;
mod cloud;
mod cov_check;
mod error;
mod gaussian;
mod voxel;

pub use cell::{DEFAULT_MIN_POINTS_PER_CELL, MomentAccumulator, NdtCell};
pub use cloud::Cloud;
pub use cov_check::{CovarianceDefect, PSD_TOLERANCE, SYMMETRY_TOLERANCE, check_covariance};
pub use error::CoreError;
pub use gaussian::{
    GaussianCell, Regularisation, cholesky_inverse, kl_divergence, symmetric_eigenvalues,
    symmetric_kl,
};
pub use voxel::voxel_ndt;
