//! Cloud hygiene through the library readers (`read_cloud`, `read_cloud_with`): NaN points of an
//! organised PCD are dropped by default and counted, the same points in an unorganised PCD or
//! another format are an error naming the point, and `NonFinite::{Drop, Reject}` force either.

use std::path::{Path, PathBuf};

use ndt_data::DataError;
use ndt_data::cloud_io::{
    CloudFormat, CloudHygiene, HygieneReport, NonFinite, read_cloud, read_cloud_with,
};

type Result<T> = std::result::Result<T, Box<dyn std::error::Error>>;

/// An ASCII PCD of 3 x 2 points (`WIDTH x HEIGHT`) whose second row is NaN ("nan" as PCL writes it).
fn pcd(dir: &Path, name: &str, width: usize, height: usize) -> Result<PathBuf> {
    let text = format!(
        "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {width}\n\
         HEIGHT {height}\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 6\nDATA ascii\n\
         1 2 3\n4 5 6\n7 8 9\nnan nan nan\nnan nan nan\nnan nan nan\n"
    );
    let path = dir.join(name);
    std::fs::write(&path, text)?;
    Ok(path)
}

#[test]
fn organised_pcds_drop_their_nan_points_by_default() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let organised = pcd(dir.path(), "organised.pcd", 3, 2)?;
    assert_eq!(read_cloud(&organised)?.len(), 3);
    let (cloud, report) = read_cloud_with(&organised, None, &CloudHygiene::default())?;
    assert_eq!(cloud.points()[2].z, 9.0);
    assert_eq!(
        report,
        HygieneReport {
            non_finite: 3,
            ..HygieneReport::default()
        }
    );
    let reject = CloudHygiene {
        non_finite: NonFinite::Reject,
        ..CloudHygiene::default()
    };
    let err = read_cloud_with(&organised, None, &reject).expect_err("NaN accepted");
    assert!(
        matches!(err, DataError::NonFinitePoint { index: 3, .. }),
        "{err}"
    );
    Ok(())
}

#[test]
fn unorganised_clouds_refuse_nan_unless_told_to_drop() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let flat = pcd(dir.path(), "flat.pcd", 6, 1)?;
    let msg = read_cloud(&flat).expect_err("NaN accepted").to_string();
    assert!(
        msg.starts_with(&format!("{}: point 3 is not finite", flat.display())),
        "{msg}"
    );
    let drop = CloudHygiene {
        non_finite: NonFinite::Drop,
        ..CloudHygiene::default()
    };
    let (cloud, report) = read_cloud_with(&flat, Some(CloudFormat::Pcd), &drop)?;
    assert_eq!((cloud.len(), report.non_finite), (3, 3));
    // A cloud of NaN only is empty after dropping: an error naming the file.
    let all_nan = dir.path().join("all_nan.bin");
    let bytes: Vec<u8> = [f64::NAN; 6].iter().flat_map(|v| v.to_le_bytes()).collect();
    std::fs::write(&all_nan, bytes)?;
    let msg = read_cloud_with(&all_nan, None, &drop)
        .expect_err("empty cloud accepted")
        .to_string();
    assert!(
        msg.starts_with(&format!(
            "{}: empty file (no points left: dropped 2 non-finite",
            all_nan.display()
        )),
        "{msg}"
    );
    Ok(())
}
