//! Directory inputs of `ndt cells` and `ndt describe`: the files a command takes from a
//! directory (any file name, UTF-8 or not), and one stderr note of what it left out that a user
//! may have meant (subdirectories, since a directory input is not recursive, and files of
//! another kind). Hidden files (temporary files among them) and a command's own outputs are
//! left out silently, as each command documents.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

/// What a command does with one file of a directory input.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Entry {
    /// An input.
    Take,
    /// Left out silently (documented: our own outputs).
    Ignore,
    /// Left out and reported (not the kind of file the command reads).
    Other,
}

/// Names shown per kind in the note.
const SHOWN: usize = 5;

/// Whether the final component of `path` starts with `.` (works for non-UTF-8 names).
pub fn is_hidden(path: &Path) -> bool {
    path.file_name()
        .is_some_and(|n| n.as_encoded_bytes().starts_with(b"."))
}

/// Whether the final component of `path` ends with `suffix` (works for non-UTF-8 names).
pub fn name_ends_with(path: &Path, suffix: &str) -> bool {
    path.file_name()
        .is_some_and(|n| n.as_encoded_bytes().ends_with(suffix.as_bytes()))
}

/// The files of `dir` that `classify` takes, sorted by name. Subdirectories and the files it
/// calls [`Entry::Other`] are listed in one note on stderr (`what`: the kind of file the command
/// reads, "point cloud" or "cell"), so nothing is left out silently.
pub fn list_dir(
    command: &str,
    dir: &Path,
    what: &str,
    classify: impl Fn(&Path) -> Entry,
) -> Result<Vec<PathBuf>> {
    let listing_error = || format!("{}: cannot list the directory", dir.display());
    let paths: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(listing_error)?
        .map(|e| e.map(|e| e.path()))
        .collect::<std::io::Result<_>>()
        .with_context(listing_error)?;
    let (mut taken, mut subdirs, mut others) = (Vec::new(), Vec::new(), Vec::new());
    for path in paths {
        if is_hidden(&path) {
            continue;
        }
        if path.is_dir() {
            subdirs.push(path);
            continue;
        }
        if !path.is_file() {
            // A broken link, a socket, a device: nothing to read.
            others.push(path);
            continue;
        }
        match classify(&path) {
            Entry::Take => taken.push(path),
            Entry::Ignore => {}
            Entry::Other => others.push(path),
        }
    }
    taken.sort();
    subdirs.sort();
    others.sort();
    if let Some(note) = skip_note(dir, what, &subdirs, &others) {
        eprintln!("{command}: {note}");
    }
    Ok(taken)
}

/// The note on what was left out of `dir`, if anything.
fn skip_note(dir: &Path, what: &str, subdirs: &[PathBuf], others: &[PathBuf]) -> Option<String> {
    let names = |paths: &[PathBuf]| {
        let mut shown: Vec<String> = paths
            .iter()
            .take(SHOWN)
            .map(|p| {
                p.file_name()
                    .map_or_else(String::new, |n| n.to_string_lossy().into_owned())
            })
            .collect();
        if paths.len() > SHOWN {
            shown.push(format!("... ({} more)", paths.len() - SHOWN));
        }
        shown.join(", ")
    };
    let mut parts = Vec::new();
    if !subdirs.is_empty() {
        let n = subdirs.len();
        let s = if n == 1 { "y" } else { "ies" };
        parts.push(format!(
            "{n} subdirector{s} (directory inputs are not recursive: give them as inputs): {}",
            names(subdirs)
        ));
    }
    if !others.is_empty() {
        let n = others.len();
        let kind = if n == 1 {
            format!("1 file that is not a {what} file")
        } else {
            format!("{n} files that are not {what} files")
        };
        parts.push(format!("{kind}: {}", names(others)));
    }
    (!parts.is_empty()).then(|| format!("{}: skipped {}", dir.display(), parts.join("; ")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_note_names_what_was_skipped() {
        let dir = Path::new("clouds");
        assert_eq!(skip_note(dir, "point cloud", &[], &[]), None);
        let subdirs: Vec<PathBuf> = ["a", "b"].iter().map(|n| dir.join(n)).collect();
        let others: Vec<PathBuf> = (0..7).map(|i| dir.join(format!("n{i}.txt"))).collect();
        assert_eq!(
            skip_note(dir, "point cloud", &subdirs, &others[..1]).as_deref(),
            Some(
                "clouds: skipped 2 subdirectories (directory inputs are not recursive: give them \
                 as inputs): a, b; 1 file that is not a point cloud file: n0.txt"
            )
        );
        let note = skip_note(dir, "cell", &subdirs[..1], &others).unwrap_or_default();
        assert!(note.contains("1 subdirectory (directory"), "{note}");
        assert!(
            note.contains("7 files that are not cell files: n0.txt"),
            "{note}"
        );
        assert!(note.ends_with("n4.txt, ... (2 more)"), "{note}");
    }
}
