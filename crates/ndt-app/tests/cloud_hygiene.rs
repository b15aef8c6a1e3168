//! Cloud hygiene end to end (#15 Build item 4): an organised PCD with NaN rows converts (its NaN
//! points dropped and counted), `--drop-non-finite[=false]`, `--max-range` and `--crop` with their
//! counts, a far outlier named in the error, the units warning and the degenerate-cells error,
//! and `ndt describe` refusing cells whose covariances are not covariances.

mod common;

use std::path::{Path, PathBuf};

use common::{Result, assert_ok, assert_one_error, ndt};
use ndt_core::nalgebra::{Matrix3, Point3};
use ndt_core::{Cloud, NdtCell};
use ndt_data::cell_io::{CellFile, read_cell_file, write_cell_file, write_official_cells};
use ndt_data::cloud_io::write_pointnetvlad_bin;
use ndt_net::NdtTransformer;

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/organised/organised.pcd")
}

/// The counts `make_organised_pcd.py` computed with numpy.
fn expected() -> Result<serde_json::Value> {
    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/organised/organised_expected.json");
    Ok(serde_json::from_str(&std::fs::read_to_string(path)?)?)
}

fn count(v: &serde_json::Value, key: &str) -> u64 {
    v[key].as_u64().unwrap_or(u64::MAX)
}

fn stderr(out: &std::process::Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// `ndt cells INPUT -o OUT EXTRA...`.
fn cells(input: &Path, out: &Path, extra: &[&str]) -> Result<std::process::Output> {
    let mut args = vec!["cells", s(input), "-o", s(out)];
    args.extend_from_slice(extra);
    ndt(&args)
}

/// Asserts that `needle` is in the run's stderr.
fn assert_stderr_has(run: &std::process::Output, needle: &str) {
    let err = stderr(run);
    assert!(err.contains(needle), "{needle:?} not in {err}");
}

#[test]
fn an_organised_pcd_with_nan_rows_converts_and_counts_its_nan_points() -> Result<()> {
    let want = expected()?;
    assert!(count(&want, "rows_all_nan") >= 1);
    let dir = tempfile::tempdir()?;
    let out = dir.path().join("organised.ndt");
    let run = cells(&fixture(), &out, &["--cells", "100", "--format", "ndt"])?;
    assert_ok(&run);
    let err = stderr(&run);
    let note = format!(
        "note: {}: dropped {} non-finite points, 0 beyond --max-range, 0 outside --crop; {} \
         points left",
        fixture().display(),
        count(&want, "non_finite"),
        count(&want, "finite")
    );
    assert!(err.contains(&note), "{note:?} not in {err}");
    assert!(!err.contains("warning"), "{err}");
    assert_eq!(read_cell_file(&out)?.cells.len(), 100);

    // Forced off: the first NaN point is an error naming the file and its index.
    let off = cells(
        &fixture(),
        &out,
        &["--cells", "100", "--drop-non-finite=false"],
    )?;
    assert_one_error(
        &off,
        &[
            s(&fixture()),
            &format!("point {} is not finite", count(&want, "first_non_finite")),
            "--drop-non-finite",
        ],
    );

    // --max-range 7 after the NaN drop: the numpy count beyond 7 m.
    let ranged = cells(&fixture(), &out, &["--cells", "100", "--max-range", "7"])?;
    assert_ok(&ranged);
    let note = format!(
        "dropped {} non-finite points, {} beyond --max-range, 0 outside --crop",
        count(&want, "non_finite"),
        count(&want, "beyond_7m")
    );
    assert_stderr_has(&ranged, &note);
    Ok(())
}

/// A 10 m scene with point 5 replaced by `p`, as a PointNetVLAD `.bin`.
fn scene_with(dir: &Path, name: &str, p: [f64; 3]) -> Result<PathBuf> {
    let mut points = common::scene(3000, 9)?.into_points();
    points[5] = Point3::from(p);
    let path = dir.join(name);
    // The writer refuses nothing: raw bytes for a NaN.
    let bytes: Vec<u8> = points
        .iter()
        .flat_map(|q| [q.x, q.y, q.z])
        .flat_map(f64::to_le_bytes)
        .collect();
    std::fs::write(&path, bytes)?;
    Ok(path)
}

#[test]
fn a_nan_in_a_dense_cloud_is_an_error_unless_dropped() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let bin = scene_with(dir.path(), "nan.bin", [f64::NAN, 1.0, 2.0])?;
    let out = dir.path().join("nan_ndt.bin");
    let run = cells(&bin, &out, &["--cells", "50"])?;
    assert_one_error(
        &run,
        &[s(&bin), "point 5 is not finite", "--drop-non-finite"],
    );
    let run = cells(&bin, &out, &["--cells", "50", "--drop-non-finite"])?;
    assert_ok(&run);
    assert_stderr_has(&run, "dropped 1 non-finite points");
    Ok(())
}

