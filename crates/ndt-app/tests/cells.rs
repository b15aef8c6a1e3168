//! `ndt cells` end to end: the binary on tiny generated clouds.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use ndt_data::cell_io::{read_cell_file, read_official_cells};
use ndt_data::cloud_io::{CloudFormat, Encoding, write_cloud_as, write_ply};

type Result<T> = std::result::Result<T, Box<dyn std::error::Error>>;

fn ndt(args: &[&str]) -> Result<Output> {
    Ok(Command::new(env!("CARGO_BIN_EXE_ndt"))
        .arg("cells")
        .args(args)
        .output()?)
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 temp path")
}

fn stderr_lines(out: &Output) -> Vec<String> {
    String::from_utf8_lossy(&out.stderr)
        .lines()
        .map(str::to_string)
        .collect()
}

const SMALL: [&str; 4] = ["--cells", "20", "--radius", "1.0"];

#[test]
fn one_cloud_to_one_official_file() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let input = dir.path().join("1415984726474530.bin");
    write_cloud_as(
        &input,
        &common::scene(2000, 1)?,
        CloudFormat::PointNetVladBin,
    )?;
    let output = dir.path().join("cells.bin");
    let out = ndt(&[&[s(&input), "--output", s(&output)], &SMALL[..]].concat())?;
    assert!(
        out.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8(out.stdout)?;
    assert!(
        stdout.contains("1 clouds, 20 cells, 0 failed"),
        "summary: {stdout}"
    );
    assert_eq!(stdout.lines().count(), 1, "one summary line: {stdout}");
    let cells = read_official_cells(&output)?;
    assert_eq!(cells.len(), 20);
    for c in &cells {
        assert!((c.cov - c.cov.transpose()).abs().max() < 1e-12);
    }
    Ok(())
}

#[test]
fn a_directory_of_mixed_formats_to_own_format_files() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let clouds = dir.path().join("clouds");
    write_cloud_as(
        &clouds.join("a.bin"),
        &common::scene(1500, 2)?,
        CloudFormat::PointNetVladBin,
    )?;
    write_cloud_as(
        &clouds.join("b.pcd"),
        &common::scene(1500, 3)?,
        CloudFormat::Pcd,
    )?;
    write_ply(
        &clouds.join("c.ply"),
        &common::scene(1500, 4)?,
        Encoding::Ascii,
    )?;
    std::fs::write(clouds.join("notes.txt"), "not a cloud")?;
    let output = dir.path().join("out");
    let out = ndt(&[
        &[s(&clouds), "--output", s(&output), "--format", "ndt"],
        &SMALL[..],
    ]
    .concat())?;
    assert!(
        out.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8(out.stdout)?.contains("3 clouds, 60 cells, 0 failed"));
    let mut names: Vec<_> = std::fs::read_dir(&output)?
        .map(|e| e.map(|e| e.file_name().to_string_lossy().into_owned()))
        .collect::<std::io::Result<_>>()?;
    names.sort();
    assert_eq!(
        names,
        ["a.ndt", "b.ndt", "c.ndt"],
        "no temporary or extra files"
    );
    for (name, src) in [("a.ndt", "a.bin"), ("b.ndt", "b.pcd"), ("c.ndt", "c.ply")] {
        let file = read_cell_file(&output.join(name))?;
        assert_eq!(file.cells.len(), 20);
        assert!(
            file.cells.iter().all(|c| c.n_points >= 5),
            "{name}: point counts kept"
        );
        let sampler = file.sampler.ok_or("no sampler parameters")?;
        assert_eq!((sampler.n_cells, sampler.radius), (20, 1.0));
        assert!(file.source.is_some_and(|p| p.ends_with(src)));
        assert!(file.voxel_size_m.is_some_and(|v| v > 0.0));
    }
    Ok(())
}

