//! Targets whose names are at the 255-byte file-name limit: the temporary name is shortened
//! (never the target's), so every writer works up to the limit and leaves nothing behind.

use std::path::Path;

type TestResult = Result<(), Box<dyn std::error::Error>>;

fn entries(dir: &Path) -> std::io::Result<Vec<String>> {
    let mut names: Vec<String> = std::fs::read_dir(dir)?
        .map(|e| e.map(|e| e.file_name().to_string_lossy().into_owned()))
        .collect::<Result<_, _>>()?;
    names.sort();
    Ok(names)
}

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
