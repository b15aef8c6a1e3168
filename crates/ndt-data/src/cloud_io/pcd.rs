//! PCL `.pcd` files (v0.7 header; `DATA ascii` and `DATA binary`).
//!
//! The header lists `FIELDS`, `SIZE`, `TYPE`, `COUNT` (optional, default 1), `WIDTH`, `HEIGHT`,
//! `VIEWPOINT` and `POINTS`, then `DATA`. The fields `x`, `y`, `z` must be floating point (`TYPE F`,
//! `SIZE 4` or `8`, `COUNT 1`); any other field of any type and count is skipped. Binary data is
//! little-endian, one record of all fields per point. `DATA binary_compressed` is PCL's layout:
//! `u32` compressed size, `u32` uncompressed size, then LZF data that decompresses to the fields
//! one after another (all x, then all y, ...; see [`super::lzf`]).
//! A point with a NaN coordinate is PCL's marker of an invalid point in an organised cloud
//! (`HEIGHT > 1`; PCL's in-memory `is_dense = false`, which the file does not store): by default
//! ([`super::NonFinite::Auto`]) such points are dropped from an organised cloud and counted, and
//! are an error naming the point in any other cloud (see [`super::CloudHygiene`]).
//!
//! Sizes: the point count (`POINTS`, else `WIDTH x HEIGHT`) must match the data exactly. Binary
//! data shorter than the count needs is a truncation and data that holds more points is an error
//! naming both counts (a few bytes short of one more record are tolerated); ASCII data must have
//! exactly that many non-blank rows. A `binary_compressed` header's sizes are checked against the
//! count and the file before anything is allocated (LZF gives at most 88 bytes per input byte).
//! Limits: the file is read whole; the cloud takes 24 bytes per point.

use std::fmt::Write as _;
use std::path::Path;

use nalgebra::Point3;
use ndt_core::Cloud;

use super::lzf;
use super::{Encoding, RawPoints, finish, format_err, le_f32, le_f64, read_nonempty, truncated};
use crate::DataError;
use crate::atomic::write_atomic;

/// One field of the header.
#[derive(Debug)]
struct Field {
    name: String,
    size: usize,
    kind: char,
    count: usize,
}

/// What the header says.
#[derive(Debug)]
struct Header {
    fields: Vec<Field>,
    n_points: usize,
    /// `HEIGHT > 1`: an organised (image-like) cloud, where PCL marks invalid points with NaN.
    organised: bool,
    data: String,
    /// Byte offset of the payload (just after the `DATA` line).
    data_offset: usize,
}

/// Where x, y, z live: for each, (byte offset in a binary record, value index in an ASCII row,
/// size in bytes).
#[derive(Debug, Clone, Copy)]
struct Slot {
    byte: usize,
    value: usize,
    size: usize,
}