#[test]
fn output_is_the_same_on_one_and_two_threads() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let clouds = dir.path().join("clouds");
    for i in 0..4 {
        write_cloud_as(
            &clouds.join(format!("{i}.bin")),
            &common::scene(1200, 10 + i)?,
            CloudFormat::PointNetVladBin,
        )?;
    }
    let mut outputs: Vec<Vec<Vec<u8>>> = Vec::new();
    for threads in ["1", "2"] {
        let out_dir = dir.path().join(format!("out{threads}"));
        let out = ndt(&[
            &[s(&clouds), "--output", s(&out_dir), "--threads", threads],
            &SMALL[..],
        ]
        .concat())?;
        assert!(
            out.status.success(),
            "stderr: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        outputs.push(
            (0..4)
                .map(|i| std::fs::read(out_dir.join(format!("{i}_ndt.bin"))))
                .collect::<std::io::Result<_>>()?,
        );
    }
    assert_eq!(outputs[0], outputs[1]);
    Ok(())
}

#[test]
fn a_missing_input_is_one_error_line_and_nothing_written() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let missing = dir.path().join("nope.bin");
    let output = dir.path().join("out");
    let out = ndt(&[s(&missing), "--output", s(&output)])?;
    assert!(!out.status.success());
    let lines = stderr_lines(&out);
    assert_eq!(lines.len(), 1, "stderr: {lines:?}");
    assert!(
        lines[0].starts_with("error: ") && lines[0].contains(s(&missing)),
        "{lines:?}"
    );
    assert!(lines[0].contains("no such file"), "{lines:?}");
    assert!(!output.exists());
    Ok(())
}

#[test]
fn a_wrong_format_is_one_error_line_naming_the_file() -> Result<()> {
    let dir = tempfile::tempdir()?;
    // A 100-byte text file read as KITTI float32 x,y,z,i: 100 is no multiple of 16.
    let pcd = dir.path().join("scan.bin");
    std::fs::write(
        &pcd,
        "not a point cloud, just some text\n"
            .repeat(3)
            .get(..100)
            .unwrap_or(""),
    )?;
    // A file whose extension names no format.
    let txt = dir.path().join("scan.txt");
    std::fs::write(&txt, "1 2 3\n")?;
    let output = dir.path().join("cells.bin");
    for (input, extra, needle) in [
        (&pcd, &["--input-format", "kitti-bin"][..], "multiple of 16"),
        (&txt, &[][..], "unknown point cloud format"),
    ] {
        let out = ndt(&[&[s(input), "--output", s(&output)], extra].concat())?;
        assert!(!out.status.success());
        let lines = stderr_lines(&out);
        assert_eq!(lines.len(), 1, "stderr: {lines:?}");
        assert!(
            lines[0].starts_with("error: ") && lines[0].contains(s(input)),
            "{lines:?}"
        );
        assert!(lines[0].contains(needle), "{lines:?}");
        assert!(!output.exists(), "nothing half-written");
    }
    Ok(())
}

#[test]
fn a_failing_cloud_is_counted_and_the_others_are_written() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let clouds = dir.path().join("clouds");
    write_cloud_as(
        &clouds.join("good.bin"),
        &common::scene(1500, 6)?,
        CloudFormat::PointNetVladBin,
    )?;
    write_cloud_as(
        &clouds.join("tiny.bin"),
        &common::scene(10, 7)?,
        CloudFormat::PointNetVladBin,
    )?;
    let output: PathBuf = dir.path().join("out");
    let out = ndt(&[&[s(&clouds), "--output", s(&output)], &SMALL[..]].concat())?;
    assert!(!out.status.success(), "a failed cloud must fail the run");
    assert!(String::from_utf8(out.stdout.clone())?.contains("2 clouds, 20 cells, 1 failed"));
    let lines = stderr_lines(&out);
    assert_eq!(
        lines.len(),
        2,
        "one line per failure plus the count: {lines:?}"
    );
    assert!(lines[0].contains("tiny.bin"), "{lines:?}");
    assert!(lines[1].contains("1 of 2 clouds failed"), "{lines:?}");
    assert_eq!(read_official_cells(&output.join("good_ndt.bin"))?.len(), 20);
    let names: Vec<_> = std::fs::read_dir(&output)?.collect::<std::io::Result<_>>()?;
    assert_eq!(names.len(), 1, "only the good cloud's file: {names:?}");
    Ok(())
}

