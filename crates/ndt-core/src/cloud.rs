//! [`Cloud`]: a point cloud whose every point is finite (parse, don't validate).

use nalgebra::Point3;

use crate::CoreError;

/// A point cloud in some frame (metres for dense submaps, normalised units for the PointNetVLAD
/// benchmark clouds). Every point is finite: the only constructor checks it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Cloud {
    points: Vec<Point3<f64>>,
}

impl Cloud {
    /// Builds a cloud, rejecting any NaN or infinite coordinate.
    pub fn new(points: Vec<Point3<f64>>) -> Result<Self, CoreError> {
        if let Some((index, p)) = points
            .iter()
            .enumerate()
            .find(|(_, p)| !(p.x.is_finite() && p.y.is_finite() && p.z.is_finite()))
        {
            return Err(CoreError::NonFinitePoint {
                index,
                x: p.x,
                y: p.y,
                z: p.z,
            });
        }
        Ok(Self { points })
    }

    /// Builds a cloud from interleaved `[x, y, z, x, y, z, ...]` values.
    pub fn from_xyz(xyz: &[f64]) -> Result<Self, CoreError> {
        Self::new(
            xyz.chunks_exact(3)
                .map(|c| Point3::new(c[0], c[1], c[2]))
                .collect(),
        )
    }

    /// The points.
    pub fn points(&self) -> &[Point3<f64>] {
        &self.points
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// True if the cloud has no point.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Consumes the cloud, returning its points.
    pub fn into_points(self) -> Vec<Point3<f64>> {
        self.points
    }
}
