//! The atomic write itself: unique temporary names beside the target, write, fsync, rename,
//! directory fsync, and clean-up on every error path.

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use crate::FsError;

/// Calls of this process so far: with the pid, makes every temporary name unique per process
/// and call (two threads writing the same target never share a temporary file).
static CALLS: AtomicU64 = AtomicU64::new(0);

/// Attempts at a fresh temporary name before giving up (a name is only taken again when a
/// crashed process with the same pid left its temporary file behind).
const NAME_ATTEMPTS: u32 = 64;

/// The directory holding `path` (`.` for a bare file name).
pub(crate) fn dir_of(path: &Path) -> &Path {
    match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    }
}

/// The final component of `path`, or an error naming `path` if it has none (`/`, `..`).
fn file_name(path: &Path) -> Result<String, FsError> {
    path.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .ok_or_else(|| {
            FsError::new(
                path,
                std::io::Error::new(std::io::ErrorKind::InvalidInput, "not a file path"),
            )
        })
}

/// The longest file name (bytes) the common filesystems take (ext4, XFS, APFS, NTFS in UTF-16
/// units): temporary names stay within it even when the target's own name is at the limit.
pub const MAX_NAME_BYTES: usize = 255;

/// A fresh temporary name beside `path`: `.NAME.tmp-PID-N`, plus `.EXT` when `keep_ext`. When
/// that would exceed [`MAX_NAME_BYTES`], NAME is cut to a prefix (at a character boundary)
/// followed by `~` and 16 hex digits of a hash of the whole name, so the temporary name still
/// fits and still says which target it belongs to; the target's name is never changed.
fn temp_name(path: &Path, name: &str, keep_ext: bool) -> PathBuf {
    let n = CALLS.fetch_add(1, Ordering::Relaxed);
    let mut suffix = format!(".tmp-{}-{n}", std::process::id());
    if keep_ext && let Some(ext) = path.extension() {
        let ext = ext.to_string_lossy();
        // An extension too long to keep beside the hash is dropped (the writer then decides the
        // format some other way, as for a target without an extension).
        if suffix.len() + 1 + ext.len() + 1 + HASHED_NAME_BYTES <= MAX_NAME_BYTES {
            suffix.push('.');
            suffix.push_str(&ext);
        }
    }
    let budget = MAX_NAME_BYTES - 1 - suffix.len();
    let tmp = if name.len() <= budget {
        format!(".{name}{suffix}")
    } else {
        let mut cut = budget - HASHED_NAME_BYTES;
        while !name.is_char_boundary(cut) {
            cut -= 1;
        }
        format!(".{}~{:016x}{suffix}", &name[..cut], fnv1a(name.as_bytes()))
    };
    path.with_file_name(tmp)
}

/// Bytes a shortened name adds after its prefix: `~` and 16 hex digits.
const HASHED_NAME_BYTES: usize = 17;

/// 64-bit FNV-1a: a stable hash of a long target name (not for security).
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// Creates the parent directory of `path` if needed, and (once per directory and process)
/// removes the temporary files that dead writers left in it ([`crate::sweep_stale_temps`]).
fn create_parent(path: &Path) -> Result<(), FsError> {
    let dir = dir_of(path);
    std::fs::create_dir_all(dir).map_err(FsError::on(dir))?;
    crate::stale::sweep_once(dir);
    Ok(())
}

/// Creates (exclusively) a new temporary file beside `path`.
fn create_temp(path: &Path, keep_ext: bool) -> Result<(File, PathBuf), FsError> {
    let name = file_name(path)?;
    let mut last = None;
    for _ in 0..NAME_ATTEMPTS {
        let tmp = temp_name(path, &name, keep_ext);
        match std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&tmp)
        {
            Ok(file) => return Ok((file, tmp)),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => last = Some(e),
            Err(e) => return Err(FsError::new(path, e)),
        }
    }
    Err(FsError::new(
        path,
        last.unwrap_or_else(|| std::io::Error::other("no free temporary name")),
    ))
}

