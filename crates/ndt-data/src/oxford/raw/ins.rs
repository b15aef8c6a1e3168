//! `gps/ins.csv`: INS poses `SE3(northing, easting, down, roll, pitch, yaw)` in a NED world frame.

use std::path::Path;

use ndt_places::CsvTable;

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
/// becomes a pose of the INS in the world. Rows must be in non-decreasing time. Read by
/// [`ndt_places::CsvTable`] (quoting, a UTF-8 BOM; a repeated column, a non-finite or
/// out-of-range number is an error); errors name the file, line and column.
pub fn read_ins_csv(path: &Path) -> Result<Vec<StampedPose>, DataError> {
    let table = CsvTable::read(path)?;
    let err = |line, message: String| DataError::Line {
        path: path.to_path_buf(),
        line,
        message,
    };
    let cols = COLUMNS
        .iter()
        .map(|name| table.require(&[name]))
        .collect::<Result<Vec<_>, _>>()?;
    let mut poses: Vec<StampedPose> = Vec::with_capacity(table.rows().len());
    for row in table.rows() {
        table.check_width(row)?;
        let timestamp = table.timestamp(row, &cols[0])?.as_micros();
        let mut c = [0.0; 6];
        for (value, col) in c.iter_mut().zip(&cols[1..]) {
            *value = table.number(row, col)?;
        }
        if poses.last().is_some_and(|p| p.timestamp > timestamp) {
            return Err(err(
                row.line(),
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
            table.header_line(),
            "ins.csv needs at least two poses to interpolate".into(),
        ));
    }
    Ok(poses)
}
