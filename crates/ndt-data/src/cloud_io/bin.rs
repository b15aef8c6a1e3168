//! Headerless `.bin` clouds: PointNetVLAD (float64 `x y z`) and KITTI/velodyne (float32
//! `x y z intensity`), both little-endian.

use std::path::Path;

use nalgebra::Point3;
use ndt_core::Cloud;

use super::{finish, le_f32, le_f64, read_nonempty, truncated};
use crate::DataError;
use crate::atomic::write_atomic_with;

/// Bytes per PointNetVLAD point (3 x f64).
const PNV_POINT_BYTES: usize = 24;
/// Bytes per KITTI point (4 x f32).
const KITTI_POINT_BYTES: usize = 16;

/// Reads a PointNetVLAD `.bin`: raw little-endian float64 `[N, 3]`, no header.
pub fn read_pointnetvlad_bin(path: &Path) -> Result<Cloud, DataError> {
    let bytes = read_nonempty(path)?;
    if !bytes.len().is_multiple_of(PNV_POINT_BYTES) {
        let hint = if bytes.len().is_multiple_of(KITTI_POINT_BYTES) {
            " (it is a multiple of 16: if this is a KITTI/velodyne float32 x,y,z,i file, \
             read it as kitti-bin)"
        } else {
            ""
        };
        return Err(truncated(
            path,
            format!(
                "{} bytes is not a multiple of {PNV_POINT_BYTES} (float64 x,y,z){hint}",
                bytes.len()
            ),
        ));
    }
    let points = bytes
        .chunks_exact(PNV_POINT_BYTES)
        .map(|p| Point3::new(le_f64(p, 0), le_f64(p, 8), le_f64(p, 16)))
        .collect();
    finish(path, points)
}

/// Reads a KITTI/velodyne `.bin`: raw little-endian float32 `[N, 4]` (`x y z intensity`), no
/// header. The intensity is dropped.
pub fn read_kitti_bin(path: &Path) -> Result<Cloud, DataError> {
    let bytes = read_nonempty(path)?;
    if !bytes.len().is_multiple_of(KITTI_POINT_BYTES) {
        return Err(truncated(
            path,
            format!(
                "{} bytes is not a multiple of {KITTI_POINT_BYTES} (float32 x,y,z,intensity)",
                bytes.len()
            ),
        ));
    }
    let points = bytes
        .chunks_exact(KITTI_POINT_BYTES)
        .map(|p| {
            Point3::new(
                f64::from(le_f32(p, 0)),
                f64::from(le_f32(p, 4)),
                f64::from(le_f32(p, 8)),
            )
        })
        .collect();
    finish(path, points)
}

/// Writes a PointNetVLAD `.bin` (raw little-endian float64 `[N, 3]`), atomically. Also the
/// format of the dense float64 submaps of the dataset generators.
pub fn write_pointnetvlad_bin(path: &Path, cloud: &Cloud) -> Result<(), DataError> {
    write_f64_bin(path, cloud.points().iter().flat_map(|p| [p.x, p.y, p.z]))
}

/// Writes raw little-endian float64 values, no header, atomically: the one writer of every
/// float64 `.bin` (PointNetVLAD clouds, dense submaps, RobotCar `lms_front` scans).
pub fn write_f64_bin(path: &Path, values: impl Iterator<Item = f64>) -> Result<(), DataError> {
    let bytes: Vec<u8> = values.flat_map(f64::to_le_bytes).collect();
    write_atomic_with(path, |w| w.write_all(&bytes))
}

/// Writes a KITTI/velodyne `.bin` (raw little-endian float32 `[N, 4]`, intensity 0), atomically.
/// Coordinates are rounded to f32.
pub fn write_kitti_bin(path: &Path, cloud: &Cloud) -> Result<(), DataError> {
    let mut bytes = Vec::with_capacity(cloud.len() * KITTI_POINT_BYTES);
    for p in cloud.points() {
        for v in [p.x as f32, p.y as f32, p.z as f32, 0.0] {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
    }
    write_atomic_with(path, |w| w.write_all(&bytes))
}
