//! Headerless `.bin` clouds: PointNetVLAD (float64 `x y z`) and KITTI/velodyne (float32
//! `x y z intensity`), both little-endian.
//!
//! A file whose size divides by 48 fits both layouts. Read as PointNetVLAD, such a file is
//! refused with a hint to read it as kitti-bin when its values are nonsense as float64 but
//! plausible as float32 (see `looks_like_kitti`); otherwise it is read as asked.
//! Limits: the file is read whole (its size, plus 24 bytes per point for the cloud).

use std::path::Path;

use nalgebra::Point3;
use ndt_core::Cloud;

use super::{RawPoints, finish, format_err, le_f32, le_f64, read_nonempty, truncated};
use crate::DataError;
use crate::atomic::write_atomic_with;

/// Bytes per PointNetVLAD point (3 x f64).
const PNV_POINT_BYTES: usize = 24;
/// Bytes per KITTI point (4 x f32).
const KITTI_POINT_BYTES: usize = 16;

/// Reads a PointNetVLAD `.bin`: raw little-endian float64 `[N, 3]`, no header.
///
/// Reads with the default [`CloudHygiene`](super::CloudHygiene): a point with a NaN or
/// infinite coordinate is an error naming it (dropped from an organised PCD only); see
/// [`read_cloud_with`](super::read_cloud_with) for other choices.
pub fn read_pointnetvlad_bin(path: &Path) -> Result<Cloud, DataError> {
    super::read_cloud_as(path, super::CloudFormat::PointNetVladBin)
}

/// The points of [`read_pointnetvlad_bin`], before hygiene.
pub(super) fn load_pointnetvlad_bin(path: &Path) -> Result<RawPoints, DataError> {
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
    if bytes.len().is_multiple_of(KITTI_POINT_BYTES) && looks_like_kitti(&bytes) {
        return Err(format_err(
            path,
            format!(
                "{} bytes read as PointNetVLAD float64 x,y,z give subnormal, huge or non-finite \
                 coordinates, while as KITTI/velodyne float32 x,y,z,intensity every value is \
                 plausible: read it as kitti-bin (--input-format kitti-bin)",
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

/// Whether `bytes` (a multiple of 48) are nonsense as float64 but plausible as KITTI float32
/// `x y z intensity`: some float64 is non-finite, subnormal-small (a nonzero magnitude below
/// 1e-30: the high half of a float64 is then a float32 intensity of 0 or a coordinate near 0) or
/// above 1e15, while every float32 is finite with coordinates within 1e6 and intensities within
/// [0, 1e6]. No real float64 cloud holds such values, so a float64 file is never refused.
fn looks_like_kitti(bytes: &[u8]) -> bool {
    let implausible_f64 = (0..bytes.len() / 8).any(|k| {
        let v = le_f64(bytes, 8 * k).abs();
        !v.is_finite() || (v != 0.0 && v < 1e-30) || v > 1e15
    });
    implausible_f64
        && bytes.chunks_exact(KITTI_POINT_BYTES).all(|p| {
            let [x, y, z, i] = [0, 4, 8, 12].map(|o| le_f32(p, o));
            [x, y, z].iter().all(|c| c.is_finite() && c.abs() <= 1e6)
                && i.is_finite()
                && (0.0..=1e6).contains(&i)
        })
}

/// Reads a KITTI/velodyne `.bin`: raw little-endian float32 `[N, 4]` (`x y z intensity`), no
/// header. The intensity is dropped.
///
/// Reads with the default [`CloudHygiene`](super::CloudHygiene): a point with a NaN or
/// infinite coordinate is an error naming it (dropped from an organised PCD only); see
/// [`read_cloud_with`](super::read_cloud_with) for other choices.
pub fn read_kitti_bin(path: &Path) -> Result<Cloud, DataError> {
    super::read_cloud_as(path, super::CloudFormat::KittiBin)
}

/// The points of [`read_kitti_bin`], before hygiene.
pub(super) fn load_kitti_bin(path: &Path) -> Result<RawPoints, DataError> {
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
