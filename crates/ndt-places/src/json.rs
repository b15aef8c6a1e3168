//! The versioned JSON envelope of the own set files: `{"format": NAME, "version": 1, "data": ..}`,
//! written atomically; reading checks the name and the version.

use std::path::Path;

use crate::PlacesError;

/// Version of the own set files (the training set of `ndt-data`, [`crate::EvalSets`]).
pub const SETS_FORMAT_VERSION: u32 = 1;

#[derive(serde::Serialize, serde::Deserialize)]
struct Versioned<T> {
    format: String,
    version: u32,
    data: T,
}

/// Writes `data` as the versioned file `format` (compact JSON), atomically.
pub fn write_versioned<T: serde::Serialize>(
    path: &Path,
    format: &str,
    data: &T,
) -> Result<(), PlacesError> {
    let doc = Versioned {
        format: format.to_string(),
        version: SETS_FORMAT_VERSION,
        data,
    };
    Ok(ndt_fs::write_with(path, |w| {
        serde_json::to_writer(&mut *w, &doc).map_err(std::io::Error::other)
    })?)
}

/// Reads a file of [`write_versioned`], checking that it holds `format` at
/// [`SETS_FORMAT_VERSION`]; errors name the file.
pub fn read_versioned<T: serde::de::DeserializeOwned>(
    path: &Path,
    format: &str,
) -> Result<T, PlacesError> {
    let fmt_err = |message: String| PlacesError::Format {
        path: path.to_path_buf(),
        message,
    };
    let file = std::fs::File::open(path).map_err(|source| PlacesError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let doc: Versioned<T> = serde_json::from_reader(std::io::BufReader::new(file))
        .map_err(|e| fmt_err(format!("not a {format} file: {e}")))?;
    if doc.format != format {
        return Err(fmt_err(format!(
            "holds {:?}, expected {format:?}",
            doc.format
        )));
    }
    if doc.version != SETS_FORMAT_VERSION {
        return Err(fmt_err(format!(
            "format version {} is not supported (this build reads {SETS_FORMAT_VERSION})",
            doc.version
        )));
    }
    Ok(doc.data)
}
