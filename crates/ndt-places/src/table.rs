//! CSV tables of places: the `ndt index build --places` file and the Oxford
//! `pointcloud_locations_20m*.csv` files, read with the `csv` crate.
//!
//! What a table accepts: RFC 4180 quoting (`"a, b"`, `""` for a quote), LF or CRLF line ends, a
//! UTF-8 byte-order mark, spaces around fields, blank lines (skipped). The first non-blank record
//! is the header; its names are matched case-insensitively, and a name given twice (or two
//! spellings of one column, such as `northing` and `northing_m`) is an error. Typed fields check
//! their range: [`CsvTable::number`] a finite number within [`MAX_ABS_COORDINATE_M`],
//! [`CsvTable::timestamp`] an integer that fits in an `i64` (or a whole float within 2^53, as
//! pandas may write one). Every error names the file, the line and the column.
//!
//! Limits: the file is read whole into memory (one copy of its text plus its fields).

use std::path::{Path, PathBuf};

use crate::{PlacesError, Timestamp};

/// The largest coordinate magnitude a table accepts, in metres (UTM values are below 1e7; a
/// larger one is a unit or column mistake, and its square would lose every metre).
pub const MAX_ABS_COORDINATE_M: f64 = 1e9;

/// The largest float timestamp accepted: 2^53 microseconds, the last value a float holds exactly.
const MAX_FLOAT_TIMESTAMP: f64 = 9_007_199_254_740_992.0;

/// A column of a [`CsvTable`]: its position and its name as the header spells it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Column {
    index: usize,
    name: String,
}

impl Column {
    /// The column's name as written in the header.
    pub fn name(&self) -> &str {
        &self.name
    }
}

/// One record of a [`CsvTable`] with the line it starts on.
#[derive(Debug, Clone)]
pub struct CsvRow {
    line: usize,
    fields: csv::StringRecord,
}

impl CsvRow {
    /// The 1-based line the record starts on.
    pub fn line(&self) -> usize {
        self.line
    }
}

/// A parsed CSV file: header names and the records after it, fields trimmed.
#[derive(Debug, Clone)]
pub struct CsvTable {
    path: PathBuf,
    header_line: usize,
    names: Vec<String>,
    rows: Vec<CsvRow>,
}

/// 1-based line numbers of record starts. The `csv` crate's positions point at the terminator
/// of the previous record (before any blank lines), so the record starts at the first byte from
/// there that is no line end; lines are counted once, front to back.
struct LineCounter<'a> {
    text: &'a [u8],
    at: usize,
    line: usize,
}

impl<'a> LineCounter<'a> {
    fn new(text: &'a [u8]) -> Self {
        Self {
            text,
            at: 0,
            line: 1,
        }
    }

    fn line_at(&mut self, position: Option<&csv::Position>) -> usize {
        let from = position
            .map_or(0, |p| p.byte() as usize)
            .min(self.text.len());
        let start = self.text[from..]
            .iter()
            .position(|&b| b != b'\n' && b != b'\r')
            .map_or(self.text.len(), |k| from + k);
        if start >= self.at {
            self.line += self.text[self.at..start]
                .iter()
                .filter(|&&b| b == b'\n')
                .count();
            self.at = start;
        }
        self.line
    }
}

