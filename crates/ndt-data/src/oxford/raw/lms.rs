//! `lms_front/<timestamp>.bin` scans (float64 `x, y, reflectance` triples in the scan plane,
//! metres) and `lms_front.timestamps` (lines `<UNIX us> <chunk>`).

use std::path::Path;

use crate::DataError;

/// One line of `lms_front.timestamps`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ScanStamp {
    /// UNIX microseconds: the scan file stem.
    pub timestamp: i64,
    /// The chunk the scan belongs to.
    pub chunk: i64,
    /// 1-based line in the timestamps file.
    pub line: usize,
}

/// Reads a `.timestamps` file: `<UNIX us> <chunk>` per line (chunk optional, default 1).
pub fn read_timestamps(path: &Path) -> Result<Vec<ScanStamp>, DataError> {
    let text = std::fs::read_to_string(path).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let mut out = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = i + 1;
        let mut parts = raw.split_whitespace();
        let Some(ts) = parts.next() else { continue };
        let err = |message: String| DataError::Line {
            path: path.to_path_buf(),
            line,
            message,
        };
        let timestamp = ts
            .parse::<i64>()
            .map_err(|_| err(format!("timestamp {ts:?} is not an integer")))?;
        let chunk = match parts.next() {
            Some(c) => c
                .parse::<i64>()
                .map_err(|_| err(format!("chunk {c:?} is not an integer")))?,
            None => 1,
        };
        out.push(ScanStamp {
            timestamp,
            chunk,
            line,
        });
    }
    Ok(out)
}

/// Reads one scan: the `(x, y)` of every point (reflectance dropped). The size must be a whole
/// number of 24-byte points and every value finite.
pub fn read_scan(path: &Path) -> Result<Vec<[f64; 2]>, DataError> {
    let bytes = std::fs::read(path).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    if !bytes.len().is_multiple_of(24) {
        return Err(DataError::Truncated {
            path: path.to_path_buf(),
            message: format!(
                "{} bytes is not a whole number of 24-byte points (float64 x, y, reflectance)",
                bytes.len()
            ),
        });
    }
    let f = |k: usize| {
        let mut b = [0u8; 8];
        b.copy_from_slice(&bytes[k * 8..k * 8 + 8]);
        f64::from_le_bytes(b)
    };
    let points: Vec<[f64; 2]> = (0..bytes.len() / 24)
        .map(|i| [f(3 * i), f(3 * i + 1)])
        .collect();
    if let Some(index) = points
        .iter()
        .position(|p| !(p[0].is_finite() && p[1].is_finite()))
    {
        return Err(DataError::Format {
            path: path.to_path_buf(),
            message: format!("point {index} is not finite"),
        });
    }
    Ok(points)
}
