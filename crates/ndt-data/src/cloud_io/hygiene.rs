//! [`CloudHygiene`]: what a reader does with the points it found before they become a
//! [`Cloud`]: points with a NaN or infinite coordinate ([`NonFinite`]), points beyond a range
//! from the sensor origin and points outside a crop box, each dropped point counted in a
//! [`HygieneReport`].
//!
//! Order: non-finite points first (the index in an error is the point's index in the file),
//! then `max_range_m`, then `crop`. A cloud left without points is an error naming the file and
//! the counts. The defaults drop nothing from a dense cloud, so every valid file reads as before.

use std::fmt;
use std::path::Path;
use std::str::FromStr;

use nalgebra::Point3;
use ndt_core::Cloud;

use crate::DataError;

/// What to do with a point that has a NaN or infinite coordinate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum NonFinite {
    /// Drop them from an organised PCD (`HEIGHT > 1`, where PCL and ROS drivers write NaN for
    /// "no return"), reject them everywhere else. The default.
    #[default]
    Auto,
    /// Drop them from every cloud, of every format (`--drop-non-finite`).
    Drop,
    /// Reject them in every cloud, organised PCDs included (`--keep-non-finite`).
    Reject,
}

/// An axis-aligned box in the cloud's frame and units, bounds inclusive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CropBox {
    /// Smallest x, y, z kept.
    pub min: [f64; 3],
    /// Largest x, y, z kept.
    pub max: [f64; 3],
}

impl CropBox {
    /// A box from its corners; an error unless every bound is finite and `min <= max`.
    pub fn new(min: [f64; 3], max: [f64; 3]) -> Result<Self, String> {
        if !min.iter().chain(&max).all(|v| v.is_finite()) {
            return Err(format!(
                "crop box bounds must be finite, got {min:?} .. {max:?}"
            ));
        }
        if let Some(axis) = (0..3).find(|&a| min[a] > max[a]) {
            return Err(format!(
                "crop box {}min {} is above {}max {}",
                ["x", "y", "z"][axis],
                min[axis],
                ["x", "y", "z"][axis],
                max[axis]
            ));
        }
        Ok(Self { min, max })
    }

    /// Whether `p` is inside (bounds included).
    pub fn contains(&self, p: &Point3<f64>) -> bool {
        (0..3).all(|a| self.min[a] <= p[a] && p[a] <= self.max[a])
    }
}

impl FromStr for CropBox {
    type Err = String;

    /// `xmin,ymin,zmin,xmax,ymax,zmax`.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let values: Vec<f64> = s
            .split(',')
            .map(|v| {
                v.trim()
                    .parse::<f64>()
                    .map_err(|_| format!("{v:?} is not a number"))
            })
            .collect::<Result<_, _>>()?;
        match values.as_slice() {
            &[x0, y0, z0, x1, y1, z1] => Self::new([x0, y0, z0], [x1, y1, z1]),
            _ => Err(format!(
                "a crop box is xmin,ymin,zmin,xmax,ymax,zmax (6 numbers), got {}",
                values.len()
            )),
        }
    }
}

impl fmt::Display for CropBox {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let [x0, y0, z0] = self.min;
        let [x1, y1, z1] = self.max;
        write!(f, "{x0},{y0},{z0},{x1},{y1},{z1}")
    }
}

/// The hygiene of one read: every field's default keeps every finite point.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CloudHygiene {
    /// Points with a NaN or infinite coordinate.
    pub non_finite: NonFinite,
    /// Drop points farther than this from the origin of the cloud's frame (the sensor for a
    /// scan), Euclidean, in the cloud's units; `None` keeps all. Must be finite and > 0.
    pub max_range_m: Option<f64>,
    /// Keep only the points inside this box; `None` keeps all.
    pub crop: Option<CropBox>,
}

/// What hygiene dropped from one cloud.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct HygieneReport {
    /// Points with a NaN or infinite coordinate, dropped.
    pub non_finite: usize,
    /// Finite points beyond `max_range_m`.
    pub beyond_range: usize,
    /// Points within range but outside the crop box.
    pub outside_crop: usize,
}

impl HygieneReport {
    /// Points dropped in all.
    pub fn dropped(&self) -> usize {
        self.non_finite + self.beyond_range + self.outside_crop
    }
}

impl std::ops::AddAssign for HygieneReport {
    /// Adds the counts of another read (e.g. the scans of one submap).
    fn add_assign(&mut self, other: Self) {
        self.non_finite += other.non_finite;
        self.beyond_range += other.beyond_range;
        self.outside_crop += other.outside_crop;
    }
}

impl fmt::Display for HygieneReport {
    /// `dropped 12 non-finite points, 3 beyond --max-range, 0 outside --crop`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "dropped {} non-finite points, {} beyond --max-range, {} outside --crop",
            self.non_finite, self.beyond_range, self.outside_crop
        )
    }
}

/// Points as a reader found them, before [`CloudHygiene`].
#[derive(Debug)]
pub(crate) struct RawPoints {
    pub points: Vec<Point3<f64>>,
    /// An organised PCD (`HEIGHT > 1`).
    pub organised: bool,
}

impl RawPoints {
    /// Marks the points as those of an organised cloud (or not).
    pub(crate) fn organised(self, organised: bool) -> Self {
        Self { organised, ..self }
    }
}

impl CloudHygiene {
    /// An error message unless `max_range_m` is finite and > 0.
    pub fn validate(&self) -> Result<(), String> {
        match self.max_range_m {
            Some(m) if !(m.is_finite() && m > 0.0) => {
                Err(format!("max range must be finite and > 0, got {m}"))
            }
            _ => Ok(()),
        }
    }

