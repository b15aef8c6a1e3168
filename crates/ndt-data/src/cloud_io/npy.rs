//! numpy `.npy` clouds through `npyz`: a 2-D array `[N, C]` with `C >= 3` of `f4` or `f8` (either
//! byte order, C or Fortran order); the first three columns are `x y z`, the rest is ignored.
//!
//! Sizes: the header's shape times the item size must fit in 64 bits and in the file's data bytes,
//! checked before anything sized by the header is allocated. Limits: the file is read whole.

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