fn parse_header(path: &Path, bytes: &[u8]) -> Result<Header, DataError> {
    let mut names: Option<Vec<String>> = None;
    let mut sizes: Option<Vec<usize>> = None;
    let mut kinds: Option<Vec<char>> = None;
    let mut counts: Option<Vec<usize>> = None;
    let (mut width, mut height, mut points) = (None, None, None);
    let mut offset = 0;
    let mut line_no = 0;
    while offset < bytes.len() {
        let end = bytes[offset..]
            .iter()
            .position(|&b| b == b'\n')
            .map_or(bytes.len(), |e| offset + e);
        line_no += 1;
        let line = std::str::from_utf8(&bytes[offset..end])
            .map_err(|_| format_err(path, format!("line {line_no}: header is not UTF-8 text")))?
            .trim();
        offset = (end + 1).min(bytes.len());
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut words = line.split_ascii_whitespace();
        let key = words.next().unwrap_or_default().to_ascii_uppercase();
        let rest: Vec<&str> = words.collect();
        let bad = |what: &str| format_err(path, format!("line {line_no}: bad {what}: {line:?}"));
        let parse_usizes = |what: &str| -> Result<Vec<usize>, DataError> {
            rest.iter()
                .map(|w| w.parse::<usize>().map_err(|_| bad(what)))
                .collect()
        };
        let one = |what: &str| -> Result<usize, DataError> {
            match parse_usizes(what)?.as_slice() {
                [v] => Ok(*v),
                _ => Err(bad(what)),
            }
        };
        match key.as_str() {
            "VERSION" | "VIEWPOINT" => {}
            "FIELDS" => names = Some(rest.iter().map(|s| s.to_string()).collect()),
            "SIZE" => sizes = Some(parse_usizes("SIZE")?),
            "TYPE" => {
                let k: Option<Vec<char>> = rest
                    .iter()
                    .map(|w| match w.to_ascii_uppercase().as_str() {
                        "F" => Some('F'),
                        "I" => Some('I'),
                        "U" => Some('U'),
                        _ => None,
                    })
                    .collect();
                kinds = Some(k.ok_or_else(|| bad("TYPE"))?);
            }
            "COUNT" => counts = Some(parse_usizes("COUNT")?),
            "WIDTH" => width = Some(one("WIDTH")?),
            "HEIGHT" => height = Some(one("HEIGHT")?),
            "POINTS" => points = Some(one("POINTS")?),
            "DATA" => {
                let data = rest
                    .first()
                    .map(|s| s.to_ascii_lowercase())
                    .ok_or_else(|| bad("DATA"))?;
                let names = names.ok_or_else(|| format_err(path, "header has no FIELDS line"))?;
                let sizes = sizes.ok_or_else(|| format_err(path, "header has no SIZE line"))?;
                let kinds = kinds.ok_or_else(|| format_err(path, "header has no TYPE line"))?;
                let counts = counts.unwrap_or_else(|| vec![1; names.len()]);
                if sizes.len() != names.len()
                    || kinds.len() != names.len()
                    || counts.len() != names.len()
                {
                    return Err(format_err(
                        path,
                        format!(
                            "FIELDS ({}), SIZE ({}), TYPE ({}) and COUNT ({}) differ in length",
                            names.len(),
                            sizes.len(),
                            kinds.len(),
                            counts.len()
                        ),
                    ));
                }
                let n_points = match (points, width, height) {
                    (Some(p), _, _) => p,
                    (None, Some(w), Some(h)) => w
                        .checked_mul(h)
                        .ok_or_else(|| format_err(path, "WIDTH * HEIGHT overflows"))?,
                    _ => {
                        return Err(format_err(
                            path,
                            "header has neither POINTS nor WIDTH and HEIGHT",
                        ));
                    }
                };
                let fields = names
                    .into_iter()
                    .zip(sizes)
                    .zip(kinds)
                    .zip(counts)
                    .map(|(((name, size), kind), count)| Field {
                        name,
                        size,
                        kind,
                        count,
                    })
                    .collect();
                return Ok(Header {
                    fields,
                    n_points,
                    organised: height.is_some_and(|h| h > 1),
                    data,
                    data_offset: offset,
                });
            }
            other => {
                return Err(format_err(
                    path,
                    format!("line {line_no}: unknown header key {other:?}"),
                ));
            }
        }
    }
    Err(truncated(path, "header ends without a DATA line"))
}

/// Finds x, y, z and checks they are floats of size 4 or 8.
fn xyz_slots(path: &Path, fields: &[Field]) -> Result<[Slot; 3], DataError> {
    let mut slots = [None; 3];
    let (mut byte, mut value) = (0usize, 0usize);
    for f in fields {
        if !matches!(f.size, 1 | 2 | 4 | 8) {
            return Err(format_err(
                path,
                format!("field {:?} has SIZE {} (1, 2, 4 or 8)", f.name, f.size),
            ));
        }
        if let Some(axis) = ["x", "y", "z"].iter().position(|a| *a == f.name) {
            if f.kind != 'F' || !matches!(f.size, 4 | 8) || f.count != 1 {
                return Err(format_err(
                    path,
                    format!(
                        "field {:?} is TYPE {} SIZE {} COUNT {}; x, y, z must be F 4 or F 8, COUNT 1",
                        f.name, f.kind, f.size, f.count
                    ),
                ));
            }
            slots[axis] = Some(Slot {
                byte,
                value,
                size: f.size,
            });
        }
        byte = byte
            .checked_add(
                f.size
                    .checked_mul(f.count)
                    .ok_or_else(|| format_err(path, "record size overflows"))?,
            )
            .ok_or_else(|| format_err(path, "record size overflows"))?;
        value += f.count;
    }
    match slots {
        [Some(x), Some(y), Some(z)] => Ok([x, y, z]),
        _ => Err(format_err(path, "FIELDS has no x, y and z")),
    }
}

