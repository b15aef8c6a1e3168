//! Cell files: the official `[N, 12]` float64 format (golden file from the official data layout)
//! and the own `.ndt` format: round trips, and rejection of truncated, corrupted, wrong-magic and
//! NaN-laden files with an error naming the file.

use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Vector3};
use ndt_core::NdtCell;
use ndt_data::DataError;
use ndt_data::cell_io::{
    CELL_FILE_MAGIC, CellFile, read_cell_file, read_official_cells, write_cell_file,
    write_official_cells,
};
use ndt_sample::SamplerConfig;
use proptest::prelude::*;

type Result<T> = std::result::Result<T, Box<dyn std::error::Error>>;

fn golden() -> PathBuf {
    ndt_testkit::golden::official_cells(0)
}

/// A deterministic cell with a symmetric positive definite covariance.
fn cell(i: usize) -> NdtCell {
    let t = i as f64;
    let a = Matrix3::new(
        1.0,
        t * 0.1,
        0.0,
        0.3,
        2.0 + t.sin(),
        0.1,
        -0.2,
        0.05,
        0.5 + t / 7.0,
    );
    NdtCell {
        mean: Vector3::new(t / 3.0, -t * 1.7, 1e-9 * t),
        cov: a * a.transpose() * 1e-3,
        n_points: (i * 37 % 1000) as u32 + 5,
    }
}

fn assert_fails(
    result: std::result::Result<impl std::fmt::Debug, DataError>,
    path: &Path,
    needle: &str,
) {
    let msg = result.expect_err("reading should fail").to_string();
    assert!(
        msg.starts_with(&path.display().to_string()),
        "no path in: {msg}"
    );
    assert!(msg.contains(needle), "{needle:?} not in: {msg}");
}

#[test]
fn golden_official_file_has_64_symmetric_cells() -> Result<()> {
    let cells = read_official_cells(&golden())?;
    assert_eq!(cells.len(), 64);
    for (i, c) in cells.iter().enumerate() {
        assert_eq!(c.n_points, 0, "official files carry no point counts");
        assert_eq!(
            c.cov,
            c.cov.transpose(),
            "cell {i} covariance is not symmetric"
        );
        let eig = c.cov.symmetric_eigenvalues();
        assert!(
            eig.min() > 0.0,
            "cell {i} covariance is not positive definite: {eig}"
        );
    }
    // First row, as decoded independently with Python's struct.unpack('<12d').
    let c = &cells[0];
    assert_eq!(
        c.mean,
        Vector3::new(-0.41990257951733345, -0.28226211658459, 0.07125432099292905)
    );
    assert_eq!(c.cov[(0, 0)], 0.0009049102458173008);
    assert_eq!(c.cov[(0, 1)], 0.0010559438383475948);
    assert_eq!(c.cov[(2, 2)], 0.0018366426246130489);
    Ok(())
}

#[test]
fn official_write_reproduces_the_golden_bytes() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let out = dir.path().join("cloud_0_ndt.bin");
    write_official_cells(&out, &read_official_cells(&golden())?)?;
    assert_eq!(std::fs::read(&out)?, std::fs::read(golden())?);
    Ok(())
}

#[test]
fn official_round_trip_drops_only_the_counts() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let cells: Vec<_> = (0..2000).map(cell).collect();
    let path = dir.path().join("c_ndt.bin");
    write_official_cells(&path, &cells)?;
    assert_eq!(std::fs::metadata(&path)?.len(), 2000 * 96);
    let back = read_official_cells(&path)?;
    let expected: Vec<_> = cells
        .iter()
        .map(|c| NdtCell { n_points: 0, ..*c })
        .collect();
    assert_eq!(back, expected);
    Ok(())
}

#[test]
fn official_rejects_empty_truncated_and_nan() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let golden_bytes = std::fs::read(golden())?;
    let empty = dir.path().join("empty_ndt.bin");
    std::fs::write(&empty, b"")?;
    assert_fails(read_official_cells(&empty), &empty, "empty");
    let cut = dir.path().join("cut_ndt.bin");
    std::fs::write(&cut, &golden_bytes[..golden_bytes.len() - 8])?;
    assert_fails(read_official_cells(&cut), &cut, "multiple of 96");
    let mut nan_bytes = golden_bytes.clone();
    // Cell 5, covariance entry (1, 1): value 3 + 4 = 7 of row 5.
    nan_bytes[5 * 96 + 7 * 8..5 * 96 + 8 * 8].copy_from_slice(&f64::NAN.to_le_bytes());
    let nan = dir.path().join("nan_ndt.bin");
    std::fs::write(&nan, &nan_bytes)?;
    assert_fails(read_official_cells(&nan), &nan, "cell 5");
    let bad = NdtCell {
        mean: Vector3::new(f64::INFINITY, 0.0, 0.0),
        ..cell(0)
    };
    let out = dir.path().join("out_ndt.bin");
    assert_fails(write_official_cells(&out, &[cell(1), bad]), &out, "cell 1");
    assert!(!out.exists(), "a refused write left a file");
    Ok(())
}

