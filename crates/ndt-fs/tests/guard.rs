//! `refuse_overwrite` / `InputGuard`: an output that is an input (by another spelling, a hard
//! link, a symbolic link, a file that does not exist yet), a directory output that holds or
//! lies inside an input, all refused with both paths named; unrelated outputs pass.

use std::path::Path;

use ndt_fs::{InputGuard, Output, refuse_overwrite};

type TestResult = Result<(), Box<dyn std::error::Error>>;

/// Asserts a refusal naming the output and the input.
fn refused(result: Result<(), ndt_fs::FsError>, output: &Path, input: &Path, how: &str) {
    let err = result.expect_err("expected a refusal");
    let msg = err.to_string();
    assert_eq!(err.path, output);
    assert!(msg.contains(&output.display().to_string()), "{msg}");
    assert!(msg.contains(&input.display().to_string()), "{msg}");
    assert!(msg.contains(how), "{how:?} not in {msg}");
}

#[test]
fn an_output_file_that_is_an_input_is_refused_under_any_spelling() -> TestResult {
    let dir = tempfile::tempdir()?;
    let input = dir.path().join("x.bin");
    std::fs::write(&input, b"cloud")?;
    std::fs::create_dir(dir.path().join("sub"))?;
    let other_spelling = dir.path().join("sub").join("..").join(".").join("x.bin");
    for output in [input.clone(), other_spelling] {
        refused(
            refuse_overwrite(&[Output::File(&output)], &[("input", &input)]),
            &output,
            &input,
            "is the input file itself",
        );
    }
    // Relative to the working directory: the same file.
    let cwd_relative = pathdiff(&input)?;
    refused(
        refuse_overwrite(&[Output::File(&cwd_relative)], &[("--weights", &input)]),
        &cwd_relative,
        &input,
        "is the --weights file itself",
    );
    assert!(
        refuse_overwrite(
            &[Output::File(&dir.path().join("x_ndt.bin"))],
            &[("input", &input)]
        )
        .is_ok()
    );
    assert_eq!(std::fs::read(&input)?, b"cloud");
    Ok(())
}

/// `path` relative to the current directory (`../../..` up to `/`, then the path).
fn pathdiff(path: &Path) -> std::io::Result<std::path::PathBuf> {
    let cwd = std::env::current_dir()?;
    let ups = cwd.components().count() - 1;
    let mut rel = std::path::PathBuf::new();
    for _ in 0..ups {
        rel.push("..");
    }
    Ok(rel.join(path.strip_prefix("/").unwrap_or(path)))
}

#[cfg(unix)]
#[test]
fn hard_and_symbolic_links_to_an_input_are_the_input() -> TestResult {
    let dir = tempfile::tempdir()?;
    let input = dir.path().join("w.safetensors");
    std::fs::write(&input, b"weights")?;
    let hard = dir.path().join("hard.npy");
    std::fs::hard_link(&input, &hard)?;
    let soft = dir.path().join("soft.npy");
    std::os::unix::fs::symlink(&input, &soft)?;
    for output in [&hard, &soft] {
        refused(
            refuse_overwrite(&[Output::File(output)], &[("input", &input)]),
            output,
            &input,
            "is the input file itself",
        );
    }
    // The same through a symbolic link to the directory, for a file that does not exist yet
    // on either side (an input named twice, as output and input).
    let link_dir = dir.path().join("link");
    std::os::unix::fs::symlink(dir.path(), &link_dir)?;
    let future = dir.path().join("new.npy");
    let via_link = link_dir.join("new.npy");
    refused(
        refuse_overwrite(&[Output::File(&via_link)], &[("input", &future)]),
        &via_link,
        &future,
        "is the input file itself",
    );
    Ok(())
}

#[test]
fn a_directory_output_must_not_be_hold_or_lie_inside_an_input() -> TestResult {
    let dir = tempfile::tempdir()?;
    let root = dir.path().join("benchmark");
    std::fs::create_dir_all(root.join("oxford"))?;
    let weights = dir.path().join("w.st");
    std::fs::write(&weights, b"w")?;
    let guard = InputGuard::new([root.as_path(), weights.as_path()]);
    refused(
        guard.check(Output::Dir(&root)),
        &root,
        &root,
        "is the input directory itself",
    );
    let inside = root.join("oxford").join("prepared");
    refused(
        guard.check(Output::Dir(&inside)),
        &inside,
        &root,
        "lies inside the input directory",
    );
    refused(
        guard.check(Output::Dir(dir.path())),
        dir.path(),
        &root,
        "contains the input",
    );
    // A nested output may lie inside an input directory, but still not hold one.
    assert!(guard.check(Output::NestedDir(&inside)).is_ok());
    refused(
        guard.check(Output::NestedDir(dir.path())),
        dir.path(),
        &root,
        "contains the input",
    );
    // A sibling whose name starts like the input is not inside it.
    let sibling = dir.path().join("benchmark2");
    assert!(guard.check(Output::Dir(&sibling)).is_ok());
    assert!(
        guard
            .check(Output::File(&root.join("oxford").join("x.json")))
            .is_ok()
    );
    // A file output inside a directory output is only a file.
    let file_in = dir.path().join("out").join("w.st");
    assert!(guard.check(Output::File(&file_in)).is_ok());
    Ok(())
}

#[test]
fn many_inputs_are_checked_by_lookup() -> TestResult {
    let dir = tempfile::tempdir()?;
    let inputs: Vec<_> = (0..2000)
        .map(|i| dir.path().join(format!("{i:05}.bin")))
        .collect();
    for p in &inputs {
        std::fs::write(p, b"c")?;
    }
    let guard = InputGuard::new(inputs.iter().map(|p| p.as_path()));
    let outputs: Vec<_> = (0..2000)
        .map(|i| dir.path().join(format!("{i:05}_ndt.bin")))
        .collect();
    guard.check_all(outputs.iter().map(|p| Output::File(p)))?;
    refused(
        guard.check(Output::File(&inputs[1234])),
        &inputs[1234],
        &inputs[1234],
        "is the input file itself",
    );
    Ok(())
}

#[test]
fn two_outputs_that_are_one_file_are_refused() -> TestResult {
    let dir = tempfile::tempdir()?;
    let a = dir.path().join("r.json");
    let b = dir.path().join(".").join("r.json");
    let err = refuse_overwrite(&[Output::File(&a), Output::File(&b)], &[])
        .expect_err("expected a refusal");
    assert!(
        err.to_string().contains("is also given as another output"),
        "{err}"
    );
    Ok(())
}
