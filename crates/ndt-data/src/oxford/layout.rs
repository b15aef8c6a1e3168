//! The PointNetVLAD `benchmark_datasets/` layout (oxford.md section 1): run folders, the location
//! CSVs (`timestamp,northing,easting`), submap `.bin` files and the official NDT cell files.

use std::path::{Path, PathBuf};

use ndt_places::{CsvTable, PlacesError, Position, Timestamp};

use crate::DataError;
use crate::oxford::report::{BadInput, Skipped};

/// The two submap sets of every run.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "snake_case")]
pub enum SubmapSet {
    /// `pointcloud_20m_10overlap`: a submap every 10 m (training tuples).
    Training,
    /// `pointcloud_20m`: disjoint submaps (evaluation database and queries).
    Test,
}

impl SubmapSet {
    /// Folder of the benchmark (or dense) submap `.bin` files.
    pub const fn cloud_dir(self) -> &'static str {
        match self {
            Self::Training => "pointcloud_20m_10overlap",
            Self::Test => "pointcloud_20m",
        }
    }

    /// Name of the location CSV beside the folder.
    pub const fn csv_name(self) -> &'static str {
        match self {
            Self::Training => "pointcloud_locations_20m_10overlap.csv",
            Self::Test => "pointcloud_locations_20m.csv",
        }
    }

    /// Folder of the official NDT-Transformer cell files (oxford.md section 5).
    pub fn ndt_dir(self) -> &'static str {
        match self {
            Self::Training => "output_files_2k",
            Self::Test => "output_files_2k_20",
        }
    }
}

/// The header of the PointNetVLAD location CSVs.
pub const LOCATIONS_CSV_HEADER: &str = "timestamp,northing,easting";

/// One row of a location CSV.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Location {
    /// 0-based data row in the CSV (the header is not a row); the `<row>` of `cloud_<row>_ndt.bin`.
    pub row: usize,
    /// The submap's file stem: UNIX microseconds of its first lidar scan.
    pub timestamp: Timestamp,
    /// UTM position of the submap centroid.
    pub position: Position,
    /// 1-based line of the row in the CSV (for messages).
    pub line: usize,
}

/// How the sets name a place (the `"query"` field of the pickles).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PlaceNaming {
    /// PointNetVLAD: `oxford/<run>/pointcloud_20m_10overlap/<timestamp>.bin`.
    #[default]
    Benchmark,
    /// NDT-Transformer: `oxford/<run>/output_files_2k/cloud_<row>_ndt.bin`.
    NdtCells,
}

impl PlaceNaming {
    /// The relative path (always `/`-separated) of a place.
    pub fn file(self, run: &str, set: SubmapSet, location: &Location) -> String {
        match self {
            Self::Benchmark => {
                format!(
                    "oxford/{run}/{}/{}.bin",
                    set.cloud_dir(),
                    location.timestamp
                )
            }
            Self::NdtCells => format!(
                "oxford/{run}/{}/cloud_{}_ndt.bin",
                set.ndt_dir(),
                location.row
            ),
        }
    }
}

/// A `benchmark_datasets/` folder (the one holding `oxford/`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BenchmarkLayout {
    root: PathBuf,
}

impl BenchmarkLayout {
    /// The layout rooted at `root` (the folder that holds `oxford/`).
    pub fn new(root: impl Into<PathBuf>) -> Self {
        Self { root: root.into() }
    }

    /// The root folder.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// `<root>/oxford`.
    pub fn runs_dir(&self) -> PathBuf {
        self.root.join("oxford")
    }

    /// The run folders, sorted by name (hidden entries and plain files left out), as the
    /// official `sorted(os.listdir(...))`.
    pub fn list_runs(&self) -> Result<Vec<String>, DataError> {
        let dir = self.runs_dir();
        let io = |source| DataError::Io {
            path: dir.clone(),
            source,
        };
        let mut runs = Vec::new();
        for entry in std::fs::read_dir(&dir).map_err(io)? {
            let entry = entry.map_err(io)?;
            let name = entry.file_name().to_string_lossy().into_owned();
            if !name.starts_with('.') && entry.path().is_dir() {
                runs.push(name);
            }
        }
        runs.sort();
        Ok(runs)
    }

    /// `<root>/oxford/<run>`.
    pub fn run_dir(&self, run: &str) -> PathBuf {
        self.runs_dir().join(run)
    }

    /// The location CSV of a run's set.
    pub fn csv_path(&self, run: &str, set: SubmapSet) -> PathBuf {
        self.run_dir(run).join(set.csv_name())
    }

    /// The submap `.bin` of a row.
    pub fn submap_path(&self, run: &str, set: SubmapSet, timestamp: Timestamp) -> PathBuf {
        self.run_dir(run)
            .join(set.cloud_dir())
            .join(format!("{timestamp}.bin"))
    }

    /// The official NDT cell file of a row.
    pub fn ndt_cells_path(&self, run: &str, set: SubmapSet, row: usize) -> PathBuf {
        self.run_dir(run)
            .join(set.ndt_dir())
            .join(format!("cloud_{row}_ndt.bin"))
    }

    /// The path of a place's file (its `/`-separated relative path) under the root.
    pub fn resolve(&self, relative: &str) -> PathBuf {
        relative
            .split('/')
            .fold(self.root.clone(), |p, part| p.join(part))
    }

    /// Reads the location CSV of a run's set; see [`read_locations_csv`].
    pub fn read_locations(
        &self,
        run: &str,
        set: SubmapSet,
        policy: BadInput,
        skipped: &mut Vec<Skipped>,
    ) -> Result<Vec<Location>, DataError> {
        read_locations_csv(&self.csv_path(run, set), policy, skipped)
    }
}

