//! The atomic writes: replaced content, unique temporary names under concurrency, no debris and
//! an untouched target whenever a writer fails.

use std::io::Write;
use std::path::Path;

type TestResult = Result<(), Box<dyn std::error::Error>>;

/// Every entry name of `dir`, sorted.
fn entries(dir: &Path) -> std::io::Result<Vec<String>> {
    let mut names: Vec<String> = std::fs::read_dir(dir)?
        .map(|e| e.map(|e| e.file_name().to_string_lossy().into_owned()))
        .collect::<Result<_, _>>()?;
    names.sort();
    Ok(names)
}

fn failing(w: &mut dyn Write) -> std::io::Result<()> {
    w.write_all(b"partial")?;
    Err(std::io::Error::other("boom"))
}

#[test]
fn writes_and_replaces_without_leftovers() -> TestResult {
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("sub").join("a.bin");
    ndt_fs::write(&path, b"first")?;
    ndt_fs::write(&path, b"second")?;
    assert_eq!(std::fs::read(&path)?, b"second");
    assert_eq!(entries(&dir.path().join("sub"))?, ["a.bin"]);
    Ok(())
}

#[test]
fn failed_write_leaves_target_untouched_and_no_debris() -> TestResult {
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("a.bin");
    ndt_fs::write(&path, b"good")?;
    let err = ndt_fs::write_with(&path, failing)
        .err()
        .ok_or("write succeeded")?;
    assert_eq!(err.path, path, "the error names the target");
    assert!(err.to_string().contains("a.bin") && err.to_string().contains("boom"));
    assert_eq!(std::fs::read(&path)?, b"good");
    assert_eq!(entries(dir.path())?, ["a.bin"]);
    // A target that never existed stays absent.
    let new = dir.path().join("new.bin");
    assert!(ndt_fs::write_with(&new, failing).is_err());
    assert!(!new.exists());
    assert_eq!(entries(dir.path())?, ["a.bin"]);
    Ok(())
}

#[test]
fn concurrent_writers_of_one_target_never_share_a_temporary_file() -> TestResult {
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("shared.bin");
    // Each writer writes 64 KiB of its own byte in small pieces, so interleaved writers sharing a
    // temporary file would mix bytes or fail the rename.
    std::thread::scope(|s| {
        let workers: Vec<_> = (0..16u8)
            .map(|t| {
                let path = &path;
                s.spawn(move || {
                    for _ in 0..8 {
                        ndt_fs::write_with(path, |w| {
                            for _ in 0..64 {
                                w.write_all(&[t; 1024])?;
                            }
                            Ok(())
                        })?;
                    }
                    Ok::<(), ndt_fs::FsError>(())
                })
            })
            .collect();
        workers.into_iter().try_for_each(|w| {
            w.join()
                .map_err(|_| "writer panicked")?
                .map_err(|e| e.to_string())
        })
    })?;
    let bytes = std::fs::read(&path)?;
    assert_eq!(bytes.len(), 64 * 1024);
    assert!(
        bytes.iter().all(|&b| b == bytes[0]),
        "bytes of two writers mixed"
    );
    assert_eq!(entries(dir.path())?, ["shared.bin"]);
    Ok(())
}

#[test]
fn write_via_path_keeps_the_extension_and_cleans_up() -> TestResult {
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("plot.svg");
    ndt_fs::write_via_path(&path, |tmp| {
        assert_eq!(tmp.extension().and_then(|e| e.to_str()), Some("svg"));
        assert_eq!(tmp.parent(), path.parent());
        std::fs::write(tmp, b"<svg/>").map_err(|e| ndt_fs::FsError::new(tmp, e))
    })?;
    assert_eq!(std::fs::read(&path)?, b"<svg/>");
    // A failing writer (its own error type passes through) leaves the old file and no debris.
    #[derive(Debug)]
    enum PlotError {
        Draw,
        Fs,
    }
    impl From<ndt_fs::FsError> for PlotError {
        fn from(_: ndt_fs::FsError) -> Self {
            PlotError::Fs
        }
    }
    let result = ndt_fs::write_via_path(&path, |tmp| {
        std::fs::write(tmp, b"half").map_err(|_| PlotError::Fs)?;
        Err::<(), _>(PlotError::Draw)
    });
    assert!(matches!(result, Err(PlotError::Draw)));
    assert_eq!(std::fs::read(&path)?, b"<svg/>");
    assert_eq!(entries(dir.path())?, ["plot.svg"]);
    Ok(())
}

