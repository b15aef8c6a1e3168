//! Covariance regularisation and the KL divergence between cells.
//!
//! Owns [`Regularisation`] (Magnusson's eigenvalue floor), the closed-form 3x3 symmetric
//! eigenvalues, [`GaussianCell`] (a cell ready for KL: regularised covariance, its inverse and
//! log-determinant by a 3x3 Cholesky) and the (symmetric) KL divergence.

use nalgebra::{Matrix3, Vector3};

use crate::{CoreError, NdtCell};

/// Eigenvalue floor for planar and linear cells (Magnusson's thesis): every eigenvalue of the
/// regularised covariance is at least `max(ratio * lambda_max, min_eigenvalue)`.
///
/// Eigenvectors are kept, only the small eigenvalues are raised, so a planar cell stays a flat
/// disc with the same orientation. `min_eigenvalue` handles cells of identical points (zero
/// covariance): they become tiny isotropic Gaussians `min_eigenvalue * I`. It is in squared units of
/// the cloud; the default `1e-10` is `(10 um)^2` in metres and negligible in the normalised
/// PointNetVLAD frame as well.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Regularisation {
    /// Smallest allowed eigenvalue relative to the largest; default `1e-3` (Magnusson).
    pub ratio: f64,
    /// Absolute floor of every eigenvalue, in squared cloud units; default `1e-10`.
    pub min_eigenvalue: f64,
}

impl Default for Regularisation {
    fn default() -> Self {
        Self {
            ratio: 1e-3,
            min_eigenvalue: 1e-10,
        }
    }
}

impl Regularisation {
    /// Checks `0 <= ratio < 1` and `min_eigenvalue >= 0`, both finite.
    pub fn validate(&self) -> Result<(), CoreError> {
        if !(self.ratio.is_finite() && (0.0..1.0).contains(&self.ratio)) {
            return Err(CoreError::InvalidParameter {
                name: "ratio",
                value: self.ratio,
                reason: "the eigenvalue floor ratio must be in [0, 1)",
            });
        }
        if !(self.min_eigenvalue.is_finite() && self.min_eigenvalue >= 0.0) {
            return Err(CoreError::InvalidParameter {
                name: "min_eigenvalue",
                value: self.min_eigenvalue,
                reason: "the absolute eigenvalue floor must be finite and >= 0",
            });
        }
        Ok(())
    }

    /// The regularised covariance of a symmetric `cov` (its symmetric part is used).
    pub fn apply(&self, cov: &Matrix3<f64>) -> Matrix3<f64> {
        let c = symmetrised(cov);
        if self.surely_unfloored(&c) {
            return c;
        }
        self.apply_by_eigenvalues(c)
    }

    /// A cheap sufficient test that no eigenvalue of the symmetric `c` is below the floor, i.e.
    /// that [`Self::apply`] returns `c` unchanged (most cells of real clouds), without the
    /// trigonometric eigenvalues.
    ///
    /// With `tr`, `m2` (sum of the principal 2x2 minors) and `det` all positive, the characteristic
    /// polynomial has no negative root, so `c` is positive definite; then `m2 >= l1 l2` gives
    /// `l3 = det / (l1 l2) >= det / m2`, and the trigonometric form `l_i = q + 2 p cos(..)` gives
    /// `l1 <= q + 2 p`. The test asks `det / m2 >= 1.01 max(ratio (q + 2 p), min_eigenvalue)`:
    /// the 1 % margin exceeds the rounding of `det` (relative error below 1e-4 whenever
    /// `l3 >= 1e-6 l1`) and of the closed-form eigenvalues (about `1e-15 l1`), so whenever it
    /// passes, the exact path would also have found `l3 >= floor`. Cells near the floor take the
    /// exact path.
    #[inline]
    fn surely_unfloored(&self, c: &Matrix3<f64>) -> bool {
        let (a00, a11, a22) = (c[(0, 0)], c[(1, 1)], c[(2, 2)]);
        let (a01, a02, a12) = (c[(0, 1)], c[(0, 2)], c[(1, 2)]);
        let tr = a00 + a11 + a22;
        let m2 = (a00 * a11 - a01 * a01) + (a00 * a22 - a02 * a02) + (a11 * a22 - a12 * a12);
        let det = a00 * (a11 * a22 - a12 * a12) - a01 * (a01 * a22 - a12 * a02)
            + a02 * (a01 * a12 - a11 * a02);
        if !(tr > 0.0 && m2 > 0.0 && det > 0.0) {
            return false;
        }
        let q = tr / 3.0;
        let (b00, b11, b22) = (a00 - q, a11 - q, a22 - q);
        let p2 = b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * (a01 * a01 + a02 * a02 + a12 * a12);
        let l1_upper = q + 2.0 * (p2 / 6.0).sqrt();
        let floor_upper = (self.ratio * l1_upper).max(self.min_eigenvalue);
        // det / m2 >= 1.01 floor, without the division.
        det >= 1.01 * floor_upper * m2
    }