/// Reads a location CSV: a header naming at least `timestamp`, `northing` and `easting` (any
/// order and case, extra columns ignored, surrounding spaces, quoted fields, a UTF-8 BOM and CRLF
/// tolerated; read by [`ndt_places::CsvTable`]), then one row per submap; blank lines are
/// ignored. A malformed row (wrong field count, a timestamp that is no 64-bit integer, a
/// non-finite or out-of-range position) is an error naming the file, line and column, or with
/// [`BadInput::Skip`] a [`Skipped`] entry (the row is left out; the other rows keep their `row`
/// numbers). A missing file, a missing or repeated column is always an error.
pub fn read_locations_csv(
    path: &Path,
    policy: BadInput,
    skipped: &mut Vec<Skipped>,
) -> Result<Vec<Location>, DataError> {
    let table = CsvTable::read(path)?;
    let (ts_col, n_col, e_col) = (
        table.require(&["timestamp"])?,
        table.require(&["northing"])?,
        table.require(&["easting"])?,
    );
    let mut rows = Vec::with_capacity(table.rows().len());
    for (row, record) in table.rows().iter().enumerate() {
        let parsed = (|| -> Result<Location, PlacesError> {
            table.check_width(record)?;
            Ok(Location {
                row,
                timestamp: table.timestamp(record, &ts_col)?,
                position: Position::new(
                    table.number(record, &n_col)?,
                    table.number(record, &e_col)?,
                ),
                line: record.line(),
            })
        })();
        match (parsed, policy) {
            (Ok(loc), _) => rows.push(loc),
            (Err(PlacesError::Csv { line, message, .. }), BadInput::Skip) => {
                skipped.push(Skipped::at_line(path, line, message));
            }
            (Err(e), _) => return Err(e.into()),
        }
    }
    Ok(rows)
}

/// Writes a location CSV atomically: header `timestamp,northing,easting`, six decimals as the
/// official MATLAB `%f`.
pub fn write_locations_csv(path: &Path, rows: &[(i64, f64, f64)]) -> Result<(), DataError> {
    crate::atomic::write_atomic_with(path, |w| {
        writeln!(w, "{LOCATIONS_CSV_HEADER}")?;
        for (ts, n, e) in rows {
            writeln!(w, "{ts},{n:.6},{e:.6}")?;
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, text: &str) -> PathBuf {
        let path = dir.join("locs.csv");
        std::fs::write(&path, text).ok();
        path
    }

    #[test]
    fn reads_reordered_columns_and_reports_lines() -> Result<(), DataError> {
        let dir = tempfile::tempdir().map_err(|source| DataError::Io {
            path: "tmp".into(),
            source,
        })?;
        let path = write(
            dir.path(),
            "\u{feff}northing, easting,timestamp\r\n1.5,2.5,10\r\n\n3,4,11\n",
        );
        let rows = read_locations_csv(&path, BadInput::Error, &mut Vec::new())?;
        assert_eq!(rows.len(), 2);
        assert_eq!(
            (
                rows[1].row,
                rows[1].timestamp.as_micros(),
                rows[1].position.northing_m,
                rows[1].line
            ),
            (1, 11, 3.0, 4)
        );

        let path = write(dir.path(), "timestamp,northing\n1,2\n");
        let err = read_locations_csv(&path, BadInput::Error, &mut Vec::new()).err();
        let msg = err.map(|e| e.to_string()).unwrap_or_default();
        assert!(
            msg.contains("locs.csv:1:") && msg.contains("easting"),
            "{msg}"
        );

        let path = write(
            dir.path(),
            "timestamp,northing,easting\n1,2,3\n2,x,3\n3,4,5\n",
        );
        let err = read_locations_csv(&path, BadInput::Error, &mut Vec::new()).err();
        let msg = err.map(|e| e.to_string()).unwrap_or_default();
        assert!(
            msg.contains("locs.csv:3:") && msg.contains("northing"),
            "{msg}"
        );
        let mut skipped = Vec::new();
        let rows = read_locations_csv(&path, BadInput::Skip, &mut skipped)?;
        assert_eq!(rows.iter().map(|r| r.row).collect::<Vec<_>>(), vec![0, 2]);
        assert_eq!(skipped.len(), 1);
        assert_eq!(skipped[0].line, Some(3));
        Ok(())
    }

    #[test]
    fn csv_round_trip_six_decimals() -> Result<(), DataError> {
        let dir = tempfile::tempdir().map_err(|source| DataError::Io {
            path: "tmp".into(),
            source,
        })?;
        let path = dir.path().join("a.csv");
        write_locations_csv(
            &path,
            &[(1_400_000_000_000_000, 5_735_712.768_124_4, 620_084.5)],
        )?;
        let text = std::fs::read_to_string(&path).map_err(|source| DataError::Io {
            path: path.clone(),
            source,
        })?;
        assert_eq!(
            text,
            "timestamp,northing,easting\n1400000000000000,5735712.768124,620084.500000\n"
        );
        let rows = read_locations_csv(&path, BadInput::Error, &mut Vec::new())?;
        assert_eq!(rows[0].position.northing_m, 5_735_712.768_124);
        Ok(())
    }

    #[test]
    fn place_names() {
        let loc = Location {
            row: 7,
            timestamp: Timestamp::from_micros(123),
            position: Position::default(),
            line: 9,
        };
        assert_eq!(
            PlaceNaming::Benchmark.file("r", SubmapSet::Training, &loc),
            "oxford/r/pointcloud_20m_10overlap/123.bin"
        );
        assert_eq!(
            PlaceNaming::NdtCells.file("r", SubmapSet::Test, &loc),
            "oxford/r/output_files_2k_20/cloud_7_ndt.bin"
        );
    }
}
