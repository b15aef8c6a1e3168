//! The temporary files of a writer that died are removed by the next writer into their
//! directory; those of a live process (another one, and this one) stay; other files too.

type TestResult = Result<(), Box<dyn std::error::Error>>;

/// The pid of a process that has exited and been reaped.
fn dead_pid() -> std::io::Result<u32> {
    let mut child = std::process::Command::new("true").spawn()?;
    let pid = child.id();
    child.wait()?;
    Ok(pid)
}

#[cfg(unix)]
#[test]
fn a_dead_writers_temporary_file_is_removed_a_live_ones_stays() -> TestResult {
    let dir = tempfile::tempdir()?;
    let dead = dead_pid()?;
    let mut live = std::process::Command::new("sleep").arg("30").spawn()?;
    let me = std::process::id();
    let names = [
        format!(".a.bin.tmp-{dead}-0"),
        format!(".plot.png.tmp-{dead}-3.png"),
        format!(".db.tmp-{dead}-1"),
        format!(".a.bin.tmp-{}-0", live.id()),
        format!(".a.bin.tmp-{me}-999"),
        format!("a.bin.tmp-{dead}-0"),
        format!(".a.bin.tmp-{dead}-x"),
        "keep.bin".to_string(),
    ];
    for name in &names {
        if name.starts_with(".db.") {
            std::fs::create_dir(dir.path().join(name))?;
            std::fs::write(dir.path().join(name).join("places.json"), b"[]")?;
        } else {
            std::fs::write(dir.path().join(name), b"stale")?;
        }
    }
    ndt_fs::write(&dir.path().join("a.bin"), b"fresh")?;
    let mut left: Vec<String> = std::fs::read_dir(dir.path())?
        .map(|e| e.map(|e| e.file_name().to_string_lossy().into_owned()))
        .collect::<Result<_, _>>()?;
    left.sort();
    let mut expected: Vec<String> = names[3..].to_vec();
    expected.push("a.bin".to_string());
    expected.sort();
    live.kill()?;
    live.wait()?;
    assert_eq!(left, expected);
    Ok(())
}

#[cfg(unix)]
#[test]
fn the_sweep_reports_what_it_removed() -> TestResult {
    let dir = tempfile::tempdir()?;
    let dead = dead_pid()?;
    let stale = dir.path().join(format!(".x.npy.tmp-{dead}-7"));
    std::fs::write(&stale, b"partial")?;
    assert_eq!(ndt_fs::sweep_stale_temps(dir.path()), vec![stale.clone()]);
    assert!(!stale.exists());
    assert!(ndt_fs::sweep_stale_temps(dir.path()).is_empty());
    Ok(())
}
