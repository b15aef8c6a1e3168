//! Whether a cloud and its cells make sense for the sampler's settings: a units check on the
//! cloud's extent ([`check_extent`], a warning), a degenerate-output check on the cells
//! ([`check_not_degenerate`], an error) and the diagnosis of far outliers when the voxel size
//! search fails ([`far_outliers`], used by the sampler on its error path only).
//!
//! None of these changes the cells of any cloud: they only look at the input or the output.

use std::fmt;

use nalgebra::Point3;
use ndt_core::Cloud;

use crate::{SampleError, Sampled, SamplerConfig};

/// The smallest plausible cloud extent, in radii: a cloud smaller than 5 radii puts most of
/// itself in every cell's ball (for the paper's 0.8 m: 4 m; a benchmark-normalised cloud of
/// extent 2 fed with the metric preset is below it).
pub const EXTENT_MIN_RADII: f64 = 5.0;

/// The largest plausible cloud extent, in radii (for the paper's 0.8 m: 400 m, above a KITTI
/// scan's 240 m; for the PointNetVLAD preset's 0.1: 50 units, where a metric submap of 50 m or
/// more lands above it).
pub const EXTENT_MAX_RADII: f64 = 500.0;

/// A cloud whose extent is implausible for the sampler's radius (wrong units, or the wrong
/// preset for the data).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExtentWarning {
    /// The cloud's largest bounding-box side.
    pub extent: f64,
    /// The sampler's radius.
    pub radius: f64,
}

impl ExtentWarning {
    /// The range of extents the radius expects: `[EXTENT_MIN_RADII r, EXTENT_MAX_RADII r]`.
    pub fn expected(&self) -> (f64, f64) {
        (
            EXTENT_MIN_RADII * self.radius,
            EXTENT_MAX_RADII * self.radius,
        )
    }
}

impl fmt::Display for ExtentWarning {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let (lo, hi) = self.expected();
        write!(
            f,
            "the cloud's extent is {:.3e}, but the sampler's radius {} expects an extent of {lo} \
             to {hi} in the same units: wrong units, or the wrong --preset for this data \
             (paper: metres, pointnetvlad: normalised benchmark clouds)?",
            self.extent, self.radius
        )
    }
}

