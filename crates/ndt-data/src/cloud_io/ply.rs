//! Stanford `.ply` clouds: the `vertex` element's `x y z`.
//!
//! Reading uses `ply-rs-bw` (no unsafe code, capped pre-allocation, line numbers in its errors) and
//! accepts `ascii`, `binary_little_endian` and `binary_big_endian`; `x y z` may be any scalar type
//! (float and double in practice), other properties and elements are skipped. Writing is our own
//! (a fixed header and `double x y z`), which also makes the round-trip tests a check of two
//! independent implementations.
//!
//! Sizes: before any element is read, every element count of the header is checked against the
//! data (in binary at least the bytes of an element's scalars and list lengths per element, in
//! ASCII a line per element); a header that declares more is refused. Limits: the file is read
//! whole; the cloud takes 24 bytes per vertex.

use std::fmt::Write as _;
use std::path::Path;

use nalgebra::Point3;
use ndt_core::Cloud;
use ply_rs_bw::parser::{Parser, Reader};
use ply_rs_bw::ply::{Property, PropertyAccess, PropertyAccessResult, PropertyType, ScalarType};

use super::{Encoding, RawPoints, finish, format_err, read_nonempty, truncated};
use crate::DataError;
use crate::atomic::write_atomic_with;

/// One vertex as the parser fills it: only x, y, z are kept.
struct Vertex([f64; 3]);

impl PropertyAccess for Vertex {
    fn new() -> Self {
        Vertex([f64::NAN; 3])
    }

    fn set_property(&mut self, name: &str, property: Property) -> PropertyAccessResult {
        let axis = match name {
            "x" => 0,
            "y" => 1,
            "z" => 2,
            _ => return PropertyAccessResult::Ignored,
        };
        self.0[axis] = match property {
            Property::Float(v) => f64::from(v),
            Property::Double(v) => v,
            Property::Char(v) => f64::from(v),
            Property::UChar(v) => f64::from(v),
            Property::Short(v) => f64::from(v),
            Property::UShort(v) => f64::from(v),
            Property::Int(v) => f64::from(v),
            Property::UInt(v) => f64::from(v),
            _ => return PropertyAccessResult::UnsupportedType,
        };
        PropertyAccessResult::Set
    }
}

/// Reads the `vertex` element of a `.ply` file.
///
/// Reads with the default [`CloudHygiene`](super::CloudHygiene): a point with a NaN or
/// infinite coordinate is an error naming it (dropped from an organised PCD only); see
/// [`read_cloud_with`](super::read_cloud_with) for other choices.
pub fn read_ply(path: &Path) -> Result<Cloud, DataError> {
    super::read_cloud_as(path, super::CloudFormat::Ply)
}

/// The points of [`read_ply`], before hygiene.
pub(super) fn load_ply(path: &Path) -> Result<RawPoints, DataError> {
    let bytes = read_nonempty(path)?;
    let parser = Parser::<Vertex>::new();
    let mut reader = Reader::new(&bytes[..]);
    // A text file whose last line is cut mid-row fails as a malformed row: with no final newline
    // that is a truncation.
    let cut_text = !bytes.ends_with(b"\n");
    let header_ascii = std::cell::Cell::new(false);
    let parse_err = |e: ply_rs_bw::parser::ParseError| {
        let ascii_cut = cut_text && header_ascii.get();
        if e.kind() == std::io::ErrorKind::UnexpectedEof || ascii_cut {
            truncated(path, e.to_string())
        } else {
            format_err(path, format!("PLY: {e}"))
        }
    };
    let header = parser.read_header(&mut reader).map_err(parse_err)?;
    header_ascii.set(header.encoding == ply_rs_bw::ply::Encoding::Ascii);
    let vertex = header
        .elements
        .get("vertex")
        .ok_or_else(|| format_err(path, "PLY has no `vertex` element"))?;
    for axis in ["x", "y", "z"] {
        match vertex.properties.get(axis).map(|p| &p.data_type) {
            Some(PropertyType::Scalar(_)) => {}
            Some(PropertyType::List(..)) => {
                return Err(format_err(
                    path,
                    format!("PLY vertex property {axis} is a list"),
                ));
            }
            None => {
                return Err(format_err(
                    path,
                    format!("PLY vertex has no property {axis}"),
                ));
            }
        }
    }
    check_counts(path, &bytes, &header)?;
    // Elements are stored in header order: read (and drop) the ones before `vertex`.
    for (name, element) in &header.elements {
        let elems = parser
            .read_payload_for_element(&mut reader, element, &header)
            .map_err(parse_err)?;
        if name == "vertex" {
            let points = elems
                .into_iter()
                .map(|v| Point3::new(v.0[0], v.0[1], v.0[2]))
                .collect();
            return finish(path, points);
        }
    }
    Err(format_err(path, "PLY has no `vertex` element"))
}

