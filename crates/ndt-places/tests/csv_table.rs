//! `CsvTable`: the places / locations CSV reader (quoting, BOM, repeated columns, ranges; every
//! error names the file, the line and the column).

use std::path::PathBuf;

use ndt_places::{CsvTable, PlacesError};

fn write(dir: &tempfile::TempDir, name: &str, text: &[u8]) -> PathBuf {
    let path = dir.path().join(name);
    std::fs::write(&path, text).expect("write the fixture");
    path
}

fn err_of<T: std::fmt::Debug>(r: Result<T, PlacesError>) -> String {
    r.expect_err("should fail").to_string()
}

#[test]
fn bom_quotes_crlf_blank_lines_and_spaces_are_read() -> Result<(), PlacesError> {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = write(
        &dir,
        "p.csv",
        b"\xEF\xBB\xBFFile, Northing ,easting,timestamp\r\n\"scan, 0.pcd\",1.5,2.5,10\r\n\r\n\
          \"say \"\"hi\"\"\", 3 ,4,1415984726474530.0\n",
    );
    let t = CsvTable::read(&path)?;
    assert_eq!(t.names(), ["File", "Northing", "easting", "timestamp"]);
    let (file, n, ts) = (
        t.require(&["file"])?,
        t.require(&["northing", "northing_m"])?,
        t.require(&["timestamp"])?,
    );
    let rows = t.rows();
    assert_eq!(rows.len(), 2);
    assert_eq!((rows[0].line(), rows[1].line()), (2, 4));
    assert_eq!(t.text(&rows[0], &file)?, "scan, 0.pcd");
    assert_eq!(t.text(&rows[1], &file)?, "say \"hi\"");
    assert_eq!(t.number(&rows[1], &n)?, 3.0);
    assert_eq!(t.timestamp(&rows[0], &ts)?.as_micros(), 10);
    assert_eq!(
        t.timestamp(&rows[1], &ts)?.as_micros(),
        1_415_984_726_474_530
    );
    Ok(())
}

#[test]
fn repeated_columns_are_refused() -> Result<(), PlacesError> {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = write(&dir, "dup.csv", b"northing,easting,Northing\n1,2,3\n");
    let msg = err_of(CsvTable::read(&path));
    assert!(
        msg.contains("dup.csv:1:") && msg.contains("`Northing` appears twice"),
        "{msg}"
    );
    let path = write(&dir, "alias.csv", b"northing,easting,northing_m\n1,2,3\n");
    let t = CsvTable::read(&path)?;
    let msg = err_of(t.require(&["northing", "northing_m"]));
    assert!(
        msg.contains("alias.csv:1:") && msg.contains("`northing` and `northing_m`"),
        "{msg}"
    );
    let msg = err_of(t.require(&["timestamp"]));
    assert!(msg.contains("missing column `timestamp`"), "{msg}");
    Ok(())
}

#[test]
fn out_of_range_and_non_finite_numbers_name_file_line_and_column() -> Result<(), PlacesError> {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = write(
        &dir,
        "bad.csv",
        b"timestamp,northing\n1e30,1\n2,inf\n3,NaN\n4,2e9\n9223372036854775808,1\n1.5,1\n\
          9007199254740994.0,1\n-9223372036854775808,-1e9\n",
    );
    let t = CsvTable::read(&path)?;
    let (ts, n) = (t.require(&["timestamp"])?, t.require(&["northing"])?);
    let r = t.rows();
    let cases = [
        (
            err_of(t.timestamp(&r[0], &ts)),
            "bad.csv:2: timestamp \"1e30\" is out of range",
        ),
        (
            err_of(t.number(&r[1], &n)),
            "bad.csv:3: northing \"inf\" is not finite",
        ),
        (
            err_of(t.number(&r[2], &n)),
            "bad.csv:4: northing \"NaN\" is not finite",
        ),
        (
            err_of(t.number(&r[3], &n)),
            "bad.csv:5: northing \"2e9\" is out of range",
        ),
        (
            err_of(t.timestamp(&r[4], &ts)),
            "bad.csv:6: timestamp \"9223372036854775808\" is out of range",
        ),
        (
            err_of(t.timestamp(&r[5], &ts)),
            "bad.csv:7: timestamp \"1.5\" is not a whole number",
        ),
        (
            err_of(t.timestamp(&r[6], &ts)),
            "bad.csv:8: timestamp \"9007199254740994.0\" is out of range",
        ),
    ];
    for (msg, want) in cases {
        assert!(msg.contains(want), "{msg:?} should contain {want:?}");
    }
    // The extremes that are in range.
    assert_eq!(t.timestamp(&r[7], &ts)?.as_micros(), i64::MIN);
    assert_eq!(t.number(&r[7], &n)?, -1e9);
    Ok(())
}

#[test]
fn short_rows_bad_quoting_and_empty_files_are_errors() -> Result<(), PlacesError> {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = write(&dir, "short.csv", b"a,b,c\n1,2,3\n1,2\n");
    let t = CsvTable::read(&path)?;
    assert!(t.check_width(&t.rows()[0]).is_ok());
    let msg = err_of(t.check_width(&t.rows()[1]));
    assert!(
        msg.starts_with(&format!("{}:3: 2 fields, the header has 3", path.display())),
        "{msg}"
    );
    let path = write(&dir, "empty.csv", b"\n \n");
    assert!(err_of(CsvTable::read(&path)).contains("empty file"));
    let path = write(&dir, "utf8.csv", b"a,b\n1,\xff\n");
    let msg = err_of(CsvTable::read(&path));
    assert!(
        msg.contains("utf8.csv:2:") && msg.contains("not valid UTF-8"),
        "{msg}"
    );
    Ok(())
}
