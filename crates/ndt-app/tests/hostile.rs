//! The careless and hostile user (issue #15): no command writes over its own inputs, output
//! names up to the 255-byte limit work, a killed conversion leaves no debris after a rerun,
//! directory inputs say what they skip, `locate` goes on after a bad cloud as `cells` does,
//! `recall` checks its outputs before evaluating.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

use common::{Result, assert_ok, assert_one_error, ndt};
use ndt_data::cloud_io::write_pointnetvlad_bin;
use ndt_index::Descriptors;
use ndt_net::NdtTransformer;

const N_CELLS: usize = 16;
const DIM: usize = 8;

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 temp path")
}

/// Random tiny weights saved in `dir`.
fn tiny_weights(dir: &Path) -> Result<PathBuf> {
    let net = NdtTransformer::new(common::tiny_net(N_CELLS, DIM, 7), &candle_core::Device::Cpu)?;
    let path = dir.join("tiny.safetensors");
    net.save(&path)?;
    Ok(path)
}

/// Every entry name of `dir`, sorted (hidden ones included).
fn names(dir: &Path) -> Result<Vec<String>> {
    let mut names: Vec<String> = std::fs::read_dir(dir)?
        .map(|e| e.map(|e| e.file_name().to_string_lossy().into_owned()))
        .collect::<std::io::Result<_>>()?;
    names.sort();
    Ok(names)
}

fn stdout(out: &Output) -> String {
    String::from_utf8_lossy(&out.stdout).into_owned()
}

#[test]
fn cells_and_describe_never_write_over_their_inputs() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let cloud = dir.path().join("x.bin");
    write_pointnetvlad_bin(&cloud, &common::scene(2000, 1)?)?;
    let cloud_bytes = std::fs::read(&cloud)?;
    // `ndt cells x.bin -o x.bin`, also spelt another way.
    let other_spelling = dir.path().join(".").join("x.bin");
    for output in [&cloud, &other_spelling] {
        let out = ndt(&["cells", s(&cloud), "--cells", "16", "-o", s(output)])?;
        assert_one_error(&out, &["is the input file itself", s(&cloud), s(output)]);
    }
    assert_eq!(std::fs::read(&cloud)?, cloud_bytes);

    // `ndt describe` onto its weights or one of its cell files (also in a directory input).
    let weights = tiny_weights(dir.path())?;
    let weight_bytes = std::fs::read(&weights)?;
    let cells = dir.path().join("cells");
    let cell_file = cells.join("x_ndt.bin");
    assert_ok(&ndt(&[
        "cells",
        s(&cloud),
        "--cells",
        "16",
        "-o",
        s(&cell_file),
    ])?);
    let cell_bytes = std::fs::read(&cell_file)?;
    let describe = |output: &Path, input: &Path| {
        ndt(&[
            "describe",
            "--weights",
            s(&weights),
            s(input),
            "-o",
            s(output),
        ])
    };
    let out = describe(&weights, &cell_file)?;
    assert_one_error(&out, &["is the --weights file itself", s(&weights)]);
    for input in [&cell_file, &cells] {
        let out = describe(&cell_file, input)?;
        assert_one_error(&out, &["is the input file itself", s(&cell_file)]);
    }
    // `ndt cells --weights W -o W`.
    let out = ndt(&[
        "cells",
        s(&cloud),
        "--weights",
        s(&weights),
        "-o",
        s(&weights),
    ])?;
    assert_one_error(&out, &["is the --weights file itself"]);
    assert_eq!(std::fs::read(&weights)?, weight_bytes);
    assert_eq!(std::fs::read(&cell_file)?, cell_bytes);
    // A hard link to the weights is the weights.
    #[cfg(unix)]
    {
        let link = dir.path().join("link.npy");
        std::fs::hard_link(&weights, &link)?;
        let out = describe(&link, &cell_file)?;
        assert_one_error(&out, &["is the --weights file itself", "link.npy"]);
        assert_eq!(std::fs::read(&weights)?, weight_bytes);
    }
    // The ordinary use still works.
    assert_ok(&describe(&dir.path().join("d.npy"), &cells)?);
    Ok(())
}