    /// [`Self::apply`] by the closed-form eigenvalues (and eigenvectors where a floor applies).
    fn apply_by_eigenvalues(&self, c: Matrix3<f64>) -> Matrix3<f64> {
        let [l1, l2, l3] = symmetric_eigenvalues(&c);
        let floor = (self.ratio * l1).max(self.min_eigenvalue);
        if l3 >= floor {
            return c;
        }
        if l1 < floor {
            return Matrix3::identity() * floor;
        }
        // l1 >= floor > l3. v1 is well separated from the others (l1 - l2 >= (1 - ratio) l1 when
        // l2 is floored), so its direction is accurate.
        let Some(v1) = eigenvector(&c, l1) else {
            // Only reachable for a numerically isotropic matrix: a uniform raise is then exact
            // enough.
            return c + Matrix3::identity() * (floor - l3);
        };
        let p1 = v1 * v1.transpose();
        if l2 < floor {
            // diag(l1, f, f) in the eigenbasis = f I + (l1 - f) v1 v1^T.
            return symmetrised(&(Matrix3::identity() * floor + p1 * (l1 - floor)));
        }
        // Only l3 is raised: C + (f - l3) v3 v3^T. If l2 ~ l3 the direction v3 is ill-defined, but
        // then the correction (<= l2 - l3) is so small that spreading it over the plane orthogonal
        // to v1 changes l2 by at most l2 - l3.
        let raise = floor - l3;
        let out = match eigenvector(&c, l3) {
            Some(v3) => c + (v3 * v3.transpose()) * raise,
            None => c + (Matrix3::identity() - p1) * raise,
        };
        symmetrised(&out)
    }
}

fn symmetrised(c: &Matrix3<f64>) -> Matrix3<f64> {
    let xy = 0.5 * (c[(0, 1)] + c[(1, 0)]);
    let xz = 0.5 * (c[(0, 2)] + c[(2, 0)]);
    let yz = 0.5 * (c[(1, 2)] + c[(2, 1)]);
    Matrix3::new(c[(0, 0)], xy, xz, xy, c[(1, 1)], yz, xz, yz, c[(2, 2)])
}

/// Eigenvalues of a symmetric 3x3 matrix, descending, by the closed (trigonometric) form.
///
/// Absolute error is about `1e-15 * |lambda_max|`, so small eigenvalues are only known to that
/// absolute precision; that is ample for flooring at `1e-3 * lambda_max`.
pub fn symmetric_eigenvalues(c: &Matrix3<f64>) -> [f64; 3] {
    let (a00, a11, a22) = (c[(0, 0)], c[(1, 1)], c[(2, 2)]);
    let (a01, a02, a12) = (c[(0, 1)], c[(0, 2)], c[(1, 2)]);
    let p1 = a01 * a01 + a02 * a02 + a12 * a12;
    let q = (a00 + a11 + a22) / 3.0;
    let (b00, b11, b22) = (a00 - q, a11 - q, a22 - q);
    let p2 = b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * p1;
    if p2 <= f64::MIN_POSITIVE || p1 <= 1e-300 {
        let mut d = [a00, a11, a22];
        d.sort_by(|x, y| y.total_cmp(x));
        return d;
    }
    let p = (p2 / 6.0).sqrt();
    let inv_p = 1.0 / p;
    let (b00, b11, b22, b01, b02, b12) = (
        b00 * inv_p,
        b11 * inv_p,
        b22 * inv_p,
        a01 * inv_p,
        a02 * inv_p,
        a12 * inv_p,
    );
    let det_b = b00 * (b11 * b22 - b12 * b12) - b01 * (b01 * b22 - b12 * b02)
        + b02 * (b01 * b12 - b11 * b02);
    let r = (0.5 * det_b).clamp(-1.0, 1.0);
    let phi = r.acos() / 3.0;
    let l1 = q + 2.0 * p * phi.cos();
    let l3 = q + 2.0 * p * (phi + 2.0 * std::f64::consts::FRAC_PI_3).cos();
    let l2 = 3.0 * q - l1 - l3;
    [l1, l2.clamp(l3, l1), l3]
}