/// Reads a `.pcd` file (ASCII or binary).
///
/// Reads with the default [`CloudHygiene`](super::CloudHygiene): a point with a NaN or
/// infinite coordinate is an error naming it (dropped from an organised PCD only); see
/// [`read_cloud_with`](super::read_cloud_with) for other choices.
pub fn read_pcd(path: &Path) -> Result<Cloud, DataError> {
    super::read_cloud_as(path, super::CloudFormat::Pcd)
}

/// The points of [`read_pcd`], before hygiene.
pub(super) fn load_pcd(path: &Path) -> Result<RawPoints, DataError> {
    let bytes = read_nonempty(path)?;
    let header = parse_header(path, &bytes)?;
    let slots = xyz_slots(path, &header.fields)?;
    let payload = &bytes[header.data_offset..];
    let n = header.n_points;
    let points = match header.data.as_str() {
        "ascii" => read_ascii(
            path,
            payload,
            n,
            &slots,
            header.fields.iter().map(|f| f.count).sum(),
        )?,
        "binary" => {
            let record: usize = header.fields.iter().map(|f| f.size * f.count).sum();
            let need = n
                .checked_mul(record)
                .ok_or_else(|| format_err(path, "POINTS too large"))?;
            if payload.len() < need {
                return Err(truncated(
                    path,
                    format!(
                        "{n} points of {record} bytes need {need} bytes of data, found {}",
                        payload.len()
                    ),
                ));
            }
            let holds = payload.len() / record.max(1);
            if holds > n {
                return Err(format_err(
                    path,
                    format!(
                        "the header declares {n} points, but the data holds {holds} points \
                         ({} bytes of {record}-byte records); fix POINTS (and WIDTH x HEIGHT)",
                        payload.len()
                    ),
                ));
            }
            payload[..need]
                .chunks_exact(record.max(1))
                .map(|r| {
                    let get = |s: Slot| {
                        if s.size == 8 {
                            le_f64(r, s.byte)
                        } else {
                            f64::from(le_f32(r, s.byte))
                        }
                    };
                    Point3::new(get(slots[0]), get(slots[1]), get(slots[2]))
                })
                .collect()
        }
        "binary_compressed" => read_compressed(path, payload, n, &header.fields, &slots)?,
        other => return Err(format_err(path, format!("unknown DATA kind {other:?}"))),
    };
    Ok(finish(path, points)?.organised(header.organised))
}

fn read_ascii(
    path: &Path,
    payload: &[u8],
    n: usize,
    slots: &[Slot; 3],
    values_per_row: usize,
) -> Result<Vec<Point3<f64>>, DataError> {
    let text =
        std::str::from_utf8(payload).map_err(|_| format_err(path, "ASCII data is not UTF-8"))?;
    let mut points = Vec::with_capacity(n.min(text.len() / 6 + 1));
    let mut rows = text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .peekable();
    let parse_row = |row: &str| -> Result<Point3<f64>, String> {
        let values: Vec<&str> = row.split_ascii_whitespace().collect();
        if values.len() != values_per_row {
            return Err(format!(
                "{} values, the fields need {values_per_row}",
                values.len()
            ));
        }
        let get = |s: Slot| {
            values[s.value]
                .parse::<f64>()
                .map_err(|_| format!("{:?} is not a number", values[s.value]))
        };
        Ok(Point3::new(get(slots[0])?, get(slots[1])?, get(slots[2])?))
    };
    for i in 0..n {
        let row = rows
            .next()
            .ok_or_else(|| truncated(path, format!("header says {n} points, data has {i} rows")))?;
        match parse_row(row) {
            Ok(p) => points.push(p),
            // A bad last row without its newline is a file cut short.
            Err(msg) if rows.peek().is_none() && !payload.ends_with(b"\n") => {
                return Err(truncated(
                    path,
                    format!("data row {}: {msg} (last line incomplete)", i + 1),
                ));
            }
            Err(msg) => return Err(format_err(path, format!("data row {}: {msg}", i + 1))),
        }
    }
    let extra = rows.count();
    if extra > 0 {
        return Err(format_err(
            path,
            format!(
                "the header declares {n} points, but the data holds {} rows; fix POINTS (and \
                 WIDTH x HEIGHT)",
                n + extra
            ),
        ));
    }
    Ok(points)
}

