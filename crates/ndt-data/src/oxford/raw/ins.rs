//! `gps/ins.csv`: INS poses `SE3(northing, easting, down, roll, pitch, yaw)` in a NED world frame.

use std::path::Path;

use super::se3::{StampedPose, pose_from_components};
use crate::DataError;

/// Columns read from `ins.csv` (by header name; others are ignored).
const COLUMNS: [&str; 7] = [
    "timestamp",
    "northing",
    "easting",
    "down",
    "roll",
    "pitch",
    "yaw",
];

/// Reads `ins.csv`: the header names the columns (oxford.md section 6; any order), each row
/// becomes a pose of the INS in the world. Rows must be in non-decreasing time. Errors name the
/// file and line.
pub fn read_ins_csv(path: &Path) -> Result<Vec<StampedPose>, DataError> {
    let text = std::fs::read_to_string(path).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let err = |line, message: String| DataError::Line {
        path: path.to_path_buf(),
        line,
        message,
    };
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim_end_matches('\r')))
        .filter(|(_, l)| !l.trim().is_empty());
    let (header_line, header) = lines
        .next()
        .ok_or_else(|| err(1, "empty ins.csv: no header".into()))?;
    let names: Vec<&str> = header
        .trim_start_matches('\u{feff}')
        .split(',')
        .map(str::trim)
        .collect();
    let mut cols = [0usize; 7];
    for (slot, name) in cols.iter_mut().zip(COLUMNS) {
        *slot = names
            .iter()
            .position(|c| *c == name)
            .ok_or_else(|| err(header_line, format!("missing column `{name}` in header")))?;
    }
    let mut poses: Vec<StampedPose> = Vec::new();
    for (line, row) in lines {
        let fields: Vec<&str> = row.split(',').map(str::trim).collect();
        if fields.len() != names.len() {
            return Err(err(
                line,
                format!("expected {} columns, found {}", names.len(), fields.len()),
            ));
        }
        let timestamp = fields[cols[0]].parse::<i64>().map_err(|_| {
            err(
                line,
                format!("timestamp {:?} is not an integer", fields[cols[0]]),
            )
        })?;
        let mut c = [0.0; 6];
        for (k, value) in c.iter_mut().enumerate() {
            let field = fields[cols[k + 1]];
            *value = field
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| {
                    err(
                        line,
                        format!("{} {field:?} is not a finite number", COLUMNS[k + 1]),
                    )
                })?;
        }
        if poses.last().is_some_and(|p| p.timestamp > timestamp) {
            return Err(err(
                line,
                format!("timestamp {timestamp} goes back in time"),
            ));
        }
        poses.push(StampedPose {
            timestamp,
            world_from_sensor: pose_from_components(&c),
        });
    }
    if poses.len() < 2 {
        return Err(err(
            header_line,
            "ins.csv needs at least two poses to interpolate".into(),
        ));
    }
    Ok(poses)
}