/// Unit eigenvector of symmetric `c` for eigenvalue `lambda`: the largest cross product of two rows
/// of `c - lambda I`. `None` if all cross products vanish (a repeated eigenvalue).
fn eigenvector(c: &Matrix3<f64>, lambda: f64) -> Option<Vector3<f64>> {
    let m = c - Matrix3::identity() * lambda;
    let r0 = Vector3::new(m[(0, 0)], m[(0, 1)], m[(0, 2)]);
    let r1 = Vector3::new(m[(1, 0)], m[(1, 1)], m[(1, 2)]);
    let r2 = Vector3::new(m[(2, 0)], m[(2, 1)], m[(2, 2)]);
    let cands = [r0.cross(&r1), r0.cross(&r2), r1.cross(&r2)];
    let (best, norm2) = cands
        .iter()
        .map(|v| (v, v.norm_squared()))
        .fold((&cands[0], -1.0), |a, b| if b.1 > a.1 { b } else { a });
    let scale = m.norm_squared();
    if norm2.is_nan() || norm2 <= 1e-24 * scale * scale || norm2 <= f64::MIN_POSITIVE {
        return None;
    }
    Some(best / norm2.sqrt())
}

/// A cell prepared for KL divergences: regularised covariance, its inverse and log-determinant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GaussianCell {
    /// Mean of the cell.
    pub mean: Vector3<f64>,
    /// Regularised covariance ([`Regularisation::apply`] of the raw one).
    pub cov: Matrix3<f64>,
    /// Inverse of `cov` (by Cholesky).
    pub cov_inv: Matrix3<f64>,
    /// `ln det cov` (by Cholesky).
    pub log_det: f64,
}

impl GaussianCell {
    /// Regularises the cell's covariance and factorises it.
    ///
    /// Fails if the mean or covariance is not finite, or if the regularised covariance is not
    /// positive definite (possible only with `min_eigenvalue = 0` and a zero covariance, or a
    /// covariance that was not positive semi-definite to begin with).
    pub fn new(cell: &NdtCell, reg: &Regularisation) -> Result<Self, CoreError> {
        if !(cell.mean.iter().all(|v| v.is_finite()) && cell.cov.iter().all(|v| v.is_finite())) {
            return Err(CoreError::DegenerateCell {
                reason: "mean or covariance is not finite",
            });
        }
        let cov = reg.apply(&cell.cov);
        let (cov_inv, log_det) = cholesky_inverse(&cov).ok_or(CoreError::DegenerateCell {
            reason: "regularised covariance is not positive definite",
        })?;
        Ok(Self {
            mean: cell.mean,
            cov,
            cov_inv,
            log_det,
        })
    }
}

/// Inverse and log-determinant of a symmetric positive-definite 3x3 matrix by Cholesky
/// (`A = L L^T`); `None` if a pivot is not strictly positive.
pub fn cholesky_inverse(a: &Matrix3<f64>) -> Option<(Matrix3<f64>, f64)> {
    let l00 = a[(0, 0)];
    if l00.is_nan() || l00 <= 0.0 {
        return None;
    }
    let l00 = l00.sqrt();
    let l10 = a[(1, 0)] / l00;
    let l20 = a[(2, 0)] / l00;
    let d1 = a[(1, 1)] - l10 * l10;
    if d1.is_nan() || d1 <= 0.0 {
        return None;
    }
    let l11 = d1.sqrt();
    let l21 = (a[(2, 1)] - l20 * l10) / l11;
    let d2 = a[(2, 2)] - l20 * l20 - l21 * l21;
    if d2.is_nan() || d2 <= 0.0 {
        return None;
    }
    let l22 = d2.sqrt();
    // M = L^-1 (lower triangular).
    let m00 = 1.0 / l00;
    let m11 = 1.0 / l11;
    let m22 = 1.0 / l22;
    let m10 = -l10 * m00 * m11;
    let m21 = -l21 * m11 * m22;
    let m20 = -(l20 * m00 + l21 * m10) * m22;
    // A^-1 = M^T M.
    let i00 = m00 * m00 + m10 * m10 + m20 * m20;
    let i01 = m10 * m11 + m20 * m21;
    let i02 = m20 * m22;
    let i11 = m11 * m11 + m21 * m21;
    let i12 = m21 * m22;
    let i22 = m22 * m22;
    let inv = Matrix3::new(i00, i01, i02, i01, i11, i12, i02, i12, i22);
    // det = (l00 l11 l22)^2; one logarithm unless the product leaves the normal range.
    let prod = l00 * l11 * l22;
    let log_det = if prod.is_normal() && prod.is_finite() {
        2.0 * prod.ln()
    } else {
        2.0 * (l00.ln() + l11.ln() + l22.ln())
    };
    Some((inv, log_det))
}