/// `DATA binary_compressed`: sizes, LZF, then fields stored one after another.
fn read_compressed(
    path: &Path,
    payload: &[u8],
    n: usize,
    fields: &[Field],
    slots: &[Slot; 3],
) -> Result<Vec<Point3<f64>>, DataError> {
    if payload.len() < 8 {
        return Err(truncated(
            path,
            "binary_compressed data ends inside its two size words",
        ));
    }
    let word =
        |o: usize| u32::from_le_bytes([payload[o], payload[o + 1], payload[o + 2], payload[o + 3]]);
    let (packed, unpacked) = (word(0) as usize, word(4) as usize);
    let record: usize = fields.iter().map(|f| f.size * f.count).sum();
    let need = n
        .checked_mul(record)
        .ok_or_else(|| format_err(path, "POINTS too large"))?;
    if unpacked != need {
        return Err(format_err(
            path,
            format!(
                "binary_compressed declares {unpacked} bytes, {n} points of {record} bytes need {need}"
            ),
        ));
    }
    let data = payload.get(8..8 + packed).ok_or_else(|| {
        truncated(
            path,
            format!(
                "{packed} compressed bytes declared, {} present",
                payload.len() - 8
            ),
        )
    })?;
    let soa = lzf::decompress(data, unpacked).map_err(|e| format_err(path, e))?;
    // In the field-after-field layout a field starts at n times the record bytes before it.
    let column = |s: Slot| n * s.byte;
    Ok((0..n)
        .map(|i| {
            let get = |s: Slot| {
                let at = column(s) + i * s.size;
                if s.size == 8 {
                    le_f64(&soa, at)
                } else {
                    f64::from(le_f32(&soa, at))
                }
            };
            Point3::new(get(slots[0]), get(slots[1]), get(slots[2]))
        })
        .collect())
}

/// Writes a `.pcd` with fields `x y z` as F8 in PCL's `DATA binary_compressed` (LZF), atomically.
pub fn write_pcd_compressed(path: &Path, cloud: &Cloud) -> Result<(), DataError> {
    let n = cloud.len();
    let mut soa = Vec::with_capacity(n * 24);
    for axis in 0..3 {
        for p in cloud.points() {
            soa.extend_from_slice(&p[axis].to_le_bytes());
        }
    }
    let packed = lzf::compress(&soa);
    let size = |v: usize| {
        u32::try_from(v)
            .map_err(|_| format_err(path, "cloud too large for binary_compressed (4 GiB)"))
    };
    let mut out = pcd_header(n, "binary_compressed").into_bytes();
    out.extend_from_slice(&size(packed.len())?.to_le_bytes());
    out.extend_from_slice(&size(soa.len())?.to_le_bytes());
    out.extend_from_slice(&packed);
    write_atomic(path, &out)
}

/// The header of the files we write: `x y z` F8.
fn pcd_header(n: usize, data: &str) -> String {
    format!(
        "# .PCD v0.7 - Point Cloud Data file format (written by ndt-data)\nVERSION 0.7\n\
         FIELDS x y z\nSIZE 8 8 8\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {n}\nHEIGHT 1\n\
         VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n"
    )
}

/// Writes a `.pcd` with fields `x y z` as F8 (`DATA ascii` or `DATA binary`), atomically.
pub fn write_pcd(path: &Path, cloud: &Cloud, encoding: Encoding) -> Result<(), DataError> {
    let n = cloud.len();
    let data = match encoding {
        Encoding::Ascii => "ascii",
        Encoding::Binary => "binary",
    };
    let mut out = pcd_header(n, data).into_bytes();
    match encoding {
        Encoding::Ascii => {
            let mut text = String::with_capacity(n * 60);
            for p in cloud.points() {
                // `{}` on f64 prints the shortest decimal that parses back to the same value.
                let _ = writeln!(text, "{} {} {}", p.x, p.y, p.z);
            }
            out.extend_from_slice(text.as_bytes());
        }
        Encoding::Binary => {
            out.reserve(n * 24);
            for p in cloud.points() {
                for v in [p.x, p.y, p.z] {
                    out.extend_from_slice(&v.to_le_bytes());
                }
            }
        }
    }
    write_atomic(path, &out)
}