#[test]
fn colliding_output_names_are_refused_before_any_work() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let clouds = dir.path().join("clouds");
    write_cloud_as(
        &clouds.join("a.bin"),
        &common::scene(1500, 8)?,
        CloudFormat::PointNetVladBin,
    )?;
    write_cloud_as(
        &clouds.join("a.pcd"),
        &common::scene(1500, 9)?,
        CloudFormat::Pcd,
    )?;
    let output = dir.path().join("out");
    let out = ndt(&[&[s(&clouds), "--output", s(&output)], &SMALL[..]].concat())?;
    assert!(!out.status.success());
    let lines = stderr_lines(&out);
    assert_eq!(lines.len(), 1, "{lines:?}");
    assert!(lines[0].contains("a_ndt.bin"), "{lines:?}");
    assert!(!output.exists());
    Ok(())
}

#[test]
fn invalid_parameters_are_refused() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let input = dir.path().join("a.bin");
    write_cloud_as(
        &input,
        &common::scene(500, 1)?,
        CloudFormat::PointNetVladBin,
    )?;
    let out = ndt(&[
        s(&input),
        "--output",
        s(&dir.path().join("o.bin")),
        "--radius",
        "0",
    ])?;
    assert!(!out.status.success());
    let lines = stderr_lines(&out);
    assert_eq!(lines.len(), 1, "{lines:?}");
    assert!(lines[0].contains("radius"), "{lines:?}");
    Ok(())
}

#[test]
fn weights_set_the_cell_count_to_the_networks() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let input = dir.path().join("scan.ply");
    write_ply(&input, &common::scene(3000, 5)?, Encoding::Binary)?;
    let config = common::tiny_net(24, 8, 0);
    let weights = dir.path().join("tiny.safetensors");
    ndt_net::NdtTransformer::new(config, &candle_core::Device::Cpu)?.save(&weights)?;
    let output = dir.path().join("scan_ndt.bin");
    let cells_with = |extra: &[&str]| -> Result<usize> {
        let base = [s(&input), "--weights", s(&weights), "--radius", "1.0"];
        let out = ndt(&[&base[..], extra, &["-o", s(&output)]].concat())?;
        assert!(out.status.success(), "{:?}", stderr_lines(&out));
        Ok(read_official_cells(&output)?.len())
    };
    assert_eq!(cells_with(&[])?, 24);
    // An explicit network config wins over the stored one, as for `ndt describe`.
    let json = r#"{"n_cells": 30, "d_model": 8, "heads": 2, "feed_forward": 16, "layers": 1,
        "emb_dims": 16, "clusters": 4, "output_dim": 8}"#;
    assert_eq!(cells_with(&["--net-config", json])?, 30);
    // --cells and --weights together are refused by the parser, before anything runs.
    let other = dir.path().join("other_ndt.bin");
    let out = ndt(&[
        s(&input),
        "--weights",
        s(&weights),
        "--cells",
        "24",
        "-o",
        s(&other),
    ])?;
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--cells"));
    assert!(!other.exists());
    // Missing weights: one error line naming the file.
    let missing = dir.path().join("missing.safetensors");
    let out = ndt(&[s(&input), "--weights", s(&missing), "-o", s(&other)])?;
    let lines = stderr_lines(&out);
    assert!(!out.status.success());
    assert_eq!(lines.len(), 1, "{lines:?}");
    assert!(lines[0].contains("missing.safetensors"), "{lines:?}");
    Ok(())
}