impl CsvTable {
    /// Reads `path`; errors on IO, bad UTF-8 or quoting, an empty file and a repeated column name.
    pub fn read(path: &Path) -> Result<Self, PlacesError> {
        let bytes = std::fs::read(path).map_err(|source| PlacesError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let text = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(&bytes);
        let mut reader = csv::ReaderBuilder::new()
            .has_headers(false)
            .flexible(true)
            .trim(csv::Trim::All)
            .from_reader(text);
        let mut records = Vec::new();
        let mut lines = LineCounter::new(text);
        for record in reader.records() {
            let record = record.map_err(|e| PlacesError::Csv {
                path: path.to_path_buf(),
                line: lines.line_at(e.position()),
                message: csv_message(&e),
            })?;
            if record.iter().all(str::is_empty) {
                continue;
            }
            let line = lines.line_at(record.position());
            records.push(CsvRow {
                line,
                fields: record,
            });
        }
        let mut records = records.into_iter();
        let header = records.next().ok_or_else(|| PlacesError::Csv {
            path: path.to_path_buf(),
            line: 1,
            message: "empty file: no header line".into(),
        })?;
        let names: Vec<String> = header.fields.iter().map(str::to_string).collect();
        for (i, name) in names.iter().enumerate() {
            if let Some(first) = names[..i].iter().position(|n| n.eq_ignore_ascii_case(name)) {
                return Err(PlacesError::Csv {
                    path: path.to_path_buf(),
                    line: header.line,
                    message: format!(
                        "column `{name}` appears twice in the header (columns {} and {})",
                        first + 1,
                        i + 1
                    ),
                });
            }
        }
        Ok(Self {
            path: path.to_path_buf(),
            header_line: header.line,
            names,
            rows: records.collect(),
        })
    }

    /// The file read.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The 1-based line of the header.
    pub fn header_line(&self) -> usize {
        self.header_line
    }

    /// The header's names as written.
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// The records after the header (blank lines left out).
    pub fn rows(&self) -> &[CsvRow] {
        &self.rows
    }

    fn err(&self, line: usize, message: String) -> PlacesError {
        PlacesError::Csv {
            path: self.path.clone(),
            line,
            message,
        }
    }

    /// The column spelled as one of `spellings` (case-insensitive), if any; an error if the
    /// header has more than one of them (two columns of one meaning).
    pub fn column(&self, spellings: &[&str]) -> Result<Option<Column>, PlacesError> {
        let mut found = self
            .names
            .iter()
            .enumerate()
            .filter(|(_, n)| spellings.iter().any(|s| s.eq_ignore_ascii_case(n)));
        let first = found.next();
        if let (Some((_, a)), Some((_, b))) = (first, found.next()) {
            return Err(self.err(
                self.header_line,
                format!("columns `{a}` and `{b}` are the same column; keep one"),
            ));
        }
        Ok(first.map(|(index, name)| Column {
            index,
            name: name.clone(),
        }))
    }

    /// The column spelled as one of `spellings`; an error naming them if the header has none.
    pub fn require(&self, spellings: &[&str]) -> Result<Column, PlacesError> {
        self.column(spellings)?.ok_or_else(|| {
            let first = spellings.first().copied().unwrap_or_default();
            let others = match spellings.get(1..) {
                Some(rest) if !rest.is_empty() => format!(" (or `{}`)", rest.join("`, `")),
                _ => String::new(),
            };
            self.err(
                self.header_line,
                format!(
                    "missing column `{first}`{others} in header {:?}",
                    self.names.join(",")
                ),
            )
        })
    }

    /// An error unless `row` has as many fields as the header.
    pub fn check_width(&self, row: &CsvRow) -> Result<(), PlacesError> {
        if row.fields.len() == self.names.len() {
            Ok(())
        } else {
            Err(self.err(
                row.line,
                format!(
                    "{} fields, the header has {}",
                    row.fields.len(),
                    self.names.len()
                ),
            ))
        }
    }

    /// The field of `row` in `column` (trimmed); an error if the row is too short.
    pub fn text<'a>(&self, row: &'a CsvRow, column: &Column) -> Result<&'a str, PlacesError> {
        row.fields.get(column.index).ok_or_else(|| {
            self.err(
                row.line,
                format!(
                    "column `{}`: missing ({} fields, the header has {})",
                    column.name,
                    row.fields.len(),
                    self.names.len()
                ),
            )
        })
    }

    /// The field as a finite number of magnitude at most [`MAX_ABS_COORDINATE_M`].
    pub fn number(&self, row: &CsvRow, column: &Column) -> Result<f64, PlacesError> {
        let text = self.text(row, column)?;
        let bad = |what: &str| self.err(row.line, format!("{} {text:?} {what}", column.name));
        let v: f64 = text.parse().map_err(|_| bad("is not a number"))?;
        if !v.is_finite() {
            return Err(bad("is not finite"));
        }
        if v.abs() > MAX_ABS_COORDINATE_M {
            return Err(bad(&format!(
                "is out of range (|value| <= {MAX_ABS_COORDINATE_M:e} m)"
            )));
        }
        Ok(v)
    }

    /// The field as a timestamp in microseconds: an integer that fits in an `i64`, or a float
    /// with no fractional part within +-2^53 (pandas writes some timestamps as floats).
    pub fn timestamp(&self, row: &CsvRow, column: &Column) -> Result<Timestamp, PlacesError> {
        let text = self.text(row, column)?;
        if let Ok(t) = text.parse::<i64>() {
            return Ok(Timestamp::from_micros(t));
        }
        let bad = |what: &str| self.err(row.line, format!("{} {text:?} {what}", column.name));
        if text
            .bytes()
            .all(|b| b.is_ascii_digit() || b == b'-' || b == b'+')
            && !text.is_empty()
        {
            return Err(bad("is out of range (a 64-bit integer of microseconds)"));
        }
        let v: f64 = text
            .parse()
            .map_err(|_| bad("is not an integer timestamp (microseconds)"))?;
        if !v.is_finite() || v.abs() > MAX_FLOAT_TIMESTAMP {
            return Err(bad(
                "is out of range (a float timestamp must be within 2^53 microseconds)",
            ));
        }
        if v.fract() != 0.0 {
            return Err(bad("is not a whole number of microseconds"));
        }
        Ok(Timestamp::from_micros(v as i64))
    }
}

/// A `csv` error without the position (the error already names the line).
fn csv_message(e: &csv::Error) -> String {
    match e.kind() {
        csv::ErrorKind::Utf8 { err, .. } => {
            format!("field {} is not valid UTF-8", err.field() + 1)
        }
        csv::ErrorKind::Io(io) => io.to_string(),
        _ => e.to_string(),
    }
}