#[test]
fn eval_train_and_prepare_refuse_outputs_in_or_around_their_inputs() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let data = dir.path().join("prepared");
    std::fs::create_dir_all(data.join("cells"))?;
    std::fs::write(data.join("manifest.json"), "{}")?;
    let weights = tiny_weights(dir.path())?;
    let listing = names(&data)?;
    let eval = |out: &Path| {
        let args = ["eval", "--data", s(&data), "--weights", s(&weights)];
        ndt(&[&args[..], &["--out", s(out)]].concat())
    };
    assert_one_error(&eval(&data)?, &["is the --data directory itself", s(&data)]);
    assert_one_error(
        &eval(dir.path())?,
        &["contains the --data directory", s(&data)],
    );

    let config = dir.path().join("train.toml");
    std::fs::write(&config, "")?;
    let run = dir.path().join("run");
    std::fs::create_dir(&run)?;
    let init = run.join("weights.safetensors");
    std::fs::copy(&weights, &init)?;
    let train = |out: &Path, extra: &[&str]| {
        let args = [
            &[
                "train",
                "--data",
                s(&data),
                "--config",
                s(&config),
                "--out",
                s(out),
            ],
            extra,
        ]
        .concat();
        ndt(&args)
    };
    let out = train(&data, &[])?;
    assert_one_error(&out, &["is the --data directory itself"]);
    let out = train(&run, &["--init", s(&init)])?;
    assert_one_error(&out, &["is the --init file itself", s(&init)]);
    let out = train(dir.path(), &[])?;
    assert_one_error(&out, &["contains the --data directory"]);
    assert_eq!(names(&run)?, ["weights.safetensors"]);

    for (out_dir, how) in [
        (data.clone(), "is the benchmark root directory itself"),
        (
            data.join("prepared"),
            "lies inside the benchmark root directory",
        ),
    ] {
        let out = ndt(&[
            "prepare-oxford",
            "--root",
            s(&data),
            "--out",
            s(&out_dir),
            "--quiet",
        ])?;
        assert_one_error(&out, &[how, s(&data)]);
    }
    assert_eq!(names(&data)?, listing, "nothing was written into --data");
    Ok(())
}

#[test]
fn output_names_up_to_255_bytes_work() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let cloud = dir.path().join("x.bin");
    write_pointnetvlad_bin(&cloud, &common::scene(2000, 2)?)?;
    for len in [236, 250, 255] {
        let name = format!("{}.bin", "c".repeat(len - 4));
        let output = dir.path().join(&name);
        let out = ndt(&["cells", s(&cloud), "--cells", "16", "-o", s(&output)])?;
        assert_ok(&out);
        assert!(output.is_file(), "{len}-byte name written");
    }
    assert_eq!(names(dir.path())?.len(), 4, "no temporary files left");
    Ok(())
}

/// Entries of `dir` that are temporary files of an atomic write.
fn temp_files(dir: &Path) -> Result<Vec<String>> {
    Ok(names(dir)?
        .into_iter()
        .filter(|n| n.starts_with('.') && n.contains(".tmp-"))
        .collect())
}

/// `ndt cells` over a directory, SIGKILLed at seeded random points, then rerun: the output
/// files are byte for byte those of a clean run and no temporary file remains.
#[test]
fn a_killed_conversion_rerun_leaves_exactly_the_files_of_a_clean_run() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let clouds = dir.path().join("clouds");
    for i in 0..24 {
        write_pointnetvlad_bin(
            &clouds.join(format!("{i:02}.bin")),
            &common::scene(3000, 100 + i)?,
        )?;
    }
    let args = |out: &Path| -> Vec<String> {
        [
            "cells",
            s(&clouds),
            "--cells",
            "64",
            "--threads",
            "2",
            "-o",
            s(out),
        ]
        .iter()
        .map(|a| a.to_string())
        .collect()
    };
    let clean = dir.path().join("clean");
    let t = std::time::Instant::now();
    assert_ok(&ndt(&args(&clean)
        .iter()
        .map(String::as_str)
        .collect::<Vec<_>>())?);
    let clean_ms = (t.elapsed().as_millis() as u64).max(20);
    let expected = names(&clean)?;
    assert_eq!(expected.len(), 24);

    let killed = dir.path().join("killed");
    let mut rng = ndt_testkit::Lcg::new(15);
    let mut debris = 0;
    for _ in 0..6 {
        let delay_ms = (rng.unit_f64() * clean_ms as f64) as u64;
        let mut child = Command::new(env!("CARGO_BIN_EXE_ndt"))
            .args(args(&killed))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()?;
        std::thread::sleep(std::time::Duration::from_millis(delay_ms));
        child.kill()?; // SIGKILL on Unix
        child.wait()?;
        if killed.is_dir() {
            debris += temp_files(&killed)?.len();
        }
    }
    eprintln!("kill test: clean run {clean_ms} ms, {debris} temporary files seen after kills");
    assert_ok(&ndt(&args(&killed)
        .iter()
        .map(String::as_str)
        .collect::<Vec<_>>())?);
    assert_eq!(temp_files(&killed)?, Vec::<String>::new(), "debris left");
    assert_eq!(names(&killed)?, expected);
    for name in &expected {
        assert_eq!(
            std::fs::read(killed.join(name))?,
            std::fs::read(clean.join(name))?,
            "{name} differs from the clean run"
        );
    }
    Ok(())
}

