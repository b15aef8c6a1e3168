//! [`check_covariance`]: whether a 3x3 matrix read from somewhere (a cell file, the network's
//! input) can be a covariance: finite, symmetric and positive semi-definite, each within a
//! tolerance relative to its own scale ([`SYMMETRY_TOLERANCE`], [`PSD_TOLERANCE`]).
//!
//! A zero covariance (a cell of identical points) passes: it is symmetric and positive
//! semi-definite, and the sampler's regularisation turns it into `min_eigenvalue * I`.

use nalgebra::Matrix3;

use crate::symmetric_eigenvalues;

/// Largest allowed `|C[i][j] - C[j][i]|`, relative to the largest `|C[i][j]|`.
pub const SYMMETRY_TOLERANCE: f64 = 1e-6;

/// Smallest allowed eigenvalue is `-PSD_TOLERANCE * lambda_max` (roundoff of an estimated
/// covariance, and of the closed-form eigenvalues, is far below this).
pub const PSD_TOLERANCE: f64 = 1e-6;

/// Why a matrix is not a covariance.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum CovarianceDefect {
    /// A NaN or infinite entry.
    #[error("covariance entry ({row}, {col}) is not finite ({value})")]
    NonFinite {
        /// Row of the entry.
        row: usize,
        /// Column of the entry.
        col: usize,
        /// The entry.
        value: f64,
    },
    /// `C[row][col]` and `C[col][row]` differ by more than the tolerance.
    #[error(
        "covariance is not symmetric: entries ({row}, {col}) and ({col}, {row}) differ by \
         {difference:e} (largest entry {largest:e}, tolerance {SYMMETRY_TOLERANCE:e} of it)"
    )]
    Asymmetric {
        /// Row of the upper entry.
        row: usize,
        /// Column of the upper entry.
        col: usize,
        /// `|C[row][col] - C[col][row]|`.
        difference: f64,
        /// The largest `|C[i][j]|`.
        largest: f64,
    },
    /// An eigenvalue below `-PSD_TOLERANCE * lambda_max`.
    #[error(
        "covariance is not positive semi-definite: smallest eigenvalue {smallest:e} (largest \
         {largest:e}, tolerance -{PSD_TOLERANCE:e} of it)"
    )]
    NotPositiveSemiDefinite {
        /// The smallest eigenvalue.
        smallest: f64,
        /// The eigenvalue of largest magnitude.
        largest: f64,
    },
}

/// Checks that `c` is finite, symmetric within [`SYMMETRY_TOLERANCE`] of its largest entry and
/// positive semi-definite within [`PSD_TOLERANCE`] of its largest eigenvalue (closed-form
/// eigenvalues, [`symmetric_eigenvalues`], of the symmetrised matrix). The zero matrix passes.
pub fn check_covariance(c: &Matrix3<f64>) -> Result<(), CovarianceDefect> {
    let mut largest = 0.0f64;
    for row in 0..3 {
        for col in 0..3 {
            let value = c[(row, col)];
            if !value.is_finite() {
                return Err(CovarianceDefect::NonFinite { row, col, value });
            }
            largest = largest.max(value.abs());
        }
    }
    for (row, col) in [(0, 1), (0, 2), (1, 2)] {
        let difference = (c[(row, col)] - c[(col, row)]).abs();
        if difference > SYMMETRY_TOLERANCE * largest {
            return Err(CovarianceDefect::Asymmetric {
                row,
                col,
                difference,
                largest,
            });
        }
    }
    let sym = 0.5 * (c + c.transpose());
    let [l1, _, l3] = symmetric_eigenvalues(&sym);
    let scale = l1.abs().max(l3.abs());
    if l3 < -PSD_TOLERANCE * scale {
        return Err(CovarianceDefect::NotPositiveSemiDefinite {
            smallest: l3,
            largest: scale,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `R diag(l) R^T` for a fixed rotation, so the test matrices are not diagonal.
    fn with_eigenvalues(l: [f64; 3]) -> Matrix3<f64> {
        let r = nalgebra::Rotation3::from_euler_angles(0.3, -0.7, 1.1).into_inner();
        r * Matrix3::from_diagonal(&l.into()) * r.transpose()
    }

    #[test]
    fn accepts_covariances_zero_and_rank_deficient_ones() {
        for l in [[1.0, 0.5, 0.1], [2.0, 1.0, 0.0], [3.0, 0.0, 0.0], [0.0; 3]] {
            assert_eq!(check_covariance(&with_eigenvalues(l)), Ok(()), "{l:?}");
        }
        // Roundoff-sized negative eigenvalue of a planar cell.
        assert_eq!(
            check_covariance(&with_eigenvalues([1.0, 0.5, -1e-12])),
            Ok(())
        );
    }

    #[test]
    fn rejects_negative_eigenvalues_with_their_value() {
        let err = check_covariance(&with_eigenvalues([1.0, 0.5, -0.25]));
        match err {
            Err(CovarianceDefect::NotPositiveSemiDefinite { smallest, largest }) => {
                assert!((smallest + 0.25).abs() < 1e-12, "{smallest}");
                assert!((largest - 1.0).abs() < 1e-12, "{largest}");
            }
            other => panic!("{other:?}"),
        }
        // Negative definite.
        assert!(matches!(
            check_covariance(&(-Matrix3::identity())),
            Err(CovarianceDefect::NotPositiveSemiDefinite { .. })
        ));
    }

    #[test]
    fn rejects_asymmetry_beyond_the_tolerance_only() {
        let mut c = with_eigenvalues([1.0, 0.5, 0.1]);
        let largest = c.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        c[(2, 1)] += 0.5 * SYMMETRY_TOLERANCE * largest;
        assert_eq!(check_covariance(&c), Ok(()));
        c[(2, 1)] += 0.01;
        match check_covariance(&c) {
            Err(CovarianceDefect::Asymmetric {
                row: 1,
                col: 2,
                difference,
                ..
            }) => assert!((difference - 0.01).abs() < 1e-6, "{difference}"),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn rejects_non_finite_entries() {
        let mut c = Matrix3::identity();
        c[(1, 2)] = f64::NAN;
        assert!(matches!(
            check_covariance(&c),
            Err(CovarianceDefect::NonFinite { row: 1, col: 2, .. })
        ));
    }
}
