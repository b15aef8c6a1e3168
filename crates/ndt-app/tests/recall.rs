//! `ndt recall` end to end on the golden folder (`ndt_testkit::golden::recall_dir()`) and on
//! bad input (one error line, non-zero exit).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn golden() -> PathBuf {
    ndt_testkit::golden::recall_dir()
}

fn ndt(args: &[&std::ffi::OsStr]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ndt"))
        .arg("recall")
        .args(args)
        .output()
        .expect("run ndt")
}

fn recall(db: &Path, q: &Path, dir: &Path, extra: &[&str]) -> Output {
    let mut a: Vec<&std::ffi::OsStr> = vec![
        "--database-sets".as_ref(),
        db.as_os_str(),
        "--query-sets".as_ref(),
        q.as_os_str(),
        "--descriptors".as_ref(),
        dir.as_os_str(),
    ];
    a.extend(extra.iter().map(|s| std::ffi::OsStr::new(*s)));
    ndt(&a)
}

#[test]
fn golden_folder_reproduces_expected_recall() -> Result<(), Box<dyn std::error::Error>> {
    let g = golden();
    let out_dir = tempfile::tempdir()?;
    let json = out_dir.path().join("recall.json");
    let plot = out_dir.path().join("curve.svg");
    let map = out_dir.path().join("map.png");
    let out = recall(
        &g.join("evaluation_database.pickle"),
        &g.join("evaluation_query.pickle"),
        &g,
        &[
            "--json",
            json.to_str().ok_or("path")?,
            "--plot",
            plot.to_str().ok_or("path")?,
            "--map",
            map.to_str().ok_or("path")?,
            "--map-pair",
            "2,1",
        ],
    );
    let stdout = String::from_utf8(out.stdout)?;
    assert!(
        out.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    // The averages of expected_recall.json: 15.1746..., 22.9441..., 21.31817...
    assert!(
        stdout.contains("average Recall@1 15.17  Recall@1% 22.94  top-1 similarity 21.3182"),
        "{stdout}"
    );
    assert!(
        stdout.contains("| NDT-Transformer (paper) | 93.80 | 97.65 |"),
        "{stdout}"
    );
    assert_eq!(
        stdout
            .lines()
            .filter(|l| l.starts_with(|c: char| c.is_ascii_digit()))
            .count(),
        12,
        "{stdout}"
    );
    let results: serde_json::Value = serde_json::from_slice(&std::fs::read(&json)?)?;
    let expected: serde_json::Value =
        serde_json::from_slice(&std::fs::read(g.join("expected_recall.json"))?)?;
    let a = results["average_recall_at_1_percent"]
        .as_f64()
        .ok_or("number")?;
    let b = expected["average_recall_at_1_percent"]
        .as_f64()
        .ok_or("number")?;
    assert!((a - b).abs() <= 1e-9, "{a} vs {b}");
    assert!(std::fs::read_to_string(&plot)?.contains("<svg"));
    assert_eq!(&std::fs::read(&map)?[..4], b"\x89PNG");
    Ok(())
}

#[test]
fn our_json_sets_give_the_same_result() -> Result<(), Box<dyn std::error::Error>> {
    let g = golden();
    let sets = <ndt_places::EvalSets as ndt_data::sets_pickle::OfficialEvalSets>::read_official(
        &g.join("evaluation_database.pickle"),
        &g.join("evaluation_query.pickle"),
    )?;
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("evaluation.json");
    sets.write_json(&path)?;
    let out = recall(&path, &path, &g, &[]);
    let stdout = String::from_utf8(out.stdout)?;
    assert!(
        out.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("average Recall@1 15.17  Recall@1% 22.94"),
        "{stdout}"
    );
    Ok(())
}

/// Copies the golden descriptors to a temp folder, lets `spoil` change one, runs `ndt recall`.
fn spoiled(
    spoil: impl FnOnce(&Path) -> std::io::Result<()>,
) -> Result<(Output, PathBuf, tempfile::TempDir), Box<dyn std::error::Error>> {
    let g = golden();
    let dir = tempfile::tempdir()?;
    for e in std::fs::read_dir(&g)? {
        let e = e?;
        if e.file_name().to_string_lossy().ends_with(".npy") {
            std::fs::copy(e.path(), dir.path().join(e.file_name()))?;
        }
    }
    spoil(dir.path())?;
    let out = recall(
        &g.join("evaluation_database.pickle"),
        &g.join("evaluation_query.pickle"),
        dir.path(),
        &[],
    );
    let p = dir.path().to_path_buf();
    Ok((out, p, dir))
}

fn one_error_line(out: &Output) -> String {
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.starts_with("error: "), "{err}");
    err
}