/// The debris of a dead `ndt` (a temporary file whose pid is gone) is removed by the next run
/// into the directory.
#[cfg(unix)]
#[test]
fn a_dead_runs_temporary_file_is_removed_by_the_rerun() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let clouds = dir.path().join("clouds");
    write_pointnetvlad_bin(&clouds.join("a.bin"), &common::scene(2000, 3)?)?;
    write_pointnetvlad_bin(&clouds.join("b.bin"), &common::scene(2000, 4)?)?;
    let out_dir = dir.path().join("out");
    std::fs::create_dir(&out_dir)?;
    let mut gone = Command::new("true").spawn()?;
    let pid = gone.id();
    gone.wait()?;
    std::fs::write(out_dir.join(format!(".a_ndt.bin.tmp-{pid}-0")), b"partial")?;
    assert_ok(&ndt(&[
        "cells",
        s(&clouds),
        "--cells",
        "16",
        "-o",
        s(&out_dir),
    ])?);
    assert_eq!(names(&out_dir)?, ["a_ndt.bin", "b_ndt.bin"]);
    Ok(())
}

#[test]
fn directory_inputs_say_what_they_skip_and_take_any_file_name() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let clouds = dir.path().join("clouds");
    write_pointnetvlad_bin(&clouds.join("a.bin"), &common::scene(2000, 5)?)?;
    write_pointnetvlad_bin(&clouds.join("more").join("b.bin"), &common::scene(2000, 6)?)?;
    std::fs::write(clouds.join("notes.txt"), "not a cloud")?;
    #[cfg(unix)]
    let odd = {
        use std::os::unix::ffi::OsStrExt;
        let name = std::ffi::OsStr::from_bytes(b"caf\xe9.bin");
        write_pointnetvlad_bin(&clouds.join(name), &common::scene(2000, 7)?)?;
        1
    };
    #[cfg(not(unix))]
    let odd = 0;
    let out_dir = dir.path().join("out");
    let out = ndt(&["cells", s(&clouds), "--cells", "16", "-o", s(&out_dir)])?;
    assert_ok(&out);
    assert!(
        stdout(&out).contains(&format!("{} clouds", 1 + odd)),
        "{}",
        stdout(&out)
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("skipped 1 subdirectory"), "{stderr}");
    assert!(stderr.contains("more"), "{stderr}");
    assert!(
        stderr.contains("1 file that is not a point cloud file: notes.txt"),
        "{stderr}"
    );
    assert_eq!(names(&out_dir)?.len(), 1 + odd);
    // `ndt describe` over the cells the same way.
    std::fs::create_dir(out_dir.join("sub"))?;
    let weights = tiny_weights(dir.path())?;
    let out = ndt(&[
        "describe",
        "--weights",
        s(&weights),
        s(&out_dir),
        "-o",
        s(&dir.path().join("d.npy")),
    ])?;
    assert_ok(&out);
    assert_eq!(
        Descriptors::read_npy(&dir.path().join("d.npy"))?.rows(),
        1 + odd
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("skipped 1 subdirectory"), "{stderr}");
    Ok(())
}

#[test]
fn locate_goes_on_after_a_bad_cloud_and_counts_it() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let weights = tiny_weights(dir.path())?;
    let data: Vec<f32> = (0..4 * DIM).map(|i| (i % 7) as f32 * 0.1).collect();
    let npy = dir.path().join("db.npy");
    Descriptors::from_vec(data, DIM, "test")?.write_npy(&npy)?;
    let places = dir.path().join("places.csv");
    std::fs::write(&places, "northing,easting\n0,0\n1,0\n2,0\n3,0\n")?;
    let db = dir.path().join("db");
    assert_ok(&common::index_build(&npy, &places, &db, false)?);
    let good = dir.path().join("good.bin");
    write_pointnetvlad_bin(&good, &common::scene(2000, 8)?)?;
    let junk = dir.path().join("junk.bin");
    std::fs::write(&junk, [1u8; 7])?;
    let out = ndt(&[
        "locate",
        "--weights",
        s(&weights),
        "--index",
        s(&db),
        s(&good),
        s(&junk),
        s(&good),
    ])?;
    assert!(!out.status.success());
    let lines: Vec<&str> = std::str::from_utf8(&out.stdout)?.lines().collect();
    assert_eq!(lines.len(), 2, "both good clouds located: {lines:?}");
    let stderr = String::from_utf8_lossy(&out.stderr);
    let errors: Vec<&str> = stderr.lines().collect();
    assert_eq!(errors.len(), 2, "{stderr}");
    assert!(
        errors[0].starts_with("error: ") && errors[0].contains("junk.bin"),
        "{stderr}"
    );
    assert!(errors[1].contains("1 of 3 clouds failed"), "{stderr}");
    Ok(())
}