#[test]
fn crop_counts_and_an_emptied_cloud_fails_naming_the_file() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let bin = dir.path().join("scene.bin");
    let cloud = common::scene(3000, 9)?;
    write_pointnetvlad_bin(&bin, &cloud)?;
    // Independent count: the points with x > 5.
    let outside = cloud.points().iter().filter(|p| p.x > 5.0).count();
    let out = dir.path().join("scene_ndt.bin");
    let run = cells(&bin, &out, &["--cells", "50", "--crop", "-1,-1,-1,5,11,11"])?;
    assert_ok(&run);
    let note = format!("0 beyond --max-range, {outside} outside --crop");
    assert_stderr_has(&run, &note);
    let run = cells(
        &bin,
        &out,
        &["--cells", "50", "--crop", "20,20,20,21,21,21"],
    )?;
    assert_one_error(&run, &[s(&bin), "no points left", "3000 outside --crop"]);
    let run = cells(&bin, &out, &["--max-range", "0"])?;
    assert_one_error(&run, &["--max-range", "finite and > 0"]);
    Ok(())
}

/// The committed example scan (4096 normalised points) with point 5 replaced by `p`.
fn example_with(dir: &Path, name: &str, p: [f64; 3]) -> Result<PathBuf> {
    let example = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../data/examples/query.bin");
    let mut points = ndt_data::cloud_io::read_cloud(&example)?.into_points();
    points[5] = Point3::from(p);
    let path = dir.join(name);
    write_pointnetvlad_bin(&path, &Cloud::new(points)?)?;
    Ok(path)
}

#[test]
fn a_far_outlier_is_named_and_the_crop_suggested() -> Result<()> {
    let dir = tempfile::tempdir()?;
    for far in [1e5, 1.7e308] {
        let bin = example_with(dir.path(), "far.bin", [far, 2.0, 1.0])?;
        let out = dir.path().join("far_ndt.bin");
        let run = cells(&bin, &out, &["--preset", "pointnetvlad"])?;
        let err = stderr(&run);
        assert!(!run.status.success(), "{err}");
        let last = err.lines().last().unwrap_or_default();
        assert!(last.starts_with("error: "), "{err}");
        for needle in [
            s(&bin),
            &format!("point 5 at ({far:e}, 2e0, 1e0)"),
            "--max-range",
        ] {
            assert!(last.contains(needle), "{needle:?} not in {last}");
        }
        assert!(!last.contains("voxel size inf"), "{last}");
        // The suggested fix works.
        let run = cells(
            &bin,
            &out,
            &["--preset", "pointnetvlad", "--max-range", "50"],
        )?;
        assert_ok(&run);
        assert_stderr_has(&run, "1 beyond --max-range");
    }
    Ok(())
}

#[test]
fn wrong_units_warn_and_degenerate_cells_need_an_override() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let bin = dir.path().join("tiny_units.bin");
    let points = common::scene(3000, 9)?
        .points()
        .iter()
        .map(|p| p * 1e-10)
        .collect();
    write_pointnetvlad_bin(&bin, &Cloud::new(points)?)?;
    let out = dir.path().join("tiny_units.ndt");
    let run = cells(&bin, &out, &["--cells", "50", "--format", "ndt"])?;
    let err = stderr(&run);
    assert!(!run.status.success(), "{err}");
    assert!(
        err.contains(&format!(
            "warning: {}: the cloud's extent is",
            bin.display()
        )),
        "{err}"
    );
    assert!(err.contains("expects an extent of 4 to 400"), "{err}");
    assert!(
        err.contains("same Gaussian") && err.contains("--allow-degenerate"),
        "{err}"
    );
    assert!(!out.exists());
    let run = cells(
        &bin,
        &out,
        &["--cells", "50", "--format", "ndt", "--allow-degenerate"],
    )?;
    assert_ok(&run);
    assert_stderr_has(&run, "warning: ");
    assert_eq!(read_cell_file(&out)?.cells.len(), 50);
    Ok(())
}

#[test]
fn describe_refuses_negative_definite_and_asymmetric_covariances() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let config = common::tiny_net(4, 8, 0);
    let weights = dir.path().join("tiny.safetensors");
    NdtTransformer::new(config, &candle_core::Device::Cpu)?.save(&weights)?;
    let good = |i: usize| {
        NdtCell::from_row12(
            &[
                i as f64, 1.0, 2.0, 0.1, 0.0, 0.0, 0.0, 0.2, 0.0, 0.0, 0.0, 0.3,
            ],
            10,
        )
    };
    let mut negative: Vec<NdtCell> = (0..4).map(good).collect();
    negative[2].cov = -Matrix3::identity();
    let mut asymmetric: Vec<NdtCell> = (0..4).map(good).collect();
    asymmetric[1].cov[(0, 1)] = 0.05;
    let own = dir.path().join("negative.ndt");
    write_cell_file(&own, &CellFile::from_cells(negative))?;
    let official = dir.path().join("asymmetric_ndt.bin");
    write_official_cells(&official, &asymmetric)?;
    let out = dir.path().join("d.npy");
    let w = s(&weights);
    let run = ndt(&["describe", "--weights", w, s(&own), "-o", s(&out)])?;
    assert_one_error(
        &run,
        &[
            &format!("{}: cell 2: ", own.display()),
            "not positive semi-definite",
        ],
    );
    let run = ndt(&["describe", "--weights", w, s(&official), "-o", s(&out)])?;
    assert_one_error(
        &run,
        &[
            &format!("{}: cell 1: ", official.display()),
            "not symmetric",
        ],
    );
    assert!(!out.exists());
    // Good cells describe.
    let fine = dir.path().join("fine_ndt.bin");
    write_official_cells(&fine, &(0..4).map(good).collect::<Vec<_>>())?;
    assert_ok(&ndt(&[
        "describe",
        "--weights",
        w,
        s(&fine),
        "-o",
        s(&out),
    ])?);
    Ok(())
}
