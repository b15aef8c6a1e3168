//! [`refuse_overwrite`] / [`InputGuard`]: the one check that no command writes over, into or
//! around its own inputs, made before any work.
//!
//! Two paths are the same file when they name the same device and inode (Unix; hard links and
//! symbolic links included) or, elsewhere and for paths that do not exist yet, when their
//! canonical forms are equal (the longest existing ancestor canonicalised, the rest appended
//! with `.` and `..` resolved). A directory output must neither be, contain nor (unless it is an
//! [`Output::NestedDir`]) lie inside an input.

use std::collections::BTreeMap;
use std::ops::Bound;
use std::path::{Component, Path, PathBuf};

use crate::FsError;

/// One path a command writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Output<'a> {
    /// A file the command creates or replaces: it must not be an input (file or directory).
    File(&'a Path),
    /// A directory the command creates, clears or writes into: it must not be an input, contain
    /// one or lie inside an input directory.
    Dir(&'a Path),
    /// A directory the command writes into that may lie inside an input directory (`ndt eval`'s
    /// default `PREPARED/eval`), but must not be an input or contain one.
    NestedDir(&'a Path),
}

/// The identity of a file: device and inode where the platform has them.
type FileId = (u64, u64);

#[cfg(unix)]
fn file_id(path: &Path) -> Option<FileId> {
    use std::os::unix::fs::MetadataExt;
    std::fs::metadata(path).ok().map(|m| (m.dev(), m.ino()))
}

#[cfg(not(unix))]
fn file_id(_path: &Path) -> Option<FileId> {
    None
}

/// Whether `a` and `b` name the same file or directory (same device and inode where both
/// exist on Unix, else equal [`resolve`]d paths).
pub fn same_file(a: &Path, b: &Path) -> bool {
    match (file_id(a), file_id(b)) {
        (Some(x), Some(y)) => x == y,
        _ => resolve(a) == resolve(b),
    }
}

/// `path` made absolute and canonical as far as it exists: the longest existing ancestor is
/// canonicalised (symbolic links resolved) and the remaining components are appended, `.`
/// dropped and `..` applied lexically.
pub fn resolve(path: &Path) -> PathBuf {
    let absolute = if path.is_absolute() {
        path.to_path_buf()
    } else {
        match std::env::current_dir() {
            Ok(cwd) => cwd.join(path),
            Err(_) => path.to_path_buf(),
        }
    };
    let mut rest = Vec::new();
    let mut base = absolute.as_path();
    let canonical = loop {
        if let Ok(c) = std::fs::canonicalize(base) {
            break c;
        }
        match (base.parent(), base.file_name()) {
            (Some(parent), Some(name)) => {
                rest.push(name.to_os_string());
                base = parent;
            }
            // `..` at the end, or the root itself failed: keep what we have.
            _ => break base.to_path_buf(),
        }
    };
    let mut out = canonical;
    for name in rest.iter().rev() {
        for c in Path::new(name).components() {
            match c {
                Component::CurDir => {}
                Component::ParentDir => {
                    out.pop();
                }
                other => out.push(other),
            }
        }
    }
    out
}

/// An input as given (for messages) and resolved (for comparisons).
#[derive(Debug, Clone)]
struct Input {
    /// What the command calls it (`--weights`), or `input`.
    label: String,
    given: PathBuf,
    resolved: PathBuf,
    is_dir: bool,
}

/// The inputs of a command, indexed once so that each output is checked in `O(log n)` (a
/// conversion of 100 000 files checks each output against every input).
///
/// ```
/// # fn main() -> Result<(), ndt_fs::FsError> {
/// use ndt_fs::{InputGuard, Output};
/// let dir = std::env::temp_dir().join(format!("ndt-guard-doc-{}", std::process::id()));
/// let cloud = dir.join("x.bin");
/// ndt_fs::write(&cloud, b"cloud")?;
/// let guard = InputGuard::new([cloud.as_path()]);
/// assert!(guard.check(Output::File(&dir.join("x_ndt.bin"))).is_ok());
/// let err = guard.check(Output::File(&dir.join(".").join("x.bin"))).unwrap_err();
/// assert!(err.to_string().contains("is the input file itself"));
/// assert!(guard.check(Output::Dir(&dir)).is_err(), "the directory holds the input");
/// # std::fs::remove_dir_all(&dir).ok();
/// # Ok(())
/// # }
/// ```
#[derive(Debug, Clone, Default)]
pub struct InputGuard {
    by_id: BTreeMap<FileId, usize>,
    by_path: BTreeMap<PathBuf, usize>,
    inputs: Vec<Input>,
}

impl InputGuard {
    /// The guard of these input paths (files or directories; paths that do not exist are kept
    /// too, compared by their resolved form).
    pub fn new<'a>(inputs: impl IntoIterator<Item = &'a Path>) -> Self {
        let mut guard = Self::default();
        for input in inputs {
            guard.add(input);
        }
        guard
    }

    /// Adds one more input (called "input" in messages).
    pub fn add(&mut self, input: &Path) {
        self.add_as("input", input);
    }

    /// Adds one more input under the name the command gives it (`--weights`), for messages:
    /// "OUT: is the --weights file itself (W)".
    pub fn add_as(&mut self, label: &str, input: &Path) {
        let resolved = resolve(input);
        let i = self.inputs.len();
        if let Some(id) = file_id(input) {
            self.by_id.entry(id).or_insert(i);
        }
        self.by_path.entry(resolved.clone()).or_insert(i);
        self.inputs.push(Input {
            label: label.to_string(),
            given: input.to_path_buf(),
            is_dir: input.is_dir(),
            resolved,
        });
    }

    /// The input that is the same file as `path`, if any.
    fn same_as(&self, path: &Path, resolved: &Path) -> Option<&Input> {
        file_id(path)
            .and_then(|id| self.by_id.get(&id))
            .or_else(|| self.by_path.get(resolved))
            .map(|&i| &self.inputs[i])
    }

    /// An error unless `output` is safe to write: it is no input, and a directory output holds
    /// no input and (for [`Output::Dir`]) lies in no input directory. The error names the
    /// output and the input.
    pub fn check(&self, output: Output<'_>) -> Result<(), FsError> {
        let (path, dir, nested_ok) = match output {
            Output::File(p) => (p, false, true),
            Output::Dir(p) => (p, true, false),
            Output::NestedDir(p) => (p, true, true),
        };
        let resolved = resolve(path);
        let refuse = |message: String| {
            Err(FsError::new(
                path,
                std::io::Error::new(
                    std::io::ErrorKind::InvalidInput,
                    format!("{message}; refusing to write over an input (choose another output)"),
                ),
            ))
        };
        let kind = |i: &Input| if i.is_dir { "directory" } else { "file" };
        if let Some(i) = self.same_as(path, &resolved) {
            return refuse(format!(
                "is the {} {} itself ({})",
                i.label,
                kind(i),
                i.given.display()
            ));
        }
        if !dir {
            return Ok(());
        }
        // An input inside the output directory: the first key after `resolved` starts with it
        // (paths order component by component, so a directory's descendants follow it).
        if let Some((_, &i)) = self
            .by_path
            .range::<Path, _>((Bound::Excluded(resolved.as_path()), Bound::Unbounded))
            .next()
            .filter(|(p, _)| p.starts_with(&resolved))
        {
            let i = &self.inputs[i];
            return refuse(format!(
                "contains the {} {} {}",
                i.label,
                kind(i),
                i.given.display()
            ));
        }
        if !nested_ok
            && let Some(i) = self
                .inputs
                .iter()
                .find(|i| i.is_dir && resolved.starts_with(&i.resolved))
        {
            return refuse(format!(
                "lies inside the {} directory {}",
                i.label,
                i.given.display()
            ));
        }
        Ok(())
    }

    /// [`Self::check`] of every output in order, and no output given twice (two outputs that
    /// are the same file would overwrite each other); the first refusal is returned.
    pub fn check_all<'a>(
        &self,
        outputs: impl IntoIterator<Item = Output<'a>>,
    ) -> Result<(), FsError> {
        let mut seen: BTreeMap<PathBuf, &Path> = BTreeMap::new();
        for output in outputs {
            self.check(output)?;
            let (Output::File(p) | Output::Dir(p) | Output::NestedDir(p)) = output;
            if let Some(first) = seen.insert(resolve(p), p) {
                return Err(FsError::new(
                    p,
                    std::io::Error::new(
                        std::io::ErrorKind::InvalidInput,
                        format!(
                            "is also given as another output ({}); choose two paths",
                            first.display()
                        ),
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// Refuses (before any work) outputs that would overwrite, clear or write into the command's
/// own inputs, given with the names the command calls them (`("--weights", path)`):
/// [`InputGuard::check_all`] of every output. The error names both paths.
///
/// ```
/// use ndt_fs::{Output, refuse_overwrite};
/// let weights = std::env::temp_dir().join(format!("ndt-refuse-doc-{}.st", std::process::id()));
/// std::fs::write(&weights, b"w").unwrap();
/// let err = refuse_overwrite(&[Output::File(&weights)], &[("--weights", &weights)]).unwrap_err();
/// assert!(err.to_string().contains("is the --weights file itself"));
/// # std::fs::remove_file(&weights).ok();
/// ```
pub fn refuse_overwrite(outputs: &[Output<'_>], inputs: &[(&str, &Path)]) -> Result<(), FsError> {
    let mut guard = InputGuard::default();
    for (label, path) in inputs {
        guard.add_as(label, path);
    }
    guard.check_all(outputs.iter().copied())
}

#[cfg(test)]
mod same_file_tests {
    use super::same_file;

    #[test]
    fn same_file_sees_through_spellings_and_links() -> std::io::Result<()> {
        let dir = tempfile::tempdir()?;
        let a = dir.path().join("a");
        std::fs::create_dir(&a)?;
        std::fs::create_dir(dir.path().join("b"))?;
        assert!(same_file(&a, &dir.path().join("b/../a/.")));
        assert!(!same_file(&a, &dir.path().join("b")));
        #[cfg(unix)]
        {
            std::os::unix::fs::symlink(&a, dir.path().join("link"))?;
            assert!(same_file(&a, &dir.path().join("link")));
        }
        assert!(same_file(
            &dir.path().join("missing"),
            &dir.path().join("a/../missing")
        ));
        Ok(())
    }
}
