//! Scratch folders for tests, in RAM (`/dev/shm`) where the machine has it: the generator and
//! the converters write every file atomically with an fsync, which costs far more on a disk
//! than the work itself.
//!
//! - [`ram_tempdir`]: a folder removed when its guard drops (one test's files).
//! - [`process_dir`]: a folder shared by the tests of one test process, named by the process
//!   id. A `static` is never dropped, so a fixture kept in one would outlive every run (each run
//!   of a 215 MB fixture left its folder in RAM); instead the folder is made by name, and the
//!   next call from any process removes the folders of processes that have exited.

use std::path::{Path, PathBuf};

/// The folder scratch files go to: `/dev/shm` where it is a folder, else the system's temp.
pub fn scratch_root() -> PathBuf {
    let shm = Path::new("/dev/shm");
    if shm.is_dir() {
        shm.to_path_buf()
    } else {
        std::env::temp_dir()
    }
}

/// A temporary folder under [`scratch_root`], removed when the guard drops.
pub fn ram_tempdir() -> std::io::Result<tempfile::TempDir> {
    tempfile::tempdir_in(scratch_root())
}

/// A fresh, empty folder `ndt-test-<name>-<pid>` under [`scratch_root`] for this process
/// (replacing one left by an earlier process of the same id), after removing the `ndt-test-
/// <name>-*` folders of processes that no longer run. `name` is ASCII letters, digits, `_`.
pub fn process_dir(name: &str) -> std::io::Result<PathBuf> {
    process_dir_in(&scratch_root(), name)
}

fn process_dir_in(root: &Path, name: &str) -> std::io::Result<PathBuf> {
    if name.is_empty() || !name.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_') {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            format!("scratch name {name:?}: use ASCII letters, digits and '_'"),
        ));
    }
    sweep_exited(root, name)?;
    let dir = root.join(format!("ndt-test-{name}-{}", std::process::id()));
    if dir.exists() {
        std::fs::remove_dir_all(&dir)?;
    }
    std::fs::create_dir_all(&dir)?;
    Ok(dir)
}

/// Removes `ndt-test-<name>-<pid>` folders under `root` whose process has exited. Where the
/// system has no `/proc` (liveness cannot be read), folders untouched for a day are removed.
fn sweep_exited(root: &Path, name: &str) -> std::io::Result<()> {
    let prefix = format!("ndt-test-{name}-");
    let proc_fs = Path::new("/proc/self").exists();
    for entry in std::fs::read_dir(root)? {
        let entry = entry?;
        let file_name = entry.file_name();
        let Some(pid) = file_name
            .to_str()
            .and_then(|n| n.strip_prefix(&prefix))
            .and_then(|p| p.parse::<u32>().ok())
        else {
            continue;
        };
        if pid == std::process::id() {
            continue;
        }
        let gone = if proc_fs {
            !Path::new("/proc").join(pid.to_string()).exists()
        } else {
            entry
                .metadata()
                .and_then(|m| m.modified())
                .ok()
                .and_then(|t| t.elapsed().ok())
                .is_some_and(|age| age.as_secs() > 24 * 3600)
        };
        if gone {
            // Another process may sweep the same folder at the same moment: a folder already
            // gone is not an error.
            match std::fs::remove_dir_all(entry.path()) {
                Ok(()) => {}
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(e) => return Err(e),
            }
        }
    }
    Ok(())
}

// Liveness is read from /proc: the rule this test checks is Linux's.
#[cfg(all(test, target_os = "linux"))]
mod tests {
    use super::*;

    #[test]
    fn folders_of_exited_processes_are_removed_and_live_ones_kept() -> std::io::Result<()> {
        let root = tempfile::tempdir()?;
        // No process has this id: Linux's pid_max is at most 2^22.
        let dead = root.path().join("ndt-test-fixture-4194305");
        std::fs::create_dir_all(dead.join("sub"))?;
        std::fs::write(dead.join("sub").join("f.bin"), b"x")?;
        // A live process (this one's parent) and another fixture's name are not touched.
        let parent = std::os::unix::process::parent_id();
        let live = root.path().join(format!("ndt-test-fixture-{parent}"));
        std::fs::create_dir_all(&live)?;
        let other = root.path().join("ndt-test-other-4194305");
        std::fs::create_dir_all(&other)?;
        let mine = process_dir_in(root.path(), "fixture")?;
        assert_eq!(
            mine,
            root.path()
                .join(format!("ndt-test-fixture-{}", std::process::id()))
        );
        assert!(mine.is_dir());
        assert!(!dead.exists(), "the exited process's folder stays");
        assert!(live.is_dir(), "a running process's folder was removed");
        assert!(other.is_dir(), "another fixture's folder was removed");
        // A second call gives an empty folder again.
        std::fs::write(mine.join("old"), b"y")?;
        let again = process_dir_in(root.path(), "fixture")?;
        assert_eq!(std::fs::read_dir(&again)?.count(), 0);
        assert!(process_dir_in(root.path(), "../x").is_err());
        Ok(())
    }
}
