//! ASPRS `.las` clouds through the `las` crate (LAS 1.0 to 1.4, any point format; LAZ is not
//! enabled).
//!
//! LAS stores each coordinate as an `i32` times a scale plus an offset. [`write_las`] puts the
//! offset at the centre of the bounding box and picks the finest power-of-ten scale, at most 1e-6,
//! for which the whole extent fits in an `i32`; reading gives every coordinate back within half a
//! scale step.

use std::io::Cursor;
use std::path::Path;

use las::{Builder, Reader, Writer};
use nalgebra::Point3;
use ndt_core::Cloud;

use super::{finish, format_err, read_nonempty, truncated};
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
pub fn read_las(path: &Path) -> Result<Cloud, DataError> {
    let bytes = read_nonempty(path)?;
    let mut reader = Reader::new(Cursor::new(bytes)).map_err(|e| las_err(path, e))?;
    let declared = reader.header().number_of_points();
    let mut points = Vec::with_capacity(usize::try_from(declared.min(1 << 24)).unwrap_or(0));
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
