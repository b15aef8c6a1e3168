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
}