#[test]
fn recall_checks_every_output_before_evaluating() -> Result<()> {
    let golden = ndt_testkit::golden::recall_dir();
    let dir = tempfile::tempdir()?;
    // A copy: a broken check must never write into the golden folder.
    let copy = dir.path().join("golden");
    std::fs::create_dir(&copy)?;
    for entry in std::fs::read_dir(&golden)? {
        let entry = entry?;
        if entry.path().is_file() {
            std::fs::copy(entry.path(), copy.join(entry.file_name()))?;
        }
    }
    let db = copy.join("evaluation_database.pickle");
    let q = copy.join("evaluation_query.pickle");
    let recall = |extra: &[&str]| {
        let args = [
            &[
                "recall",
                "--database-sets",
                s(&db),
                "--query-sets",
                s(&q),
                "--descriptors",
                s(&copy),
            ],
            extra,
        ]
        .concat();
        ndt(&args)
    };
    let inputs = names(&copy)?;
    let npy = inputs
        .iter()
        .find(|n| n.ends_with(".npy"))
        .ok_or("no descriptor file in the golden folder")?;
    let npy_bytes = std::fs::read(copy.join(npy))?;
    let cases: Vec<(Vec<String>, &str)> = vec![
        (
            vec!["--json".into(), s(dir.path()).into()],
            "is a directory",
        ),
        (
            vec!["--json".into(), s(&copy.join(npy)).into()],
            "is the --descriptors file itself",
        ),
        (
            vec!["--json".into(), s(&db).into()],
            "is the --database-sets file itself",
        ),
        (
            vec![
                "--json".into(),
                s(&dir.path().join("r.json")).into(),
                "--plot".into(),
                s(&dir.path().join("r.json")).into(),
            ],
            "is also given as another output",
        ),
        (
            vec![
                "--map".into(),
                s(&dir.path().join("m.png")).into(),
                "--map-pair".into(),
                "1,1".into(),
            ],
            "--map-pair 1,1: no such pair",
        ),
        (
            vec![
                "--map".into(),
                s(&dir.path().join("m.png")).into(),
                "--map-pair".into(),
                "x".into(),
            ],
            "--map-pair \"x\"",
        ),
    ];
    for (extra, needle) in cases {
        let extra: Vec<&str> = extra.iter().map(String::as_str).collect();
        let out = recall(&extra)?;
        assert_one_error(&out, &[needle]);
        assert_eq!(stdout(&out), "", "nothing evaluated before the error");
    }
    assert_eq!(names(&copy)?, inputs);
    assert_eq!(std::fs::read(copy.join(npy))?, npy_bytes);
    Ok(())
}

#[test]
fn index_build_force_replaces_only_a_database_and_never_its_inputs() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let write_inputs = |n: usize, at: &Path| -> Result<(PathBuf, PathBuf)> {
        let data: Vec<f32> = (0..n * DIM).map(|i| i as f32).collect();
        let npy = at.join(format!("d{n}.npy"));
        Descriptors::from_vec(data, DIM, "test")?.write_npy(&npy)?;
        let mut csv = String::from("northing,easting\n");
        for i in 0..n {
            csv.push_str(&format!("{i},0\n"));
        }
        let places = at.join(format!("p{n}.csv"));
        std::fs::write(&places, csv)?;
        Ok((npy, places))
    };
    let build = common::index_build;
    let (npy3, places3) = write_inputs(3, dir.path())?;
    let (npy5, places5) = write_inputs(5, dir.path())?;
    let db = dir.path().join("db");
    assert_ok(&build(&npy3, &places3, &db, false)?);
    assert_one_error(
        &build(&npy5, &places5, &db, false)?,
        &["already exists", "--force"],
    );
    assert_ok(&build(&npy5, &places5, &db, true)?);
    let info = ndt(&["index", "info", s(&db)])?;
    assert_ok(&info);
    assert!(stdout(&info).contains("5 places"), "{}", stdout(&info));
    let mut listing = names(dir.path())?;
    listing.retain(|n| n.starts_with('.'));
    assert_eq!(listing, Vec::<String>::new(), "nothing left beside the DB");

    // Not a database: never replaced.
    let other = dir.path().join("photos");
    std::fs::create_dir(&other)?;
    std::fs::write(other.join("keep.jpg"), b"jpg")?;
    let out = build(&npy3, &places3, &other, true)?;
    assert_one_error(&out, &["photos", "not a descriptor database"]);
    assert_eq!(names(&other)?, ["keep.jpg"]);
    // A DB holding the inputs: replacing it would delete them.
    let (npy_in, places_in) = write_inputs(2, &db)?;
    let out = build(&npy_in, &places_in, &db, true)?;
    assert_one_error(&out, &["contains the --descriptors file"]);
    assert!(npy_in.is_file() && places_in.is_file());
    Ok(())
}
