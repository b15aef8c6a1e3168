//! Sensor extrinsics (oxford.md section 6): one line `x y z roll pitch yaw`, the sensor pose in
//! the vehicle frame. Built-in SDK defaults, or read from `<dir>/lms_front.txt` and `<dir>/ins.txt`.

use std::path::Path;

use nalgebra::Isometry3;

use super::se3::pose_from_components;
use crate::DataError;

/// The extrinsics the dense submaps need.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Extrinsics {
    /// `lms_front.txt`: `x y z roll pitch yaw` of the front LMS in the vehicle frame.
    pub lms_front: [f64; 6],
    /// `ins.txt`: `x y z roll pitch yaw` of the INS in the vehicle frame.
    pub ins: [f64; 6],
}

impl Default for Extrinsics {
    /// The RobotCar SDK values.
    fn default() -> Self {
        Self {
            lms_front: [1.7589, 0.2268, 1.0411, -0.0437, -1.4572, 0.0356],
            ins: [-1.7132, 0.1181, 1.1948, -0.0125, 0.0400, 0.0050],
        }
    }
}

impl Extrinsics {
    /// Reads `lms_front.txt` and `ins.txt` from `dir`; a file that is absent keeps its default.
    pub fn from_dir(dir: &Path) -> Result<Self, DataError> {
        let mut out = Self::default();
        for (name, slot) in [
            ("lms_front.txt", &mut out.lms_front),
            ("ins.txt", &mut out.ins),
        ] {
            let path = dir.join(name);
            if path.exists() {
                *slot = read_extrinsics_file(&path)?;
            }
        }
        Ok(out)
    }

    /// `G = SE3(ins)^-1 * SE3(lms_front)`: the lidar pose in the INS frame.
    pub fn ins_from_lms_front(&self) -> Isometry3<f64> {
        pose_from_components(&self.ins).inverse() * pose_from_components(&self.lms_front)
    }
}

/// Reads one extrinsics file: the first non-blank line holds six numbers separated by spaces
/// (or commas).
pub fn read_extrinsics_file(path: &Path) -> Result<[f64; 6], DataError> {
    let text = std::fs::read_to_string(path).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let (line, content) = text
        .lines()
        .enumerate()
        .find(|(_, l)| !l.trim().is_empty())
        .ok_or_else(|| DataError::Line {
            path: path.to_path_buf(),
            line: 1,
            message: "empty extrinsics file: expected `x y z roll pitch yaw`".into(),
        })?;
    let err = |message: String| DataError::Line {
        path: path.to_path_buf(),
        line: line + 1,
        message,
    };
    let values: Vec<f64> = content
        .split(|c: char| c.is_whitespace() || c == ',')
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.parse::<f64>()
                .map_err(|_| err(format!("{s:?} is not a number")))
        })
        .collect::<Result<_, _>>()?;
    <[f64; 6]>::try_from(values.as_slice()).map_err(|_| {
        err(format!(
            "expected 6 values `x y z roll pitch yaw`, found {}",
            values.len()
        ))
    })
}
