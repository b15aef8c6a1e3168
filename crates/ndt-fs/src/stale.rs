//! Temporary files of dead writers: recognising our temporary names (`.NAME.tmp-PID-N`, with an
//! optional `.EXT`) and removing, once per directory and process, those whose writer is gone.
//!
//! A writer killed between creating its temporary file and the rename (`kill -9`, power loss)
//! leaves that file behind; the next writer into the same directory removes it. Only entries
//! of exactly our pattern are touched, and only when their pid is not a live process (Unix: the
//! pid does not exist, so no live process, of any user, can own it); this process's own
//! temporary files and those of every live process stay. On other platforms nothing is removed
//! (a pid's liveness cannot be asked without more dependencies).

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// Directories this process has already swept.
static SWEPT: Mutex<BTreeSet<PathBuf>> = Mutex::new(BTreeSet::new());

/// The writer's pid of an `ndt-fs` temporary name (`.NAME.tmp-PID-N` or `.NAME.tmp-PID-N.EXT`),
/// `None` for any other name.
pub fn temp_owner(name: &str) -> Option<u32> {
    let body = name.strip_prefix('.')?;
    let (target, rest) = body.rsplit_once(".tmp-")?;
    if target.is_empty() {
        return None;
    }
    let (pid, rest) = rest.split_once('-')?;
    let n = match rest.split_once('.') {
        Some((n, ext)) if !ext.is_empty() => n,
        Some(_) => return None,
        None => rest,
    };
    let digits = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit());
    if !(digits(pid) && digits(n)) {
        return None;
    }
    pid.parse().ok()
}

/// Whether process `pid` may be alive (`true` when unsure).
#[cfg(unix)]
fn may_be_alive(pid: u32) -> bool {
    if pid == std::process::id() {
        return true;
    }
    let Ok(pid) = libc::pid_t::try_from(pid) else {
        return true;
    };
    if pid <= 0 {
        return true;
    }
    // SAFETY: signal 0 only checks that the process exists; nothing is sent.
    let rc = unsafe { libc::kill(pid, 0) };
    rc == 0 || std::io::Error::last_os_error().raw_os_error() != Some(libc::ESRCH)
}

#[cfg(not(unix))]
fn may_be_alive(_pid: u32) -> bool {
    true
}

/// Removes the temporary files (and temporary directories of [`crate::create_dir_via`]) that
/// writers which are no longer running left in `dir`; returns the paths removed, sorted. Entries
/// that are not ours, or whose writer may be alive, are left alone; an entry that cannot be
/// removed is skipped (the sweep is best effort, the write that triggers it does not fail).
pub fn sweep_stale_temps(dir: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut removed = Vec::new();
    for entry in entries.flatten() {
        let name = entry.file_name();
        let Some(pid) = name.to_str().and_then(temp_owner) else {
            continue;
        };
        if may_be_alive(pid) {
            continue;
        }
        let path = entry.path();
        let gone = match std::fs::symlink_metadata(&path) {
            Ok(m) if m.is_dir() => std::fs::remove_dir_all(&path),
            Ok(_) => std::fs::remove_file(&path),
            Err(e) => Err(e),
        };
        if gone.is_ok() {
            removed.push(path);
        }
    }
    removed.sort();
    removed
}

/// [`sweep_stale_temps`] of `dir` the first time this process writes into it.
pub(crate) fn sweep_once(dir: &Path) {
    {
        let mut swept = SWEPT.lock().unwrap_or_else(|e| e.into_inner());
        if swept.contains(dir) {
            return;
        }
        swept.insert(dir.to_path_buf());
    }
    sweep_stale_temps(dir);
}

#[cfg(test)]
mod tests {
    use super::temp_owner;

    #[test]
    fn only_our_temporary_names_are_recognised() {
        assert_eq!(temp_owner(".a.bin.tmp-123-4"), Some(123));
        assert_eq!(temp_owner(".a.png.tmp-123-4.png"), Some(123));
        assert_eq!(temp_owner(".x~0123456789abcdef.tmp-9-0"), Some(9));
        for other in [
            "a.bin.tmp-123-4",
            "..tmp-1-2",
            ".a.tmp-x-1",
            ".a.tmp-1-",
            ".a.tmp-1-2.",
            ".a.tmp-1",
            ".a.tmp-1-2x",
            ".bashrc",
            ".a.bin",
        ] {
            assert_eq!(temp_owner(other), None, "{other}");
        }
    }
}
