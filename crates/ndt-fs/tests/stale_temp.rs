//! A temporary file left by a crashed writer whose pid this process now has is never opened
//! again: the next name is taken instead. Its own test binary, so this process's call counter
//! starts at 0 and the stale names below are exactly the ones it would pick first.

type TestResult = Result<(), Box<dyn std::error::Error>>;

#[test]
fn a_stale_temporary_file_of_a_crashed_writer_is_not_reused() -> TestResult {
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("a.bin");
    let pid = std::process::id();
    for n in 0..32 {
        std::fs::write(dir.path().join(format!(".a.bin.tmp-{pid}-{n}")), b"stale")?;
    }
    ndt_fs::write(&path, b"fresh")?;
    assert_eq!(std::fs::read(&path)?, b"fresh");
    for n in 0..32 {
        let stale = dir.path().join(format!(".a.bin.tmp-{pid}-{n}"));
        assert_eq!(
            std::fs::read(&stale)?,
            b"stale",
            "{} was reused",
            stale.display()
        );
    }
    assert_eq!(std::fs::read_dir(dir.path())?.count(), 33);
    Ok(())
}
