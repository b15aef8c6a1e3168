//! The `.npy` format (numpy's `np.save` / `np.load`) for 2-D float matrices: our own header
//! parser and writer, memory-mapped reads with a zero-copy `&[f32]` view when the file holds
//! little-endian `f4` in C order (the data offset of an npy file is a multiple of 16 and a map
//! starts on a page, so the view is aligned), copying otherwise (`<f8`, `>f4`, Fortran order).
//!
//! Written files: format version 1.0, `{'descr': '<f4', 'fortran_order': False, 'shape': (n, d), }`,
//! header padded with spaces to a multiple of 64 bytes and ended by `\n`, as numpy writes them.
//!
//! Sizes: the data must be exactly `rows x cols x item size` bytes (a product that overflows is an
//! error naming the file), checked before the data is viewed or copied.

use std::fs::File;
use std::path::Path;

use crate::IndexError;

/// Rows of f32 values, owned or mapped from a file. Always `rows * dim` values, C order.
#[derive(Debug)]
pub(crate) enum Storage {
    /// In memory.
    Owned(Vec<f32>),
    /// A read-only map of an npy file; `offset` is the byte offset of the data (aligned to 4).
    Mapped {
        /// The mapped file.
        map: memmap2::Mmap,
        /// Byte offset of the data.
        offset: usize,
        /// Number of f32 values.
        len: usize,
    },
}

impl Storage {
    /// The values.
    pub(crate) fn as_slice(&self) -> &[f32] {
        match self {
            Storage::Owned(v) => v,
            Storage::Mapped { map, offset, len } => {
                // Checked aligned and in bounds when the map was made (`read_f32_matrix`).
                bytemuck::cast_slice(&map[*offset..*offset + *len * 4])
            }
        }
    }

    /// Turns a mapped matrix into an owned one (copy), for appending.
    pub(crate) fn make_owned(&mut self) -> &mut Vec<f32> {
        if let Storage::Mapped { .. } = self {
            *self = Storage::Owned(self.as_slice().to_vec());
        }
        match self {
            Storage::Owned(v) => v,
            Storage::Mapped { .. } => unreachable!("converted to owned just above"),
        }
    }
}

fn format_err(path: &Path, message: impl Into<String>) -> IndexError {
    IndexError::Format {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

/// What an npy header says.
#[derive(Debug, Clone, PartialEq)]
struct Header {
    descr: String,
    fortran_order: bool,
    shape: Vec<usize>,
    data_offset: usize,
}

/// Parses the value of `key` in numpy's header dict literal.
fn header_value<'a>(dict: &'a str, key: &str) -> Option<&'a str> {
    let pat = format!("'{key}':");
    let start = dict.find(&pat)? + pat.len();
    let rest = dict[start..].trim_start();
    let end = if rest.starts_with('(') {
        rest.find(')')? + 1
    } else if let Some(q) = rest.strip_prefix('\'') {
        q.find('\'')? + 2
    } else {
        rest.find([',', '}'])?
    };
    Some(rest[..end].trim())
}

fn parse_header(bytes: &[u8], path: &Path) -> Result<Header, IndexError> {
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err(format_err(path, "not an npy file (no \\x93NUMPY magic)"));
    }
    let major = bytes[6];
    let (len, start) = match major {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 => {
            if bytes.len() < 12 {
                return Err(format_err(path, "truncated npy header"));
            }
            (
                u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
                12,
            )
        }
        v => {
            return Err(format_err(
                path,
                format!("unsupported npy format version {v}"),
            ));
        }
    };
    let end = start + len;
    let text = bytes
        .get(start..end)
        .ok_or_else(|| format_err(path, "truncated npy header"))?;
    let text = std::str::from_utf8(text).map_err(|_| format_err(path, "npy header is not text"))?;
    let get = |key| {
        header_value(text, key)
            .ok_or_else(|| format_err(path, format!("npy header without '{key}'")))
    };
    let descr = get("descr")?.trim_matches('\'').to_string();
    let fortran_order = match get("fortran_order")? {
        "False" => false,
        "True" => true,
        other => return Err(format_err(path, format!("bad fortran_order {other:?}"))),
    };
    let shape_text = get("shape")?;
    let shape = shape_text
        .trim_matches(|c| c == '(' || c == ')')
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse::<usize>())
        .collect::<Result<Vec<_>, _>>()
        .map_err(|_| format_err(path, format!("bad shape {shape_text}")))?;
    Ok(Header {
        descr,
        fortran_order,
        shape,
        data_offset: end,
    })
}

/// A 2-D f32 matrix read from an npy file.
#[derive(Debug)]
pub(crate) struct Matrix {
    pub(crate) rows: usize,
    pub(crate) cols: usize,
    pub(crate) data: Storage,
}

