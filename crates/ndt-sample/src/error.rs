//! The one error type of `ndt-sample`.

/// Why a cloud could not be turned into exactly `n_cells` cells.
#[derive(Debug, thiserror::Error)]
pub enum SampleError {
    /// A configuration value is out of range.
    #[error("invalid sampler config: {name} = {value}: {reason}")]
    InvalidConfig {
        /// Field of [`crate::SamplerConfig`].
        name: &'static str,
        /// The value given.
        value: f64,
        /// The valid range.
        reason: &'static str,
    },
    /// The cloud has no point.
    #[error("the cloud is empty: {needed} cells need at least {needed} points")]
    EmptyCloud {
        /// Cells asked for.
        needed: usize,
    },
    /// Fewer points than cells asked for (every seed is a distinct occupied voxel).
    #[error("the cloud has {points} points, fewer than the {needed} cells asked for")]
    TooFewPoints {
        /// Points in the cloud.
        points: usize,
        /// Cells asked for.
        needed: usize,
    },
    /// Even the finest voxel grid gives fewer occupied voxels (seeds) than cells asked for
    /// (duplicate points).
    #[error(
        "the cloud has only {seeds} distinct occupied voxels even at voxel size {voxel_size_m:e} \
         ({points} points), fewer than the {needed} cells asked for"
    )]
    TooFewSeeds {
        /// Occupied voxels at the finest voxel size searched.
        seeds: usize,
        /// That voxel size.
        voxel_size_m: f64,
        /// Points in the cloud.
        points: usize,
        /// Cells asked for.
        needed: usize,
    },
    /// After the radius search too few seeds have `min_points_per_cell` points within `radius`.
    #[error(
        "only {usable} of {seeds} seeds have at least {min_points} points within radius {radius} \
         ({points} points in the cloud), fewer than the {needed} cells asked for; \
         try a larger radius or a smaller min_points_per_cell"
    )]
    TooFewCells {
        /// Cells that survived step 2.
        usable: usize,
        /// Seeds of step 1 (of the last attempt).
        seeds: usize,
        /// The point minimum.
        min_points: usize,
        /// The radius searched.
        radius: f64,
        /// Points in the cloud.
        points: usize,
        /// Cells asked for.
        needed: usize,
    },
    /// A cell could not be regularised (only with `min_eigenvalue = 0`).
    #[error("cell {index} cannot be used as a Gaussian: {source}")]
    DegenerateCell {
        /// Index of the cell among the usable cells.
        index: usize,
        /// What ndt-core said.
        source: ndt_core::CoreError,
    },
    /// The cloud's bounding box is too large for a voxel grid in f64 (a side, or twice it, is
    /// infinite: a point near 1.7e308).
    #[error(
        "the cloud's bounding box ({:e}, {:e}, {:e}) is too large for a voxel grid",
        .extent[0], .extent[1], .extent[2]
    )]
    ExtentOverflow {
        /// Bounding-box side per axis.
        extent: [f64; 3],
    },
    /// The sampler failed and a few points lie far outside the bulk of the cloud: the failure,
    /// then the outliers (index and value) and how to drop them.
    #[error("{cause}; {outliers}")]
    FarOutliers {
        /// What failed (part of this message).
        cause: Box<SampleError>,
        /// The outlying points.
        outliers: crate::FarOutliers,
    },
    /// The cells are one Gaussian (all means in one spot, or every covariance zero): the cloud
    /// is in other units than the sampler's radius ([`crate::check_not_degenerate`]).
    #[error(
        "all {cells} cells are the same Gaussian (their means span {mean_spread:e}, largest \
         covariance entry {largest_cov:e}, radius {radius}): the cloud's units do not fit the \
         sampler (wrong units or --preset?)"
    )]
    DegenerateCells {
        /// Cells made.
        cells: usize,
        /// Largest per-axis spread of the cell means.
        mean_spread: f64,
        /// Largest covariance entry of any cell.
        largest_cov: f64,
        /// The sampler's radius.
        radius: f64,
    },
    /// A preset name that is not `paper` or `pointnetvlad`.
    #[error("unknown sampler preset {given:?}: expected one of paper, pointnetvlad")]
    UnknownPreset {
        /// The name given.
        given: String,
    },
}
