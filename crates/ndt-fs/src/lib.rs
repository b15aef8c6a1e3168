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
//! - [`SyncBatch`]: many files renamed into place without a per-file `fsync`, then every file
//!   and directory synced once (batch conversions sync once, before their manifest).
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

pub use atomic::{create_dir_via, write, write_via_path, write_with};
pub use batch::{SYNC_THREADS, SyncBatch};
pub use error::FsError;
