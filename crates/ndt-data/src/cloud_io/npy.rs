//! numpy `.npy` clouds through `npyz`: a 2-D array `[N, C]` with `C >= 3` of `f4` or `f8` (either
//! byte order, C or Fortran order); the first three columns are `x y z`, the rest is ignored.
//!
//! Sizes: the header's length must fit in the file, and its shape times the item size in 64 bits
//! and in the file's data bytes, checked before anything sized by the header is allocated. Limits: the file is read whole.

use std::path::Path;

use nalgebra::Point3;
use ndt_core::Cloud;
use npyz::{DType, NpyFile, Order, TypeChar, WriterBuilder};

use super::{RawPoints, finish, format_err, read_nonempty, truncated};
use crate::DataError;
use crate::atomic::write_atomic;

/// Reads a `.npy` cloud `[N, >=3]` (f32 or f64).
///
/// Reads with the default [`CloudHygiene`](super::CloudHygiene): a point with a NaN or
/// infinite coordinate is an error naming it (dropped from an organised PCD only); see
/// [`read_cloud_with`](super::read_cloud_with) for other choices.
pub fn read_npy(path: &Path) -> Result<Cloud, DataError> {
    super::read_cloud_as(path, super::CloudFormat::Npy)
}

/// The points of [`read_npy`], before hygiene.
pub(super) fn load_npy(path: &Path) -> Result<RawPoints, DataError> {
    let bytes = read_nonempty(path)?;
    check_header_len(path, &bytes)?;
    let npy = NpyFile::new(&bytes[..]).map_err(|e| {
        if e.kind() == std::io::ErrorKind::UnexpectedEof {
            truncated(path, format!("npy header: {e}"))
        } else {
            format_err(path, format!("npy header: {e}"))
        }
    })?;
    let (n, cols) = match *npy.shape() {
        [n, c] if c >= 3 => (n, c),
        ref s => {
            return Err(format_err(
                path,
                format!("npy shape {s:?}, expected [N, C] with C >= 3"),
            ));
        }
    };
    let elem = match npy.dtype() {
        DType::Plain(ts)
            if ts.type_char() == TypeChar::Float && matches!(ts.size_field(), 4 | 8) =>
        {
            ts.size_field()
        }
        other => {
            return Err(format_err(
                path,
                format!("npy dtype {} is not f4 or f8", other.descr()),
            ));
        }
    };
    // Check the payload length before any allocation sized by the header.
    let header_len = bytes.len() - npy.into_inner().len();
    let data_len = (bytes.len() - header_len) as u64;
    let need = n.checked_mul(cols).and_then(|v| v.checked_mul(elem));
    match need {
        Some(need) if need <= data_len => {}
        _ => {
            return Err(truncated(
                path,
                format!(
                    "shape [{n}, {cols}] of {elem}-byte floats needs more than the {data_len} data bytes"
                ),
            ));
        }
    }
    let npy = NpyFile::new(&bytes[..]).map_err(|e| format_err(path, format!("npy: {e}")))?;
    let order = npy.order();
    let read_err = |e: std::io::Error| format_err(path, format!("npy data: {e}"));
    let values: Vec<f64> = if elem == 8 {
        npy.into_vec::<f64>().map_err(read_err)?
    } else {
        npy.into_vec::<f32>()
            .map_err(read_err)?
            .into_iter()
            .map(f64::from)
            .collect()
    };
    let (n, cols) = (n as usize, cols as usize);
    let at = |row: usize, col: usize| match order {
        Order::C => values[row * cols + col],
        Order::Fortran => values[col * n + row],
    };
    finish(
        path,
        (0..n)
            .map(|i| Point3::new(at(i, 0), at(i, 1), at(i, 2)))
            .collect(),
    )
}

/// Checks the header length the preamble declares (2 bytes in version 1, 4 in versions 2 and
/// 3) against the file before `npyz` allocates a buffer of that size (a 4-byte length of a few
/// hundred MB in a 1 KB file was found by `cargo xtask fuzz`), and that the shape's element
/// count fits in 64 bits (an overflow in `npyz`, found the same way).
fn check_header_len(path: &Path, bytes: &[u8]) -> Result<(), DataError> {
    let (len, start) = match (bytes.get(6), bytes.get(8..12)) {
        (Some(1), Some(b)) => (u64::from(u16::from_le_bytes([b[0], b[1]])), 10u64),
        (Some(2 | 3), Some(b)) => (u64::from(u32::from_le_bytes([b[0], b[1], b[2], b[3]])), 12),
        // Anything else is npyz's to refuse (bad magic, unknown version, too short).
        _ => return Ok(()),
    };
    let have = bytes.len() as u64;
    if start + len > have {
        return Err(truncated(
            path,
            format!("npy header declares {len} bytes, the file holds {have} in all"),
        ));
    }
    // npyz multiplies the shape's dimensions unchecked (a panic in a debug build, a wrapped
    // count in a release build): refuse a shape whose element count overflows 64 bits first.
    let header = &bytes[start as usize..(start + len) as usize];
    if let Some(dims) = shape_dims(header)
        && dims
            .iter()
            .try_fold(1u64, |acc, &d| acc.checked_mul(d))
            .is_none()
    {
        return Err(format_err(
            path,
            format!("npy shape {dims:?} has more than 2^64 elements"),
        ));
    }
    Ok(())
}

/// The integers of the header's `'shape': (...)` tuple, if it has that form.
fn shape_dims(header: &[u8]) -> Option<Vec<u64>> {
    let text = std::str::from_utf8(header).ok()?;
    let after = &text[text.find("'shape'")? + "'shape'".len()..];
    let open = after.find('(')?;
    let close = after[open..].find(')')? + open;
    after[open + 1..close]
        .split(',')
        .map(str::trim)
        .filter(|d| !d.is_empty())
        .map(|d| d.trim_end_matches('L').parse::<u64>().ok())
        .collect()
}

/// Writes a `.npy` cloud `[N, 3]` of little-endian f64 in C order, atomically.
pub fn write_npy(path: &Path, cloud: &Cloud) -> Result<(), DataError> {
    let io = |source| DataError::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut bytes = Vec::with_capacity(128 + cloud.len() * 24);
    let mut writer = npyz::WriteOptions::<f64>::new()
        .default_dtype()
        .shape(&[cloud.len() as u64, 3])
        .writer(&mut bytes)
        .begin_nd()
        .map_err(io)?;
    writer
        .extend(cloud.points().iter().flat_map(|p| [p.x, p.y, p.z]))
        .map_err(io)?;
    writer.finish().map_err(io)?;
    write_atomic(path, &bytes)
}
