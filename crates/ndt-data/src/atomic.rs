//! Atomic file writes: write to a temporary file in the destination's directory, flush, then
//! rename over the destination, so a reader or a crash never sees a half-written file.

use std::io::Write;
use std::path::{Path, PathBuf};

use crate::DataError;

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> DataError + '_ {
    move |source| DataError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// The temporary path used while `path` is being written (same directory, hidden, unique per
/// process and thread so parallel writers never collide).
fn temp_path(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tid = format!("{:?}", std::thread::current().id());
    let tid: String = tid.chars().filter(|c| c.is_ascii_digit()).collect();
    path.with_file_name(format!(".{name}.tmp-{}-{tid}", std::process::id()))
}

/// Writes a file atomically with the bytes `write` produces. On any error the temporary file is
/// removed and the destination is left untouched.
pub fn write_atomic_with(
    path: &Path,
    write: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> Result<(), DataError> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    }
    let tmp = temp_path(path);
    let result = (|| {
        let file = std::fs::File::create(&tmp)?;
        let mut buf = std::io::BufWriter::new(file);
        write(&mut buf)?;
        let file = buf.into_inner().map_err(|e| e.into_error())?;
        file.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if let Err(source) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(DataError::Io {
            path: path.to_path_buf(),
            source,
        });
    }
    Ok(())
}

/// Writes `bytes` to `path` atomically.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), DataError> {
    write_atomic_with(path, |w| w.write_all(bytes))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_and_replaces_without_leftovers() -> Result<(), DataError> {
        let dir = tempfile::tempdir().map_err(io_err(Path::new("tempdir")))?;
        let path = dir.path().join("sub").join("a.bin");
        write_atomic(&path, b"first")?;
        write_atomic(&path, b"second")?;
        assert_eq!(std::fs::read(&path).map_err(io_err(&path))?, b"second");
        let names: Vec<_> = std::fs::read_dir(path.parent().unwrap_or(dir.path()))
            .map_err(io_err(dir.path()))?
            .filter_map(|e| e.ok())
            .map(|e| e.file_name())
            .collect();
        assert_eq!(names.len(), 1, "temporary files left behind: {names:?}");
        Ok(())
    }

    #[test]
    fn failed_write_leaves_destination_untouched() -> Result<(), DataError> {
        let dir = tempfile::tempdir().map_err(io_err(Path::new("tempdir")))?;
        let path = dir.path().join("a.bin");
        write_atomic(&path, b"good")?;
        let err = write_atomic_with(&path, |w| {
            w.write_all(b"partial")?;
            Err(std::io::Error::other("boom"))
        });
        assert!(err.is_err());
        assert_eq!(std::fs::read(&path).map_err(io_err(&path))?, b"good");
        assert_eq!(
            std::fs::read_dir(dir.path())
                .map_err(io_err(dir.path()))?
                .count(),
            1
        );
        Ok(())
    }
}
