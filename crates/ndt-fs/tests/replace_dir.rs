//! `replace_dir_via`: an existing directory replaced by a complete new one, nothing left beside
//! it; a failing fill leaves the old one as it was; a missing one is created.

type TestResult = Result<(), Box<dyn std::error::Error>>;

fn entries(dir: &std::path::Path) -> std::io::Result<Vec<String>> {
    let mut names: Vec<String> = std::fs::read_dir(dir)?
        .map(|e| e.map(|e| e.file_name().to_string_lossy().into_owned()))
        .collect::<Result<_, _>>()?;
    names.sort();
    Ok(names)
}

#[test]
fn an_existing_directory_is_replaced_whole() -> TestResult {
    let parent = tempfile::tempdir()?;
    let db = parent.path().join("db");
    ndt_fs::create_dir_via::<ndt_fs::FsError>(&db, |tmp| {
        ndt_fs::write(&tmp.join("a"), b"old")?;
        ndt_fs::write(&tmp.join("old-only"), b"old")
    })?;
    ndt_fs::replace_dir_via::<ndt_fs::FsError>(&db, |tmp| ndt_fs::write(&tmp.join("a"), b"new"))?;
    assert_eq!(entries(&db)?, ["a"]);
    assert_eq!(std::fs::read(db.join("a"))?, b"new");
    assert_eq!(
        entries(parent.path())?,
        ["db"],
        "no old or temporary directory left"
    );

    let failed = ndt_fs::replace_dir_via(&db, |tmp| {
        ndt_fs::write(&tmp.join("a"), b"partial")?;
        Err(ndt_fs::FsError::new(tmp, std::io::Error::other("boom")))
    });
    assert!(failed.is_err());
    assert_eq!(std::fs::read(db.join("a"))?, b"new");
    assert_eq!(entries(parent.path())?, ["db"]);

    let fresh = parent.path().join("fresh");
    ndt_fs::replace_dir_via::<ndt_fs::FsError>(&fresh, |tmp| ndt_fs::write(&tmp.join("f"), b"f"))?;
    assert_eq!(entries(&fresh)?, ["f"]);
    Ok(())
}