/// The bounding box `(min, max)` of `points` (none empty).
fn bounding_box(points: &[Point3<f64>]) -> ([f64; 3], [f64; 3]) {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in points {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    (lo, hi)
}

/// A warning when the largest bounding-box side of `cloud` is outside
/// `[EXTENT_MIN_RADII, EXTENT_MAX_RADII]` times `config.radius`; `None` for an empty cloud.
pub fn check_extent(cloud: &Cloud, config: &SamplerConfig) -> Option<ExtentWarning> {
    if cloud.is_empty() {
        return None;
    }
    let (lo, hi) = bounding_box(cloud.points());
    let extent = (0..3).map(|a| hi[a] - lo[a]).fold(0.0, f64::max);
    let ok =
        extent >= EXTENT_MIN_RADII * config.radius && extent <= EXTENT_MAX_RADII * config.radius;
    (!ok).then_some(ExtentWarning {
        extent,
        radius: config.radius,
    })
}

/// The cells' means span less than this fraction of the radius: they are one place.
pub const DEGENERATE_SPREAD_RADII: f64 = 1e-3;

/// An error when the cells are one Gaussian: more than one cell and either all means within
/// `DEGENERATE_SPREAD_RADII * radius` of each other (per axis) or every covariance entry at most
/// `min_eigenvalue` (all regularise to the same `min_eigenvalue * I`). A cloud in the wrong
/// units (x 1e-10) gives such cells; no cloud at the sampler's scale does.
pub fn check_not_degenerate(sampled: &Sampled, config: &SamplerConfig) -> Result<(), SampleError> {
    let cells = &sampled.cells;
    if cells.len() < 2 {
        return Ok(());
    }
    let means: Vec<Point3<f64>> = cells.iter().map(|c| Point3::from(c.mean)).collect();
    let (lo, hi) = bounding_box(&means);
    let spread = (0..3).map(|a| hi[a] - lo[a]).fold(0.0, f64::max);
    let largest_cov = cells
        .iter()
        .flat_map(|c| c.cov.iter().map(|v| v.abs()))
        .fold(0.0, f64::max);
    if spread <= DEGENERATE_SPREAD_RADII * config.radius || largest_cov <= config.min_eigenvalue {
        return Err(SampleError::DegenerateCells {
            cells: cells.len(),
            mean_spread: spread,
            largest_cov,
            radius: config.radius,
        });
    }
    Ok(())
}

/// Fraction of the points cut at each end, per axis, for the robust box.
const ROBUST_QUANTILE: f64 = 0.01;
/// Examples of outliers named in an error.
const MAX_EXAMPLES: usize = 5;

/// The points far outside the bulk of a cloud: per axis the 1 % and 99 % quantiles give a robust
/// box, which is widened by its largest side on every side; a point with any coordinate outside
/// the widened box is an outlier. Only for error messages (sorts a copy of each axis).
pub(crate) fn far_outliers(points: &[Point3<f64>]) -> Option<FarOutliers> {
    let n = points.len();
    if n < 2 {
        return None;
    }
    let mut lo = [0.0; 3];
    let mut hi = [0.0; 3];
    let mut axis: Vec<f64> = Vec::with_capacity(n);
    for a in 0..3 {
        axis.clear();
        axis.extend(points.iter().map(|p| p[a]));
        axis.sort_by(f64::total_cmp);
        let last = (n - 1) as f64;
        lo[a] = axis[(ROBUST_QUANTILE * last).floor() as usize];
        hi[a] = axis[((1.0 - ROBUST_QUANTILE) * last).ceil() as usize];
    }
    let span = (0..3).map(|a| hi[a] - lo[a]).fold(0.0, f64::max);
    let outside = |p: &Point3<f64>| (0..3).any(|a| p[a] < lo[a] - span || p[a] > hi[a] + span);
    let mut count = 0;
    let mut examples = Vec::new();
    for (i, p) in points.iter().enumerate() {
        if outside(p) {
            count += 1;
            if examples.len() < MAX_EXAMPLES {
                examples.push((i, [p.x, p.y, p.z]));
            }
        }
    }
    (count > 0).then_some(FarOutliers {
        count,
        robust_min: lo,
        robust_max: hi,
        examples,
    })
}

/// Points far outside the bulk of a cloud ([`SampleError::FarOutliers`]).
#[derive(Debug, Clone, PartialEq)]
pub struct FarOutliers {
    /// How many.
    pub count: usize,
    /// The robust box (1 % quantile per axis).
    pub robust_min: [f64; 3],
    /// The robust box (99 % quantile per axis).
    pub robust_max: [f64; 3],
    /// The first few, `(point index, [x, y, z])`, in input order.
    pub examples: Vec<(usize, [f64; 3])>,
}

impl fmt::Display for FarOutliers {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let [x0, y0, z0] = self.robust_min;
        let [x1, y1, z1] = self.robust_max;
        write!(
            f,
            "{} point(s) lie far outside the bulk of the cloud (1-99 % box \
             ({x0:.4e}, {y0:.4e}, {z0:.4e}) .. ({x1:.4e}, {y1:.4e}, {z1:.4e})): ",
            self.count
        )?;
        for (k, (i, [x, y, z])) in self.examples.iter().enumerate() {
            let sep = if k == 0 { "" } else { ", " };
            write!(f, "{sep}point {i} at ({x:e}, {y:e}, {z:e})")?;
        }
        if self.count > self.examples.len() {
            write!(f, ", ...")?;
        }
        write!(
            f,
            "; drop them with --max-range M or --crop xmin,ymin,zmin,xmax,ymax,zmax"
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 40 x 40 grid on [0, 3.9]^2 with a little relief (not random: the test is exact).
    fn plane() -> Vec<Point3<f64>> {
        (0..1600)
            .map(|i| {
                let (x, y) = ((i % 40) as f64 * 0.1, (i / 40) as f64 * 0.1);
                Point3::new(x, y, 0.01 * (x * 3.0).sin())
            })
            .collect()
    }

    #[test]
    fn a_clean_cloud_has_no_far_outliers() {
        assert_eq!(far_outliers(&plane()), None);
    }

    #[test]
    fn far_outliers_are_named_by_index_and_value() {
        let mut pts = plane();
        pts.insert(7, Point3::new(1e5, 0.0, 0.0));
        pts.push(Point3::new(0.0, -1.7e308, 0.0));
        let found = far_outliers(&pts).expect("outliers");
        assert_eq!(found.count, 2);
        assert_eq!(
            found.examples,
            vec![(7, [1e5, 0.0, 0.0]), (1601, [0.0, -1.7e308, 0.0])]
        );
        let msg = found.to_string();
        assert!(msg.contains("point 7 at (1e5, 0e0, 0e0)"), "{msg}");
        assert!(msg.contains("--max-range"), "{msg}");
    }

    #[test]
    fn extent_check_brackets_the_radius() -> Result<(), ndt_core::CoreError> {
        let config = SamplerConfig::paper(); // radius 0.8: 4 .. 400
        let scaled = |s: f64| Cloud::new(plane().iter().map(|p| p * s).collect());
        // plane() spans 3.9: x 2 = 7.8 plausible, x 1 = 3.9 and x 1e-10 too small, x 200 too big.
        assert_eq!(check_extent(&scaled(2.0)?, &config), None);
        for s in [1.0, 1e-10, 200.0] {
            let w = check_extent(&scaled(s)?, &config).expect("warning");
            assert!((w.extent - 3.9 * s).abs() <= 1e-9 * s, "{s}: {w:?}");
            assert_eq!(w.expected(), (4.0, 400.0));
        }
        Ok(())
    }
}
