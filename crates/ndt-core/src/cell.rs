//! [`NdtCell`]: one Gaussian of the NDT representation (paper eq. 1).

use nalgebra::{Matrix3, Vector3};

/// An NDT cell: the mean and unbiased covariance of the points that fell into it, in f64,
/// in the frame of the cloud it came from.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct NdtCell {
    /// Mean of the cell's points.
    pub mean: Vector3<f64>,
    /// Unbiased covariance `1/(n-1) sum (x - mu)(x - mu)^T` (raw, not regularised).
    pub cov: Matrix3<f64>,
    /// Number of points the cell was estimated from.
    pub n_points: u32,
}

impl NdtCell {
    /// The official on-disk / network row: `[mu_x, mu_y, mu_z, C row-major (9)]`.
    pub fn to_row12(&self) -> [f64; 12] {
        let c = &self.cov;
        [
            self.mean.x, self.mean.y, self.mean.z, c[(0, 0)], c[(0, 1)], c[(0, 2)], c[(1, 0)],
            c[(1, 1)], c[(1, 2)], c[(2, 0)], c[(2, 1)], c[(2, 2)],
        ]
    }

    /// Inverse of [`NdtCell::to_row12`]; the point count is not part of the row.
    pub fn from_row12(row: &[f64; 12], n_points: u32) -> Self {
        Self {
            mean: Vector3::new(row[0], row[1], row[2]),
            cov: Matrix3::new(
                row[3], row[4], row[5], row[6], row[7], row[8], row[9], row[10], row[11],
            ),
            n_points,
        }
    }
}
