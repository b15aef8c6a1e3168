//! Cells for the network ([`read_cells_checked`]): every covariance must be symmetric and
//! positive semi-definite (#15 "describe accepts bad covariances"), in both the official
//! `[N, 12]` format and the own `.ndt` format; the format readers still round-trip any finite
//! rows, zero covariances pass, and the golden official files pass.

use std::path::Path;

use nalgebra::{Matrix3, Vector3};
use ndt_core::NdtCell;
use ndt_data::DataError;
use ndt_data::cell_io::{
    CellFile, read_cell_file, read_cells_checked, read_official_cells, write_cell_file,
    write_official_cells,
};

type Result<T> = std::result::Result<T, Box<dyn std::error::Error>>;

/// Ten cells with covariance `diag(1, 0.5, 0.25)` (symmetric positive definite).
fn good_cells() -> Vec<NdtCell> {
    (0..10)
        .map(|i| NdtCell {
            mean: Vector3::new(i as f64, 0.0, 0.0),
            cov: Matrix3::from_diagonal(&Vector3::new(1.0, 0.5, 0.25)),
            n_points: 10,
        })
        .collect()
}

/// Writes `cells` as `name.ndt` and `name_ndt.bin` in `dir`.
fn write_both(dir: &Path, name: &str, cells: &[NdtCell]) -> Result<[std::path::PathBuf; 2]> {
    let own = dir.join(format!("{name}.ndt"));
    let official = dir.join(format!("{name}_ndt.bin"));
    write_cell_file(&own, &CellFile::from_cells(cells.to_vec()))?;
    write_official_cells(&official, cells)?;
    Ok([own, official])
}

fn message(result: std::result::Result<Vec<NdtCell>, DataError>) -> String {
    result.err().map(|e| e.to_string()).unwrap_or_default()
}

#[test]
fn negative_definite_and_asymmetric_cells_are_refused_naming_file_and_cell() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let mut negative = good_cells();
    negative[3].cov = -Matrix3::identity();
    let mut indefinite = good_cells();
    // Eigenvalues 1, 0.5 and -0.25 (the last entry's sign flipped).
    indefinite[6].cov = Matrix3::from_diagonal(&Vector3::new(1.0, 0.5, -0.25));
    let mut asymmetric = good_cells();
    asymmetric[8].cov[(2, 0)] = 0.1;
    let cases: [(&str, &[NdtCell], &str, &[&str]); 3] = [
        (
            "negative",
            &negative,
            "cell 3",
            &["not positive semi-definite", "smallest eigenvalue -1e0"],
        ),
        (
            "indefinite",
            &indefinite,
            "cell 6",
            &["not positive semi-definite", "smallest eigenvalue -2.5e-1"],
        ),
        (
            "asymmetric",
            &asymmetric,
            "cell 8",
            &["not symmetric", "(0, 2) and (2, 0) differ by 1e-1"],
        ),
    ];
    for (name, cells, cell, needles) in cases {
        for path in write_both(dir.path(), name, cells)? {
            let msg = message(read_cells_checked(&path));
            assert!(
                msg.starts_with(&format!("{}: {cell}: ", path.display())),
                "{msg}"
            );
            for n in needles {
                assert!(msg.contains(n), "{n:?} not in {msg}");
            }
            // The format readers alone still read it (the check is for the network's input).
            let raw = if path.extension().is_some_and(|e| e == "ndt") {
                read_cell_file(&path)?.cells
            } else {
                read_official_cells(&path)?
            };
            let rows = |c: &[NdtCell]| c.iter().map(NdtCell::to_row12).collect::<Vec<_>>();
            assert_eq!(rows(&raw), rows(cells));
        }
    }
    Ok(())
}

#[test]
fn zero_and_good_covariances_pass_in_both_formats() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let mut cells = good_cells();
    // A cell of identical points.
    cells[2].cov = Matrix3::zeros();
    // A planar cell whose smallest eigenvalue is roundoff below zero.
    cells[5].cov = Matrix3::from_diagonal(&Vector3::new(1.0, 0.5, -1e-15));
    for path in write_both(dir.path(), "good", &cells)? {
        assert_eq!(read_cells_checked(&path)?, {
            let mut c = cells.clone();
            if path.extension().is_some_and(|e| e == "bin") {
                // The official format holds no point counts.
                c.iter_mut().for_each(|c| c.n_points = 0);
            }
            c
        });
    }
    Ok(())
}

#[test]
fn the_golden_official_cells_pass() -> Result<()> {
    for i in 0..3 {
        let path = ndt_testkit::golden::official_cells(i);
        assert_eq!(read_cells_checked(&path)?, read_official_cells(&path)?);
    }
    Ok(())
}
