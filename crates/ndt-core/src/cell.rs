//! [`NdtCell`]: one Gaussian of the NDT representation (paper eq. 1), its estimation from points and
//! its transforms (paper eq. 4 in the official row-vector convention, and rigid motions).

use nalgebra::{Matrix3, Point3, Vector3};

use crate::CoreError;

/// Default minimum number of points for a cell, used by the voxel-grid NDT and the sampler.
///
/// Mathematically 2 points give an (unbiased, rank-1) covariance and 3 a planar one; 5 is the
/// smallest count that makes a full-rank 3-D covariance plausible with some redundancy against
/// noise, and is the value suggested by the method notes.
pub const DEFAULT_MIN_POINTS_PER_CELL: usize = 5;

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
            self.mean.x,
            self.mean.y,
            self.mean.z,
            c[(0, 0)],
            c[(0, 1)],
            c[(0, 2)],
            c[(1, 0)],
            c[(1, 1)],
            c[(1, 2)],
            c[(2, 0)],
            c[(2, 1)],
            c[(2, 2)],
        ]
    }

    /// The network input of a cell set: [`NdtCell::to_row12`] of every cell as f32,
    /// `[cells.len(), 12]` row-major (covariance unscaled).
    pub fn rows_f32(cells: &[NdtCell]) -> Vec<f32> {
        cells
            .iter()
            .flat_map(|c| c.to_row12().map(|v| v as f32))
            .collect()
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

    /// Estimates a cell from its points (paper eq. 1) with a two-pass algorithm: the exact mean
    /// first, then the unbiased covariance of the centred points, so the result does not lose
    /// precision when the points are far from the origin.
    ///
    /// Needs at least 2 points (the unbiased estimator divides by `n - 1`); the policy minimum
    /// ([`DEFAULT_MIN_POINTS_PER_CELL`]) is applied by the callers that build cells.
    pub fn from_points(points: &[Point3<f64>]) -> Result<Self, CoreError> {
        let n = points.len();
        if n < 2 {
            return Err(CoreError::TooFewPoints { min: 2, got: n });
        }
        let n_points = u32::try_from(n).map_err(|_| CoreError::TooFewPoints { min: 2, got: n })?;
        let sum = points
            .iter()
            .fold(Vector3::zeros(), |acc, p| acc + p.coords);
        let mean = sum / n as f64;
        let mut acc = MomentAccumulator::new(mean);
        for p in points {
            acc.push(p);
        }
        let mut cell = acc
            .cell()
            .ok_or(CoreError::TooFewPoints { min: 2, got: n })?;
        cell.n_points = n_points;
        Ok(cell)
    }

    /// Propagates the cell through a 3x3 transform in the row-vector convention of the official
    /// code (paper eq. 4): points are rows `x' = x T`, so `mu' = T^T mu` and `C' = T^T C T`.
    pub fn transform_row_vector(&self, transform: &Matrix3<f64>) -> Self {
        let tt = transform.transpose();
        Self {
            mean: tt * self.mean,
            cov: tt * self.cov * transform,
            n_points: self.n_points,
        }
    }

    /// Moves the cell rigidly, column-vector convention: `mu' = R mu + t`, `C' = R C R^T`.
    /// `rotation` is expected to be a rotation matrix (not checked; any matrix is propagated).
    pub fn rigid_transform(&self, rotation: &Matrix3<f64>, translation: &Vector3<f64>) -> Self {
        Self {
            mean: rotation * self.mean + translation,
            cov: rotation * self.cov * rotation.transpose(),
            n_points: self.n_points,
        }
    }
}

/// Streaming first and second moments of points, shifted by a reference point.
///
/// Numerical stability: sums are taken of `d = x - origin`, so the final
/// `C = (sum d d^T - n dbar dbar^T) / (n - 1)` only cancels digits in proportion to
/// `|mean - origin|^2 / var`. With `origin` inside the cell (e.g. the radius-search centre, or the
/// first point of the cell), this is bounded by `(cell size)^2 / var` and independent of how far the
/// cell is from the frame origin. Single pass, no allocation.
#[derive(Debug, Clone, Copy)]
pub struct MomentAccumulator {
    origin: Vector3<f64>,
    n: u64,
    s: [f64; 3],
    /// xx, xy, xz, yy, yz, zz.
    ss: [f64; 6],
}

impl MomentAccumulator {
    /// An empty accumulator shifted by `origin` (pick a point inside the cell).
    pub fn new(origin: Vector3<f64>) -> Self {
        Self {
            origin,
            n: 0,
            s: [0.0; 3],
            ss: [0.0; 6],
        }
    }

    /// Adds one point.
    #[inline]
    pub fn push(&mut self, p: &Point3<f64>) {
        self.push_offset([
            p.x - self.origin.x,
            p.y - self.origin.y,
            p.z - self.origin.z,
        ]);
    }

    /// An accumulator from precomputed sums of offsets `d = x - origin`: `n` points, `s = sum d`,
    /// `ss = sum d d^T` as `[xx, xy, xz, yy, yz, zz]`.
    pub fn from_sums(origin: Vector3<f64>, n: u64, s: [f64; 3], ss: [f64; 6]) -> Self {
        Self { origin, n, s, ss }
    }

    /// Adds one point given as its offset `d = x - origin` from the accumulator's origin.
    #[inline]
    pub fn push_offset(&mut self, d: [f64; 3]) {
        let [dx, dy, dz] = d;
        self.n += 1;
        self.s[0] += dx;
        self.s[1] += dy;
        self.s[2] += dz;
        self.ss[0] += dx * dx;
        self.ss[1] += dx * dy;
        self.ss[2] += dx * dz;
        self.ss[3] += dy * dy;
        self.ss[4] += dy * dz;
        self.ss[5] += dz * dz;
    }

    /// Number of points added so far.
    pub fn len(&self) -> u64 {
        self.n
    }

    /// True if no point was added.
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// The cell (mean, unbiased covariance, count), or `None` below 2 points or above `u32::MAX`.
    pub fn cell(&self) -> Option<NdtCell> {
        if self.n < 2 {
            return None;
        }
        let n_points = u32::try_from(self.n).ok()?;
        let n = self.n as f64;
        let m = [self.s[0] / n, self.s[1] / n, self.s[2] / n];
        let k = 1.0 / (n - 1.0);
        let xx = (self.ss[0] - self.s[0] * m[0]) * k;
        let xy = (self.ss[1] - self.s[0] * m[1]) * k;
        let xz = (self.ss[2] - self.s[0] * m[2]) * k;
        let yy = (self.ss[3] - self.s[1] * m[1]) * k;
        let yz = (self.ss[4] - self.s[1] * m[2]) * k;
        let zz = (self.ss[5] - self.s[2] * m[2]) * k;
        Some(NdtCell {
            mean: self.origin + Vector3::new(m[0], m[1], m[2]),
            cov: Matrix3::new(xx, xy, xz, xy, yy, yz, xz, yz, zz),
            n_points,
        })
    }
}