fn full_file(n: usize) -> CellFile {
    CellFile {
        cells: (0..n).map(cell).collect(),
        sampler: Some(SamplerConfig {
            n_cells: n,
            ..SamplerConfig::pointnetvlad()
        }),
        source: Some("oxford/2014-11-14-16-34-33/pointcloud_20m/1415984726474530.bin".into()),
        voxel_size_m: Some(0.037_5),
    }
}

#[test]
fn own_format_round_trips_with_counts_and_parameters() -> Result<()> {
    let dir = tempfile::tempdir()?;
    for file in [
        full_file(2000),
        full_file(1),
        CellFile::from_cells(vec![cell(3)]),
        CellFile::default(),
    ] {
        let path = dir.path().join("c.ndt");
        write_cell_file(&path, &file)?;
        let bytes = std::fs::read(&path)?;
        assert_eq!(bytes[..8], CELL_FILE_MAGIC);
        let header_len = u32::from_le_bytes(bytes[12..16].try_into()?) as usize;
        assert_eq!((16 + header_len) % 8, 0, "cell block not 8-byte aligned");
        assert_eq!(bytes.len(), 16 + header_len + file.cells.len() * 100 + 8);
        assert_eq!(read_cell_file(&path)?, file);
    }
    Ok(())
}

#[test]
fn own_format_rejects_empty_truncated_corrupt_wrong_magic_version_and_nan() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let good_path = dir.path().join("good.ndt");
    write_cell_file(&good_path, &full_file(50))?;
    let good = std::fs::read(&good_path)?;
    let header_len = u32::from_le_bytes(good[12..16].try_into()?) as usize;
    let data_start = 16 + header_len;

    let check = |name: &str, bytes: &[u8], needle: &str| -> Result<()> {
        let path = dir.path().join(name);
        std::fs::write(&path, bytes)?;
        assert_fails(read_cell_file(&path), &path, needle);
        Ok(())
    };
    check("empty.ndt", b"", "empty")?;
    check("prefix.ndt", &good[..10], "truncated")?;
    check("header.ndt", &good[..data_start - 3], "truncated")?;
    check("cut.ndt", &good[..good.len() - 1], "truncated")?;
    let mut longer = good.clone();
    longer.push(0);
    check("longer.ndt", &longer, "bytes after")?;
    let mut magic = good.clone();
    magic[0] = b'X';
    check("magic.ndt", &magic, "magic")?;
    check(
        "official.ndt",
        &std::fs::read(golden())?,
        "--format official",
    )?;
    let mut version = good.clone();
    version[8..12].copy_from_slice(&2u32.to_le_bytes());
    check("version.ndt", &version, "version 2")?;
    let mut json = good.clone();
    json[16] = b'[';
    check("json.ndt", &json, "header JSON")?;
    let mut flipped = good.clone();
    flipped[data_start + 10 * 96 + 3] ^= 0x10;
    check("flipped.ndt", &flipped, "checksum")?;
    let mut count = good.clone();
    count[data_start + 50 * 96 + 7 * 4] ^= 1;
    check("count.ndt", &count, "checksum")?;

    // A NaN with a valid checksum (a buggy writer elsewhere) is still refused.
    let mut nan = good[..good.len() - 8].to_vec();
    nan[data_start + 7 * 96..data_start + 7 * 96 + 8].copy_from_slice(&f64::NAN.to_le_bytes());
    let sum = nan.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    });
    nan.extend_from_slice(&sum.to_le_bytes());
    check("nan.ndt", &nan, "cell 7")?;

    let mut bad = full_file(3);
    bad.cells[2].cov[(1, 2)] = f64::NAN;
    let out = dir.path().join("bad.ndt");
    assert_fails(write_cell_file(&out, &bad), &out, "cell 2");
    assert!(!out.exists());
    Ok(())
}

fn arb_cell() -> impl Strategy<Value = NdtCell> {
    (
        prop::array::uniform3(-1e6..1e6f64),
        prop::array::uniform9(-1e3..1e3f64),
        any::<u32>(),
    )
        .prop_map(|(m, c, n)| NdtCell {
            mean: Vector3::from(m),
            cov: Matrix3::from_row_slice(&c),
            n_points: n,
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(32))]
    #[test]
    fn any_cells_round_trip_bit_exactly(
        cells in prop::collection::vec(arb_cell(), 0..40),
        source in prop::option::of("[ -~]{0,40}"),
        voxel in prop::option::of(1e-6..10.0f64),
    ) {
        let dir = tempfile::tempdir().map_err(|e| TestCaseError::fail(e.to_string()))?;
        let path = dir.path().join("p.ndt");
        let file = CellFile { cells: cells.clone(), sampler: Some(SamplerConfig::paper()), source, voxel_size_m: voxel };
        write_cell_file(&path, &file).map_err(|e| TestCaseError::fail(e.to_string()))?;
        prop_assert_eq!(read_cell_file(&path).map_err(|e| TestCaseError::fail(e.to_string()))?, file);
        if !cells.is_empty() {
            let official = dir.path().join("p_ndt.bin");
            write_official_cells(&official, &cells).map_err(|e| TestCaseError::fail(e.to_string()))?;
            let back = read_official_cells(&official).map_err(|e| TestCaseError::fail(e.to_string()))?;
            let expected: Vec<_> = cells.iter().map(|c| NdtCell { n_points: 0, ..*c }).collect();
            prop_assert_eq!(back, expected);
        }
    }
}