    /// The cloud of `raw` (read from `path`) after this hygiene, with what it dropped.
    pub(crate) fn apply(
        &self,
        path: &Path,
        raw: RawPoints,
    ) -> Result<(Cloud, HygieneReport), DataError> {
        self.validate().map_err(|message| DataError::Format {
            path: path.to_path_buf(),
            message,
        })?;
        let RawPoints {
            mut points,
            organised,
        } = raw;
        let finite = |p: &Point3<f64>| p.x.is_finite() && p.y.is_finite() && p.z.is_finite();
        let drop_non_finite = match self.non_finite {
            NonFinite::Auto => organised,
            NonFinite::Drop => true,
            NonFinite::Reject => false,
        };
        let mut report = HygieneReport::default();
        if drop_non_finite {
            let before = points.len();
            points.retain(finite);
            report.non_finite = before - points.len();
        } else if let Some(index) = points.iter().position(|p| !finite(p)) {
            let p = points[index];
            return Err(DataError::NonFinitePoint {
                path: path.to_path_buf(),
                index,
                x: p.x,
                y: p.y,
                z: p.z,
            });
        }
        if let Some(max) = self.max_range_m {
            let before = points.len();
            points.retain(|p| p.coords.norm() <= max);
            report.beyond_range = before - points.len();
        }
        if let Some(crop) = &self.crop {
            let before = points.len();
            points.retain(|p| crop.contains(p));
            report.outside_crop = before - points.len();
        }
        if points.is_empty() {
            return Err(DataError::Empty {
                path: path.to_path_buf(),
                what: format!("no points left: {report}"),
            });
        }
        let cloud = Cloud::new(points).map_err(|source| DataError::InvalidCloud {
            path: path.to_path_buf(),
            source,
        })?;
        Ok((cloud, report))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn raw(points: &[[f64; 3]], organised: bool) -> RawPoints {
        RawPoints {
            points: points.iter().map(|&p| Point3::from(p)).collect(),
            organised,
        }
    }

    const NAN: f64 = f64::NAN;

    #[test]
    fn auto_drops_from_organised_clouds_only() -> Result<(), DataError> {
        let pts = [[1.0, 2.0, 3.0], [NAN, NAN, NAN], [4.0, 5.0, 6.0]];
        let path = Path::new("x.pcd");
        let (cloud, report) = CloudHygiene::default().apply(path, raw(&pts, true))?;
        assert_eq!(cloud.len(), 2);
        assert_eq!(report.non_finite, 1);
        let err = CloudHygiene::default()
            .apply(path, raw(&pts, false))
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(err.starts_with("x.pcd: point 1 is not finite"), "{err}");
        assert!(err.contains("--drop-non-finite"), "{err}");
        let reject = CloudHygiene {
            non_finite: NonFinite::Reject,
            ..CloudHygiene::default()
        };
        assert!(reject.apply(path, raw(&pts, true)).is_err());
        let drop = CloudHygiene {
            non_finite: NonFinite::Drop,
            ..CloudHygiene::default()
        };
        assert_eq!(drop.apply(path, raw(&pts, false))?.1.non_finite, 1);
        Ok(())
    }

    #[test]
    fn range_then_crop_are_counted_separately() -> Result<(), DataError> {
        // Norms 1, 5, 13 (3-4-12), 2: range 6 drops the third; the crop x <= 1.5 the second.
        let pts = [
            [1.0, 0.0, 0.0],
            [3.0, 4.0, 0.0],
            [3.0, 4.0, 12.0],
            [0.0, 2.0, 0.0],
        ];
        let hygiene = CloudHygiene {
            max_range_m: Some(6.0),
            crop: Some(
                "-10,-10,-10,1.5,10,10"
                    .parse()
                    .map_err(|m| DataError::Format {
                        path: "crop".into(),
                        message: m,
                    })?,
            ),
            ..CloudHygiene::default()
        };
        let (cloud, report) = hygiene.apply(Path::new("c.bin"), raw(&pts, false))?;
        assert_eq!(
            cloud.points(),
            &[Point3::new(1.0, 0.0, 0.0), Point3::new(0.0, 2.0, 0.0)]
        );
        assert_eq!(
            report,
            HygieneReport {
                non_finite: 0,
                beyond_range: 1,
                outside_crop: 1
            }
        );
        // The range bound is inclusive.
        let exact = CloudHygiene {
            max_range_m: Some(5.0),
            ..CloudHygiene::default()
        };
        assert_eq!(
            exact
                .apply(Path::new("c.bin"), raw(&pts, false))?
                .1
                .beyond_range,
            1
        );
        Ok(())
    }

    #[test]
    fn an_emptied_cloud_is_an_error_naming_the_file() {
        let hygiene = CloudHygiene {
            max_range_m: Some(0.5),
            ..CloudHygiene::default()
        };
        let err = hygiene
            .apply(Path::new("far.bin"), raw(&[[1.0, 0.0, 0.0]], false))
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(
            err.starts_with("far.bin: empty file (no points left"),
            "{err}"
        );
        assert!(err.contains("1 beyond --max-range"), "{err}");
    }

    #[test]
    fn crop_boxes_parse_and_refuse_nonsense() {
        let b: Result<CropBox, _> = "-1, -2, -3, 1, 2, 3".parse();
        assert_eq!(
            b,
            Ok(CropBox {
                min: [-1.0, -2.0, -3.0],
                max: [1.0, 2.0, 3.0]
            })
        );
        for bad in ["1,2,3", "0,0,0,1,1,x", "2,0,0,1,1,1", "0,0,0,inf,1,1", ""] {
            assert!(bad.parse::<CropBox>().is_err(), "{bad}");
        }
        for m in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            let h = CloudHygiene {
                max_range_m: Some(m),
                ..CloudHygiene::default()
            };
            assert!(h.validate().is_err(), "{m}");
        }
    }
}