/// `tr(A B)` for symmetric `A`, `B`.
#[inline]
fn trace_of_product(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
    a[(0, 0)] * b[(0, 0)]
        + a[(1, 1)] * b[(1, 1)]
        + a[(2, 2)] * b[(2, 2)]
        + 2.0 * (a[(0, 1)] * b[(0, 1)] + a[(0, 2)] * b[(0, 2)] + a[(1, 2)] * b[(1, 2)])
}

/// `D_KL(P || Q) = 1/2 (tr(Cq^-1 Cp) + d^T Cq^-1 d - 3 + ln(det Cq / det Cp))`, `d = mq - mp`.
pub fn kl_divergence(p: &GaussianCell, q: &GaussianCell) -> f64 {
    let d = q.mean - p.mean;
    let maha = (q.cov_inv * d).dot(&d);
    0.5 * (trace_of_product(&q.cov_inv, &p.cov) + maha - 3.0 + q.log_det - p.log_det)
}

/// Symmetric KL divergence `1/2 (D(P||Q) + D(Q||P))`, the redundancy measure of the sampler.
///
/// The log-determinants cancel:
/// `1/4 (tr(Cq^-1 Cp) + tr(Cp^-1 Cq) + d^T (Cp^-1 + Cq^-1) d - 6)`. Clamped at 0 against rounding.
#[inline]
pub fn symmetric_kl(p: &GaussianCell, q: &GaussianCell) -> f64 {
    let d = q.mean - p.mean;
    let s = p.cov_inv + q.cov_inv;
    let maha = (s * d).dot(&d);
    let v = 0.25
        * (trace_of_product(&q.cov_inv, &p.cov) + trace_of_product(&p.cov_inv, &q.cov) + maha
            - 6.0);
    v.max(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// xorshift in [0, 1).
    fn uniform(state: &mut u64) -> f64 {
        *state ^= *state << 13;
        *state ^= *state >> 7;
        *state ^= *state << 17;
        (*state >> 11) as f64 / (1u64 << 53) as f64
    }

    #[test]
    fn fast_path_only_skips_matrices_the_eigenvalue_path_keeps() {
        // Random rotations of diagonal matrices whose smallest eigenvalue ratio straddles the
        // floor (1e-3) on a log scale, plus random non-definite symmetric matrices.
        let reg = Regularisation::default();
        let mut state = 0x1234_5678_9abc_def0_u64;
        let (mut fast, mut total) = (0, 0);
        for i in 0..200_000 {
            let c = if i % 10 == 9 {
                let mut m = Matrix3::zeros();
                for r in 0..3 {
                    for k in r..3 {
                        m[(r, k)] = uniform(&mut state) - 0.5;
                        m[(k, r)] = m[(r, k)];
                    }
                }
                m
            } else {
                let l1 = 10f64.powf(6.0 * uniform(&mut state) - 3.0);
                let l2 = l1 * 10f64.powf(-4.0 * uniform(&mut state));
                let l3 = l1 * 10f64.powf(-2.0 - 2.0 * uniform(&mut state));
                let axis = Vector3::new(
                    uniform(&mut state) - 0.5,
                    uniform(&mut state) - 0.5,
                    uniform(&mut state) - 0.5,
                );
                let angle = 6.0 * uniform(&mut state);
                let r = nalgebra::Rotation3::new(axis.normalize() * angle).into_inner();
                r * Matrix3::from_diagonal(&Vector3::new(l1, l2, l3)) * r.transpose()
            };
            let c = symmetrised(&c);
            total += 1;
            if reg.surely_unfloored(&c) {
                fast += 1;
                assert_eq!(reg.apply_by_eigenvalues(c), c, "{c}");
            }
            assert_eq!(reg.apply(&c), reg.apply_by_eigenvalues(c));
        }
        assert!(
            fast > total / 5,
            "the fast path is taken: {fast} of {total}"
        );
    }
}
