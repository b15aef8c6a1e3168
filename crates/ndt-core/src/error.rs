//! The one error type of `ndt-core`.

/// Errors of `ndt-core`.
#[derive(Debug, thiserror::Error)]
pub enum CoreError {
    /// A point has a NaN or infinite coordinate.
    #[error("point {index} is not finite: ({x}, {y}, {z})")]
    NonFinitePoint {
        /// Index of the offending point.
        index: usize,
        /// x coordinate.
        x: f64,
        /// y coordinate.
        y: f64,
        /// z coordinate.
        z: f64,
    },
    /// Too few points to estimate a cell.
    #[error("a cell needs at least {min} points, got {got}")]
    TooFewPoints {
        /// Minimum required.
        min: usize,
        /// Points given.
        got: usize,
    },
    /// A numeric parameter is out of its valid range.
    #[error("invalid parameter {name} = {value}: {reason}")]
    InvalidParameter {
        /// Parameter name (as in the config struct).
        name: &'static str,
        /// The value given.
        value: f64,
        /// What the valid range is.
        reason: &'static str,
    },
    /// A cell's mean or covariance is NaN/infinite, or its regularised covariance is not positive
    /// definite (only possible with a zero eigenvalue floor).
    #[error("cell is not usable as a Gaussian: {reason}")]
    DegenerateCell {
        /// What is wrong with it.
        reason: &'static str,
    },
}