/// Bytes of one scalar of `t`.
fn scalar_bytes(t: &ScalarType) -> usize {
    match t {
        ScalarType::Char | ScalarType::UChar => 1,
        ScalarType::Short | ScalarType::UShort => 2,
        ScalarType::Int | ScalarType::UInt | ScalarType::Float => 4,
        ScalarType::Double => 8,
    }
}

/// Refuses a header whose element counts the payload cannot hold, before anything is read: in
/// binary, every element takes at least the bytes of its scalars and list lengths; in ASCII, a
/// line; an element without properties may not declare more elements than the file has bytes.
fn check_counts(
    path: &Path,
    bytes: &[u8],
    header: &ply_rs_bw::ply::Header,
) -> Result<(), DataError> {
    let Some(at) = bytes.windows(10).position(|w| w == b"end_header") else {
        return Ok(()); // the parser accepted the header, so this does not happen
    };
    let payload = bytes[at..]
        .iter()
        .position(|&b| b == b'\n')
        .map_or(0, |nl| bytes.len() - at - nl - 1);
    let ascii = header.encoding == ply_rs_bw::ply::Encoding::Ascii;
    let lines = bytes[bytes.len() - payload..]
        .iter()
        .filter(|&&b| b == b'\n')
        .count()
        + 1;
    let (mut need, mut need_lines) = (0usize, 0usize);
    for (name, element) in &header.elements {
        let min_bytes: usize = element
            .properties
            .values()
            .map(|p| match &p.data_type {
                PropertyType::Scalar(t) => scalar_bytes(t),
                PropertyType::List(index, _) => scalar_bytes(index),
            })
            .sum();
        let too_many = |holds: String| {
            truncated(
                path,
                format!(
                    "PLY element {name:?} declares {} elements, more than the {payload} bytes of \
                     data can hold ({holds})",
                    element.count
                ),
            )
        };
        if ascii {
            need_lines = need_lines.saturating_add(element.count);
            if need_lines > lines {
                return Err(too_many(format!("{lines} lines")));
            }
        } else {
            need = need.saturating_add(element.count.saturating_mul(min_bytes.max(1)));
            if need > payload {
                return Err(too_many(format!(
                    "at least {} bytes per element",
                    min_bytes.max(1)
                )));
            }
        }
    }
    Ok(())
}

/// Writes a `.ply` with one `vertex` element of `double x y z` (`ascii` or
/// `binary_little_endian`), atomically.
pub fn write_ply(path: &Path, cloud: &Cloud, encoding: Encoding) -> Result<(), DataError> {
    let format = match encoding {
        Encoding::Ascii => "ascii",
        Encoding::Binary => "binary_little_endian",
    };
    let mut out = format!(
        "ply\nformat {format} 1.0\ncomment written by ndt-data\nelement vertex {}\n\
         property double x\nproperty double y\nproperty double z\nend_header\n",
        cloud.len()
    )
    .into_bytes();
    match encoding {
        Encoding::Ascii => {
            let mut text = String::with_capacity(cloud.len() * 60);
            for p in cloud.points() {
                let _ = writeln!(text, "{} {} {}", p.x, p.y, p.z);
            }
            out.extend_from_slice(text.as_bytes());
        }
        Encoding::Binary => {
            out.reserve(cloud.len() * 24);
            for p in cloud.points() {
                for v in [p.x, p.y, p.z] {
                    out.extend_from_slice(&v.to_le_bytes());
                }
            }
        }
    }
    write_atomic_with(path, |w| w.write_all(&out))
}