/// Reads a 2-D npy matrix of `<f4` (mapped, zero-copy), `>f4`, `<f8` or `>f8` (converted).
/// A 1-D array of length 0 is read as a 0 x 0 matrix.
pub(crate) fn read_f32_matrix(path: &Path) -> Result<Matrix, IndexError> {
    let io = |source| IndexError::Io {
        path: path.to_path_buf(),
        source,
    };
    let file = File::open(path).map_err(io)?;
    // SAFETY: the map is read-only; like every memory-mapped reader we rely on the file not being
    // truncated by another process while mapped (documented on `Descriptors::read_npy`).
    let map = unsafe { memmap2::Mmap::map(&file) }.map_err(io)?;
    let h = parse_header(&map, path)?;
    let (rows, cols) = match h.shape[..] {
        [r, c] => (r, c),
        [0] => (0, 0),
        _ => {
            return Err(format_err(
                path,
                format!(
                    "expected a 2-D matrix [rows, dim], found shape {:?}",
                    h.shape
                ),
            ));
        }
    };
    let width = match h.descr.as_str() {
        "<f4" | ">f4" => 4,
        "<f8" | ">f8" => 8,
        d => {
            return Err(format_err(
                path,
                format!("unsupported dtype {d:?} (expected f4 or f8)"),
            ));
        }
    };
    let (n, need) = rows
        .checked_mul(cols)
        .and_then(|n| Some((n, n.checked_mul(width)?)))
        .ok_or_else(|| format_err(path, format!("shape ({rows}, {cols}) too large")))?;
    let have = map.len() - h.data_offset.min(map.len());
    if have != need {
        return Err(format_err(
            path,
            format!("shape ({rows}, {cols}) needs {need} data bytes, the file has {have}"),
        ));
    }
    let raw = &map[h.data_offset..];
    let aligned = (raw.as_ptr() as usize).is_multiple_of(4);
    let data = if h.descr == "<f4" && !h.fortran_order && aligned && cfg!(target_endian = "little")
    {
        Storage::Mapped {
            offset: h.data_offset,
            len: n,
            map,
        }
    } else {
        let mut v: Vec<f32> = match h.descr.as_str() {
            "<f4" => raw
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect(),
            ">f4" => raw
                .chunks_exact(4)
                .map(|b| f32::from_be_bytes([b[0], b[1], b[2], b[3]]))
                .collect(),
            d => raw
                .chunks_exact(8)
                .map(|b| {
                    let a: [u8; 8] = [b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]];
                    (if d == "<f8" {
                        f64::from_le_bytes(a)
                    } else {
                        f64::from_be_bytes(a)
                    }) as f32
                })
                .collect(),
        };
        if h.fortran_order {
            let mut c = vec![0f32; n];
            for r in 0..rows {
                for k in 0..cols {
                    c[r * cols + k] = v[k * rows + r];
                }
            }
            v = c;
        }
        Storage::Owned(v)
    };
    Ok(Matrix { rows, cols, data })
}

/// The bytes of an npy v1.0 file holding `data` as a `<f4` [rows, cols] C-order matrix.
pub(crate) fn f32_matrix_bytes(data: &[f32], rows: usize, cols: usize) -> Vec<u8> {
    matrix_bytes("<f4", data, rows, cols, |x, out| {
        out.extend_from_slice(&x.to_le_bytes())
    })
}

/// The bytes of an npy v1.0 file holding `data` as a `<i8` [rows, cols] C-order matrix.
pub(crate) fn i64_matrix_bytes(data: &[i64], rows: usize, cols: usize) -> Vec<u8> {
    matrix_bytes("<i8", data, rows, cols, |x, out| {
        out.extend_from_slice(&x.to_le_bytes())
    })
}

/// The bytes of an npy v1.0 file holding `data` as a `<f8` [rows, cols] C-order matrix.
pub(crate) fn f64_matrix_bytes(data: &[f64], rows: usize, cols: usize) -> Vec<u8> {
    matrix_bytes("<f8", data, rows, cols, |x, out| {
        out.extend_from_slice(&x.to_le_bytes())
    })
}

/// The npy v1.0 header of a [rows, cols] C-order matrix of `descr` values, as numpy writes it:
/// the dict padded with spaces to a multiple of 64 bytes and ended by `\n`; the data follows.
pub(crate) fn header_bytes(descr: &str, rows: usize, cols: usize) -> Vec<u8> {
    let dict =
        format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': ({rows}, {cols}), }}");
    // magic(6) + version(2) + len(2) + dict + padding + '\n' = multiple of 64.
    let unpadded = 10 + dict.len() + 1;
    let pad = unpadded.next_multiple_of(64) - unpadded;
    let header_len = dict.len() + pad + 1;
    let mut out = Vec::with_capacity(10 + header_len);
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(header_len as u16).to_le_bytes());
    out.extend_from_slice(dict.as_bytes());
    out.extend(std::iter::repeat_n(b' ', pad));
    out.push(b'\n');
    out
}

/// An npy v1.0 file of a [rows, cols] C-order matrix of `descr` values ([`header_bytes`], then
/// each value as `put` writes it).
fn matrix_bytes<T: Copy>(
    descr: &str,
    data: &[T],
    rows: usize,
    cols: usize,
    mut put: impl FnMut(T, &mut Vec<u8>),
) -> Vec<u8> {
    let mut out = header_bytes(descr, rows, cols);
    out.reserve(std::mem::size_of_val(data));
    for &x in data {
        put(x, &mut out);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_of_numpy_files_parses() -> Result<(), IndexError> {
        let bytes = f32_matrix_bytes(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0], 2, 3);
        assert_eq!(parse_header(&bytes, Path::new("m.npy"))?.data_offset, 128);
        let h = parse_header(&bytes, Path::new("m.npy"))?;
        assert_eq!(
            (h.descr.as_str(), h.fortran_order, h.shape),
            ("<f4", false, vec![2, 3])
        );
        Ok(())
    }

    #[test]
    fn header_values() {
        let d = "{'descr': '<f8', 'fortran_order': True, 'shape': (5,), }";
        assert_eq!(header_value(d, "descr"), Some("'<f8'"));
        assert_eq!(header_value(d, "fortran_order"), Some("True"));
        assert_eq!(header_value(d, "shape"), Some("(5,)"));
    }
}