/// `fsync` of a directory (makes the renames into it durable); a no-op where directories
/// cannot be opened as files (Windows).
pub(crate) fn sync_dir(dir: &Path) -> Result<(), FsError> {
    #[cfg(unix)]
    {
        File::open(dir)
            .and_then(|d| d.sync_all())
            .map_err(FsError::on(dir))?;
    }
    #[cfg(not(unix))]
    let _ = dir;
    Ok(())
}

/// Writes `path` through a fresh temporary file beside it: every byte written (and with `sync`
/// the data on disk, then the directory entry) before the rename makes it visible. On any error
/// the temporary file is removed and the destination is left untouched.
pub(crate) fn write_via_temp(
    path: &Path,
    write: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
    sync: bool,
) -> Result<(), FsError> {
    create_parent(path)?;
    let (file, tmp) = create_temp(path, false)?;
    let result = (|| {
        let mut buf = std::io::BufWriter::new(file);
        write(&mut buf)?;
        let file = buf.into_inner().map_err(|e| e.into_error())?;
        if sync {
            file.sync_all()?;
        }
        drop(file);
        std::fs::rename(&tmp, path)
    })();
    if let Err(source) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(FsError::new(path, source));
    }
    if sync {
        sync_dir(dir_of(path))?;
    }
    Ok(())
}