#[test]
fn create_dir_via_appears_whole_or_not_at_all() -> TestResult {
    let dir = tempfile::tempdir()?;
    let db = dir.path().join("db");
    ndt_fs::create_dir_via(&db, |tmp| {
        assert!(!db.exists(), "visible before it is complete");
        ndt_fs::write(&tmp.join("a.npy"), b"a")?;
        ndt_fs::write(&tmp.join("b.json"), b"b")
    })?;
    assert_eq!(entries(&db)?, ["a.npy", "b.json"]);
    // It exists now: refused, content unchanged.
    let again = ndt_fs::create_dir_via(&db, |_| Ok::<(), ndt_fs::FsError>(()));
    let err = again.err().ok_or("second create succeeded")?;
    assert_eq!(err.path, db);
    assert_eq!(err.source.kind(), std::io::ErrorKind::AlreadyExists);
    assert_eq!(entries(&db)?, ["a.npy", "b.json"]);
    // A failing fill leaves nothing behind.
    let other = dir.path().join("other");
    let failed = ndt_fs::create_dir_via(&other, |tmp| {
        ndt_fs::write(&tmp.join("a.npy"), b"a")?;
        Err(ndt_fs::FsError::new(tmp, std::io::Error::other("boom")))
    });
    assert!(failed.is_err());
    assert_eq!(entries(dir.path())?, ["db"]);
    Ok(())
}

#[test]
fn batch_writes_rename_complete_files_and_sync_once() -> TestResult {
    for batch in [ndt_fs::SyncBatch::new(), ndt_fs::SyncBatch::per_file()] {
        let dir = tempfile::tempdir()?;
        assert!(batch.is_empty());
        let (a, b) = (
            dir.path().join("a.bin"),
            dir.path().join("sub").join("b.bin"),
        );
        batch.write(&a, b"first")?;
        batch.write(&a, b"again")?;
        batch.write(&b, b"second")?;
        // A failing write leaves its destination untouched and no temporary file.
        assert!(batch.write_with(&b, failing).is_err());
        // Visible under the final names before the sync, complete.
        assert_eq!(std::fs::read(&a)?, b"again");
        assert_eq!(std::fs::read(&b)?, b"second");
        assert_eq!(batch.len(), 3);
        assert_eq!(batch.finish()?, 3);
        assert_eq!(entries(dir.path())?, ["a.bin", "sub"]);
        assert_eq!(entries(&dir.path().join("sub"))?, ["b.bin"]);
    }
    Ok(())
}

#[test]
fn a_path_without_a_file_name_is_an_error_naming_it() {
    let err = ndt_fs::write(Path::new("/"), b"x").err();
    let err = err.map(|e| e.to_string()).unwrap_or_default();
    assert!(
        err.starts_with("/:") && err.contains("not a file path"),
        "{err}"
    );
}

/// Targets whose names are at the 255-byte file-name limit: the temporary name is shortened
/// (never the target's), so every writer works up to the limit and leaves nothing behind.
#[test]
fn names_of_236_to_255_bytes_are_written_under_their_own_name() -> TestResult {
    let dir = tempfile::tempdir()?;
    for len in [200, 236, 240, 250, 254, 255] {
        // ASCII, and a multi-byte name cut at a character boundary.
        for (stem, ext) in [("a", ".bin"), ("é", ".npy")] {
            let unit = stem.len();
            let reps = (len - ext.len()) / unit;
            let name = format!("{}{}", stem.repeat(reps), ext);
            assert!(name.len() <= 255 && name.len() > len - unit - 1);
            let path = dir.path().join(&name);
            ndt_fs::write(&path, b"x")?;
            ndt_fs::write(&path, b"y")?;
            ndt_fs::write_via_path::<ndt_fs::FsError>(&path, |tmp| {
                let tmp_name = tmp.file_name().map(|n| n.len()).unwrap_or(0);
                assert!(tmp_name <= ndt_fs::MAX_NAME_BYTES, "{tmp_name}");
                assert_eq!(tmp.extension(), path.extension(), "extension kept");
                std::fs::write(tmp, b"z").map_err(|e| ndt_fs::FsError::new(tmp, e))
            })?;
            assert_eq!(std::fs::read(&path)?, b"z");
            let sub = dir
                .path()
                .join(format!("d{}", name.chars().skip(1).collect::<String>()));
            ndt_fs::create_dir_via::<ndt_fs::FsError>(&sub, |tmp| {
                ndt_fs::write(&tmp.join("f"), b"f")
            })?;
            assert!(sub.join("f").is_file());
            std::fs::remove_dir_all(&sub)?;
            std::fs::remove_file(&path)?;
        }
    }
    assert_eq!(entries(dir.path())?, Vec::<String>::new());
    Ok(())
}

/// `replace_dir_via`: an existing directory replaced by a complete new one, nothing left beside
/// it; a failing fill leaves the old one as it was; a missing one is created.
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