#[test]
fn bad_input_is_one_clear_error_line() -> Result<(), Box<dyn std::error::Error>> {
    let g = golden();
    // Wrong row count: query file of run 0 replaced by run 1's.
    let (out, d, _t) = spoiled(|d| {
        std::fs::copy(
            d.join("query_descriptors_1.npy"),
            d.join("query_descriptors_0.npy"),
        )
        .map(|_| ())
    })?;
    let err = one_error_line(&out);
    assert!(
        err.contains(&format!(
            "{}/query_descriptors_0.npy: rows vs queries of run 0: 65 rows, expected 96",
            d.display()
        )),
        "{err}"
    );

    // NaN in a database descriptor (last value of the file).
    let (out, d, _t) = spoiled(|d| {
        let p = d.join("database_descriptors_2.npy");
        let mut b = std::fs::read(&p)?;
        let n = b.len();
        b[n - 4..].copy_from_slice(&f32::NAN.to_le_bytes());
        std::fs::write(&p, b)
    })?;
    let err = one_error_line(&out);
    assert!(
        err.contains(&format!(
            "{}/database_descriptors_2.npy: row 217, column 15 is NaN",
            d.display()
        )),
        "{err}"
    );

    // Missing descriptor folder, truncated pickle, mixed formats.
    let out = recall(
        &g.join("evaluation_database.pickle"),
        &g.join("evaluation_query.pickle"),
        Path::new("/nonexistent/dir"),
        &[],
    );
    assert!(one_error_line(&out).contains("/nonexistent/dir/database_descriptors_0.npy"));
    let dir = tempfile::tempdir()?;
    let cut = dir.path().join("cut.pickle");
    std::fs::write(
        &cut,
        &std::fs::read(g.join("evaluation_query.pickle"))?[..500],
    )?;
    let out = recall(&g.join("evaluation_database.pickle"), &cut, &g, &[]);
    assert!(one_error_line(&out).contains("cut.pickle: pickle byte"));
    let out = recall(
        &g.join("evaluation_database.pickle"),
        &g.join("expected_recall.json"),
        &g,
        &[],
    );
    assert!(one_error_line(&out).contains("must both be official pickles or both EvalSets JSON"));
    Ok(())
}

#[test]
fn database_query_dimension_mismatch_is_reported() -> Result<(), Box<dyn std::error::Error>> {
    // Replace every query file with an 8-column matrix of the right row count.
    let (out, d, _t) = spoiled(|d| {
        for (run, rows) in [(0, 96), (1, 65), (2, 89), (3, 77)] {
            let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
            let mut h =
                format!("{{'descr': '<f4', 'fortran_order': False, 'shape': ({rows}, 8), }}")
                    .into_bytes();
            while (10 + h.len() + 1) % 64 != 0 {
                h.push(b' ');
            }
            h.push(b'\n');
            bytes.extend_from_slice(&(h.len() as u16).to_le_bytes());
            bytes.extend_from_slice(&h);
            bytes.extend(std::iter::repeat_n(0u8, rows * 8 * 4));
            std::fs::write(d.join(format!("query_descriptors_{run}.npy")), bytes)?;
        }
        Ok(())
    })?;
    let err = one_error_line(&out);
    assert!(err.contains(&format!("{0}/query_descriptors_0.npy vs {0}/database_descriptors_0.npy: dimension 8, expected 16", d.display())), "{err}");
    Ok(())
}