/// Writes the bytes `write` produces (through a `BufWriter`) to `path` atomically, creating its
/// directory if needed. On any error, the writer's included, the temporary file is removed and
/// `path` is left as it was; the error names `path`.
pub fn write_with(
    path: &Path,
    write: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> Result<(), FsError> {
    write_via_temp(path, write, true)
}

/// Writes `bytes` to `path` atomically (see [`write_with`]).
pub fn write(path: &Path, bytes: &[u8]) -> Result<(), FsError> {
    write_with(path, |w| w.write_all(bytes))
}

/// Writes `path` atomically with a writer that opens a path itself (a plotters backend, a
/// library that only saves to a path): `write` receives a fresh, empty temporary file beside
/// `path` with the same extension (`.NAME.tmp-PID-N.EXT`), so extension-based format choices
/// still work. After `write` returns `Ok` the file is synced and renamed over `path`; on any
/// error the temporary file is removed and `path` is left as it was. The writer's own error
/// type passes through unchanged.
pub fn write_via_path<E: From<FsError>>(
    path: &Path,
    write: impl FnOnce(&Path) -> Result<(), E>,
) -> Result<(), E> {
    create_parent(path)?;
    let (file, tmp) = create_temp(path, true)?;
    drop(file);
    if let Err(e) = write(&tmp) {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    let result = File::open(&tmp)
        .and_then(|f| f.sync_all())
        .and_then(|()| std::fs::rename(&tmp, path));
    if let Err(source) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(FsError::new(path, source).into());
    }
    sync_dir(dir_of(path))?;
    Ok(())
}

/// A fresh temporary sibling directory of `dir` filled by `fill` and synced; removed on any
/// error.
fn filled_temp_dir<E: From<FsError>>(
    dir: &Path,
    fill: impl FnOnce(&Path) -> Result<(), E>,
) -> Result<PathBuf, E> {
    let name = file_name(dir)?;
    create_parent(dir)?;
    let mut tmp = None;
    for _ in 0..NAME_ATTEMPTS {
        let candidate = temp_name(dir, &name, false);
        match std::fs::create_dir(&candidate) {
            Ok(()) => {
                tmp = Some(candidate);
                break;
            }
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
            Err(e) => return Err(FsError::new(dir, e).into()),
        }
    }
    let tmp = tmp.ok_or_else(|| {
        FsError::new(
            dir,
            std::io::Error::other("no free temporary directory name"),
        )
    })?;
    if let Err(e) = fill(&tmp).and_then(|()| sync_dir(&tmp).map_err(E::from)) {
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(e);
    }
    Ok(tmp)
}

/// Creates the new directory `dir` atomically: `fill` writes its content into a fresh
/// temporary sibling (`.NAME.tmp-PID-N`), which is then synced and renamed to `dir`, and the
/// parent synced. `dir` must not exist (an `AlreadyExists` error naming it otherwise); on any
/// error the temporary directory is removed and nothing appears under `dir`. `fill` should
/// write its files with [`write`] (each synced) so the content is durable with the rename.
pub fn create_dir_via<E: From<FsError>>(
    dir: &Path,
    fill: impl FnOnce(&Path) -> Result<(), E>,
) -> Result<(), E> {
    let already = || {
        FsError::new(
            dir,
            std::io::Error::new(std::io::ErrorKind::AlreadyExists, "already exists"),
        )
    };
    if dir.exists() {
        return Err(already().into());
    }
    let tmp = filled_temp_dir(dir, fill)?;
    let result = if dir.exists() {
        Err(already())
    } else {
        std::fs::rename(&tmp, dir).map_err(|e| FsError::new(dir, e))
    };
    if let Err(e) = result {
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(e.into());
    }
    sync_dir(dir_of(dir))?;
    Ok(())
}

/// Replaces the directory `dir` with a new one that `fill` writes into a fresh temporary
/// sibling (as [`create_dir_via`]; a `dir` that does not exist is simply created). The switch
/// is one atomic exchange on Linux (`renameat2(RENAME_EXCHANGE)`): a reader or a crash sees the
/// old directory or the new one, never neither. Where the exchange is not available, the old
/// directory is first renamed aside to `.NAME.old-PID-N` (a name the debris sweep never
/// removes, so a crash between the two renames leaves it recoverable). The old content is then
/// removed. On any error before the switch the temporary directory is removed and `dir` is as
/// it was. The caller decides whether `dir` may be replaced at all (check what it holds first).
pub fn replace_dir_via<E: From<FsError>>(
    dir: &Path,
    fill: impl FnOnce(&Path) -> Result<(), E>,
) -> Result<(), E> {
    if !dir.exists() {
        return create_dir_via(dir, fill);
    }
    if !dir.is_dir() {
        return Err(FsError::new(
            dir,
            std::io::Error::new(std::io::ErrorKind::InvalidInput, "is not a directory"),
        )
        .into());
    }
    let tmp = filled_temp_dir(dir, fill)?;
    let old = match exchange(&tmp, dir) {
        Ok(()) => tmp,
        Err(_) => {
            let aside = old_name(&tmp);
            let moved = std::fs::rename(dir, &aside).and_then(|()| {
                std::fs::rename(&tmp, dir).inspect_err(|_| {
                    let _ = std::fs::rename(&aside, dir);
                })
            });
            if let Err(e) = moved {
                let _ = std::fs::remove_dir_all(&tmp);
                return Err(FsError::new(dir, e).into());
            }
            aside
        }
    };
    sync_dir(dir_of(dir))?;
    std::fs::remove_dir_all(&old).map_err(|e| FsError::new(&old, e))?;
    Ok(())
}

/// `.NAME.old-PID-N` for the temporary `.NAME.tmp-PID-N` (same length, not swept).
fn old_name(tmp: &Path) -> PathBuf {
    let name = tmp
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    match name.rsplit_once(".tmp-") {
        Some((head, tail)) => tmp.with_file_name(format!("{head}.old-{tail}")),
        None => tmp.with_file_name(format!("{name}.old")),
    }
}

/// Atomically exchanges the entries `a` and `b` (Linux `renameat2(RENAME_EXCHANGE)`).
#[cfg(target_os = "linux")]
fn exchange(a: &Path, b: &Path) -> std::io::Result<()> {
    use std::os::unix::ffi::OsStrExt;
    let c = |p: &Path| {
        std::ffi::CString::new(p.as_os_str().as_bytes())
            .map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidInput, e))
    };
    let (a, b) = (c(a)?, c(b)?);
    // SAFETY: two valid NUL-terminated paths relative to the working directory.
    let rc = unsafe {
        libc::renameat2(
            libc::AT_FDCWD,
            a.as_ptr(),
            libc::AT_FDCWD,
            b.as_ptr(),
            libc::RENAME_EXCHANGE,
        )
    };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// No atomic exchange here: [`replace_dir_via`] renames the old directory aside first.
#[cfg(not(target_os = "linux"))]
fn exchange(_a: &Path, _b: &Path) -> std::io::Result<()> {
    Err(std::io::Error::from(std::io::ErrorKind::Unsupported))
}
