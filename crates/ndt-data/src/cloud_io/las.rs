//! ASPRS `.las` clouds through the `las` crate (LAS 1.0 to 1.4, any point format; LAZ is not
//! enabled).
//!
//! LAS stores each coordinate as an `i32` times a scale plus an offset. [`write_las`] puts the
//! offset at the centre of the bounding box and picks the finest power-of-ten scale, at most 1e-6,
//! for which the whole extent fits in an `i32`; reading gives every coordinate back within half a
//! scale step.
//!
//! Sizes: before the `las` crate reads anything, the point records (count x record length from
//! the offset to point data) and every extended VLR of the header are checked against the file
//! size; a header that declares more is a truncation. Limits: the file is read whole; the cloud
//! takes 24 bytes per point.

use std::io::Cursor;
use std::path::Path;

use las::{Builder, Reader, Writer};
use nalgebra::Point3;
use ndt_core::Cloud;

use super::{RawPoints, finish, format_err, read_nonempty, truncated};
use crate::DataError;
use crate::atomic::write_atomic;

fn las_err(path: &Path, e: las::Error) -> DataError {
    match &e {
        las::Error::Io(io) if io.kind() == std::io::ErrorKind::UnexpectedEof => {
            truncated(path, format!("LAS: {e}"))
        }
        _ => format_err(path, format!("LAS: {e}")),
    }
}

/// Reads a `.las` file's points (x, y, z after scale and offset).
///
/// Reads with the default [`CloudHygiene`](super::CloudHygiene): a point with a NaN or
/// infinite coordinate is an error naming it (dropped from an organised PCD only); see
/// [`read_cloud_with`](super::read_cloud_with) for other choices.
pub fn read_las(path: &Path) -> Result<Cloud, DataError> {
    super::read_cloud_as(path, super::CloudFormat::Las)
}

/// The points of [`read_las`], before hygiene.
pub(super) fn load_las(path: &Path) -> Result<RawPoints, DataError> {
    let bytes = read_nonempty(path)?;
    check_sizes(path, &bytes)?;
    let file_len = bytes.len();
    let mut reader = Reader::new(Cursor::new(bytes)).map_err(|e| las_err(path, e))?;
    let declared = reader.header().number_of_points();
    let record = u64::from(reader.header().point_format().len()).max(1);
    let fits = (file_len as u64 / record).min(declared);
    let mut points = Vec::with_capacity(usize::try_from(fits).unwrap_or(0));
    for point in reader.points() {
        let p = point.map_err(|e| las_err(path, e))?;
        points.push(Point3::new(p.x, p.y, p.z));
    }
    if (points.len() as u64) < declared {
        return Err(truncated(
            path,
            format!("header says {declared} points, read {}", points.len()),
        ));
    }
    finish(path, points)
}

fn le_u64(bytes: &[u8], at: usize) -> u64 {
    let mut b = [0u8; 8];
    b.copy_from_slice(&bytes[at..at + 8]);
    u64::from_le_bytes(b)
}

fn le_u32(bytes: &[u8], at: usize) -> u64 {
    u64::from(u32::from_le_bytes([
        bytes[at],
        bytes[at + 1],
        bytes[at + 2],
        bytes[at + 3],
    ]))
}

/// Checks the sizes a LAS header declares against the file before the `las` crate allocates
/// them (LAS 1.4 header offsets): the point records (offset to point data + count x record
/// length) and every extended VLR (60-byte header + its `u64` length). A file too short for the
/// header itself is left to the `las` crate's own error.
fn check_sizes(path: &Path, bytes: &[u8]) -> Result<(), DataError> {
    if bytes.len() < 227 || &bytes[..4] != b"LASF" {
        return Ok(());
    }
    let len = bytes.len() as u64;
    let minor = bytes[25];
    let offset = le_u32(bytes, 96);
    let record = u64::from(u16::from_le_bytes([bytes[105], bytes[106]]));
    let legacy = le_u32(bytes, 107);
    let extended = minor >= 4 && bytes.len() >= 375;
    let count = match extended {
        true if le_u64(bytes, 247) != 0 => le_u64(bytes, 247),
        _ => legacy,
    };
    let need = count
        .checked_mul(record)
        .and_then(|b| b.checked_add(offset));
    if need.is_none_or(|need| need > len) {
        return Err(truncated(
            path,
            format!(
                "LAS header declares {count} points of {record} bytes from byte {offset}, more \
                 than the file's {len} bytes hold"
            ),
        ));
    }
    if extended {
        let (mut at, n) = (le_u64(bytes, 235), le_u32(bytes, 243));
        for k in 0..n {
            let end = at.checked_add(60).filter(|&e| e <= len).ok_or_else(|| {
                truncated(
                    path,
                    format!("LAS extended VLR {k} of {n} starts past the end"),
                )
            })?;
            let data = le_u64(bytes, at as usize + 20);
            at = end.checked_add(data).filter(|&e| e <= len).ok_or_else(|| {
                truncated(
                    path,
                    format!("LAS extended VLR {k} declares {data} bytes, past the end of the file"),
                )
            })?;
        }
    }
    Ok(())
}

/// The finest power-of-ten scale (at most 1e-6) for which `half_extent / scale` fits in an i32
/// with a margin.
fn scale_for(half_extent: f64) -> f64 {
    let mut scale = 1e-6;
    while half_extent / scale > 2.0e9 {
        scale *= 10.0;
    }
    scale
}

/// Writes a `.las` (LAS 1.2, point format 0) atomically; see the module docs for the quantisation.
pub fn write_las(path: &Path, cloud: &Cloud) -> Result<(), DataError> {
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for p in cloud.points() {
        for (axis, v) in [p.x, p.y, p.z].into_iter().enumerate() {
            lo[axis] = lo[axis].min(v);
            hi[axis] = hi[axis].max(v);
        }
    }
    let mut builder = Builder::from((1, 2));
    let transform = |axis: usize| {
        let (offset, half) = if cloud.is_empty() {
            (0.0, 0.0)
        } else {
            ((lo[axis] + hi[axis]) / 2.0, (hi[axis] - lo[axis]) / 2.0)
        };
        las::Transform {
            scale: scale_for(half),
            offset,
        }
    };
    builder.transforms = las::Vector {
        x: transform(0),
        y: transform(1),
        z: transform(2),
    };
    builder.generating_software = "ndt-data".to_string();
    let header = builder.into_header().map_err(|e| las_err(path, e))?;
    let mut writer = Writer::new(Cursor::new(Vec::new()), header).map_err(|e| las_err(path, e))?;
    for p in cloud.points() {
        let point = las::Point {
            x: p.x,
            y: p.y,
            z: p.z,
            ..Default::default()
        };
        writer.write_point(point).map_err(|e| las_err(path, e))?;
    }
    let bytes = writer
        .into_inner()
        .map_err(|e| las_err(path, e))?
        .into_inner();
    write_atomic(path, &bytes)
}
