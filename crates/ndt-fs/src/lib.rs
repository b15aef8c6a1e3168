//! `ndt-fs`: the one atomic file write of the workspace.
//!
//! Every file any `ndt` crate writes goes through here, so that no reader and no crash ever
//! sees a half-written file: the bytes go to a temporary file in the target's own directory
//! (so the rename never crosses a filesystem), named uniquely per process *and* call
//! (`.NAME.tmp-PID-N`, created exclusively), are flushed and `fsync`ed, the file is renamed over
//! the target and the directory is `fsync`ed so the rename is durable too. On any error the
//! temporary file is removed and the target is left as it was.
//!
//! - [`write`] / [`write_with`]: bytes, or a closure writing through a `BufWriter`;
//! - [`write_via_path`]: for writers that want a path of their own (plotters' backends): the
//!   temporary path keeps the target's extension, so format detection by extension still works;
//! - [`create_dir_via`]: a new directory filled in a temporary sibling, then renamed into place;
//!   [`replace_dir_via`]: the same over an existing directory (one atomic exchange on Linux);
//! - [`SyncBatch`]: many files renamed into place without a per-file `fsync`, then every file
//!   and directory synced once (batch conversions sync once, before their manifest);
//! - [`refuse_overwrite`] / [`InputGuard`]: the check every command makes before any work, that
//!   no output is one of its inputs (same device and inode, or the same canonical path) and no
//!   output directory holds or lies inside an input;
//! - [`sweep_stale_temps`]: the temporary files of writers that died (`kill -9`) are removed by
//!   the next writer into their directory (once per directory and process; Unix: only when the
//!   pid in the name is no live process).
//!
//! Temporary names stay within [`MAX_NAME_BYTES`] even for targets whose own name is at the
//! limit (a long NAME is cut and followed by a hash of it).
//!
//! ```
//! # fn main() -> Result<(), ndt_fs::FsError> {
//! let dir = std::env::temp_dir().join(format!("ndt-fs-doc-{}", std::process::id()));
//! let path = dir.join("hello.txt");
//! ndt_fs::write(&path, b"hello")?;
//! ndt_fs::write_with(&path, |w| w.write_all(b"hello again"))?;
//! assert_eq!(std::fs::read(&path).unwrap(), b"hello again");
//! # std::fs::remove_dir_all(&dir).ok();
//! # Ok(())
//! # }
//! ```

mod atomic;
mod batch;
mod error;
mod guard;
mod stale;

pub use atomic::{
    MAX_NAME_BYTES, create_dir_via, replace_dir_via, write, write_via_path, write_with,
};
pub use batch::{SYNC_THREADS, SyncBatch};
pub use error::FsError;
pub use guard::{InputGuard, Output, refuse_overwrite, resolve, same_file};
pub use stale::{sweep_stale_temps, temp_owner};
