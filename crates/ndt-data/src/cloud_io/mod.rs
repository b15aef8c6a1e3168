//! Point cloud files: readers returning a validated [`ndt_core::Cloud`] and writers for every
//! format read.
//!
//! Formats ([`CloudFormat`]):
//!
//! | format | extension | layout |
//! |---|---|---|
//! | [`CloudFormat::PointNetVladBin`] | `.bin` | raw little-endian float64 `x y z`, no header (`[N, 3]`) |
//! | [`CloudFormat::KittiBin`] | `.bin` (explicit only) | raw little-endian float32 `x y z intensity` (`[N, 4]`) |
//! | [`CloudFormat::Pcd`] | `.pcd` | PCL PCD v0.7, `DATA ascii`, `binary` or `binary_compressed` (LZF); `x y z` F4 or F8 among other fields |
//! | [`CloudFormat::Ply`] | `.ply` | PLY `ascii` or `binary_little_endian`/`big_endian`, element `vertex` with `x y z` |
//! | [`CloudFormat::Las`] | `.las` | ASPRS LAS 1.0 to 1.4 (not LAZ), via the `las` crate |
//! | [`CloudFormat::Npy`] | `.npy` | numpy `[N, 3]` or `[N, >=3]` f32/f64 (C or Fortran order), via `npyz` |
//!
//! **The `.bin` rule.** A `.bin` file is ambiguous (the 98,304 bytes of a PointNetVLAD submap divide
//! by both 24 and 16), so [`read_cloud`] never guesses: `.bin` means PointNetVLAD float64 `x y z`,
//! and KITTI/velodyne float32 `x y z i` must be asked for with
//! [`read_cloud_as`]`(path, CloudFormat::KittiBin)` (`--input-format kitti-bin` on the command
//! line). A `.bin` whose size is not a multiple of 24 is reported as truncated, with a hint when
//! its size would fit the KITTI layout.
//!
//! **Errors.** Every reader rejects an empty file, a file with no point and a truncated file (fewer
//! bytes, rows or lines than its header or layout says) with a [`DataError`] whose message starts
//! with the path.
//!
//! **Hygiene** ([`CloudHygiene`], [`read_cloud_with`]; every other reader uses the default). A
//! point with a NaN or infinite coordinate is dropped from an organised PCD (`HEIGHT > 1`, where
//! PCL / ROS write NaN for "no return") and is an error naming the point index everywhere else
//! ([`DataError::NonFinitePoint`]); [`NonFinite::Drop`] / [`NonFinite::Reject`] force either way.
//! Then optionally points beyond `max_range_m` from the frame's origin and points outside a
//! [`CropBox`] are dropped; every drop is counted in a [`HygieneReport`], and a cloud left empty
//! is an error naming the file. For the text formats (ASCII PCD and PLY) a
//! truncation is detected by counting rows against the header; a cut inside the last number of
//! the last row cannot be told from a shorter number.
//!
//! Writers go through [`crate::atomic`] (temporary file + rename), so nothing is half-written.
//! LAS stores integer coordinates: [`write_las`] picks a power-of-ten scale (at most 1e-6 of a
//! unit, finer when the extent allows) and the round trip is exact to half that scale.

mod bin;
mod hygiene;
mod las;
mod lzf;
mod npy;
mod pcd;
mod ply;

use std::path::Path;

use nalgebra::Point3;
use ndt_core::Cloud;

use crate::DataError;

pub use bin::{
    read_kitti_bin, read_pointnetvlad_bin, write_f64_bin, write_kitti_bin, write_pointnetvlad_bin,
};
use hygiene::RawPoints;
pub use hygiene::{CloudHygiene, CropBox, HygieneReport, NonFinite};
pub use las::{read_las, write_las};
pub use npy::{read_npy, write_npy};
pub use pcd::{read_pcd, write_pcd, write_pcd_compressed};
pub use ply::{read_ply, write_ply};

/// A point cloud file format. See the [module docs](self) for the layouts and the `.bin` rule.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum CloudFormat {
    /// PointNetVLAD benchmark `.bin`: raw little-endian float64 `x y z`, `[N, 3]`, no header.
    PointNetVladBin,
    /// KITTI/velodyne `.bin`: raw little-endian float32 `x y z intensity`, `[N, 4]`, no header.
    /// Intensity is dropped on reading and written as 0.
    KittiBin,
    /// PCL `.pcd` (ASCII or binary).
    Pcd,
    /// Stanford `.ply` (ASCII or binary).
    Ply,
    /// ASPRS `.las`.
    Las,
    /// numpy `.npy`.
    Npy,
}

impl CloudFormat {
    /// Every format, in a fixed order.
    pub const ALL: [CloudFormat; 6] = [
        CloudFormat::PointNetVladBin,
        CloudFormat::KittiBin,
        CloudFormat::Pcd,
        CloudFormat::Ply,
        CloudFormat::Las,
        CloudFormat::Npy,
    ];

    /// The format [`read_cloud`] uses for a file name, from its extension (case-insensitive):
    /// `bin` -> PointNetVLAD, `pcd`, `ply`, `las`, `npy`. `None` for anything else.
    pub fn from_path(path: &Path) -> Option<CloudFormat> {
        let ext = path.extension()?.to_str()?.to_ascii_lowercase();
        match ext.as_str() {
            "bin" => Some(CloudFormat::PointNetVladBin),
            "pcd" => Some(CloudFormat::Pcd),
            "ply" => Some(CloudFormat::Ply),
            "las" => Some(CloudFormat::Las),
            "npy" => Some(CloudFormat::Npy),
            _ => None,
        }
    }

    /// The command-line name: `pointnetvlad-bin`, `kitti-bin`, `pcd`, `ply`, `las`, `npy`.
    pub fn name(self) -> &'static str {
        match self {
            CloudFormat::PointNetVladBin => "pointnetvlad-bin",
            CloudFormat::KittiBin => "kitti-bin",
            CloudFormat::Pcd => "pcd",
            CloudFormat::Ply => "ply",
            CloudFormat::Las => "las",
            CloudFormat::Npy => "npy",
        }
    }

    /// The usual file extension (without the dot).
    pub fn extension(self) -> &'static str {
        match self {
            CloudFormat::PointNetVladBin | CloudFormat::KittiBin => "bin",
            CloudFormat::Pcd => "pcd",
            CloudFormat::Ply => "ply",
            CloudFormat::Las => "las",
            CloudFormat::Npy => "npy",
        }
    }
}

impl std::fmt::Display for CloudFormat {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for CloudFormat {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        CloudFormat::ALL
            .into_iter()
            .find(|f| f.name() == s)
            .ok_or_else(|| {
                let names: Vec<_> = CloudFormat::ALL.iter().map(|f| f.name()).collect();
                format!(
                    "unknown point cloud format {s:?} (one of {})",
                    names.join(", ")
                )
            })
    }
}

/// Text or binary payload, for the formats that have both (PCD, PLY).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Encoding {
    /// Human-readable text, shortest round-trip decimal for every f64.
    Ascii,
    /// Little-endian binary (the default).
    #[default]
    Binary,
}

/// Reads a point cloud, choosing the format from the extension ([`CloudFormat::from_path`]; `.bin`
/// is PointNetVLAD float64, see the [module docs](self)), with the default [`CloudHygiene`].
pub fn read_cloud(path: &Path) -> Result<Cloud, DataError> {
    read_cloud_with(path, None, &CloudHygiene::default()).map(|(cloud, _)| cloud)
}

/// Reads a point cloud in the given format, whatever its extension, with the default
/// [`CloudHygiene`].
pub fn read_cloud_as(path: &Path, format: CloudFormat) -> Result<Cloud, DataError> {
    read_cloud_with(path, Some(format), &CloudHygiene::default()).map(|(cloud, _)| cloud)
}

/// Reads a point cloud in `format` (`None`: from the extension, as [`read_cloud`]), then applies
/// `hygiene` (non-finite points, range, crop); returns the cloud and what was dropped.
pub fn read_cloud_with(
    path: &Path,
    format: Option<CloudFormat>,
    hygiene: &CloudHygiene,
) -> Result<(Cloud, HygieneReport), DataError> {
    let format = match format {
        Some(f) => f,
        None => CloudFormat::from_path(path).ok_or_else(|| DataError::UnknownFormat {
            path: path.to_path_buf(),
            extension: path
                .extension()
                .map(|e| e.to_string_lossy().into_owned())
                .unwrap_or_default(),
        })?,
    };
    let raw = match format {
        CloudFormat::PointNetVladBin => bin::load_pointnetvlad_bin(path)?,
        CloudFormat::KittiBin => bin::load_kitti_bin(path)?,
        CloudFormat::Pcd => pcd::load_pcd(path)?,
        CloudFormat::Ply => ply::load_ply(path)?,
        CloudFormat::Las => las::load_las(path)?,
        CloudFormat::Npy => npy::load_npy(path)?,
    };
    hygiene.apply(path, raw)
}

/// Writes a point cloud in the given format, atomically. PCD and PLY are written binary; use
/// [`write_pcd`] / [`write_ply`] for ASCII.
pub fn write_cloud_as(path: &Path, cloud: &Cloud, format: CloudFormat) -> Result<(), DataError> {
    match format {
        CloudFormat::PointNetVladBin => write_pointnetvlad_bin(path, cloud),
        CloudFormat::KittiBin => write_kitti_bin(path, cloud),
        CloudFormat::Pcd => write_pcd(path, cloud, Encoding::Binary),
        CloudFormat::Ply => write_ply(path, cloud, Encoding::Binary),
        CloudFormat::Las => write_las(path, cloud),
        CloudFormat::Npy => write_npy(path, cloud),
    }
}

// ---- helpers shared by the format modules ----

/// Reads a whole file, mapping the IO error to one naming it.
fn read_bytes(path: &Path) -> Result<Vec<u8>, DataError> {
    std::fs::read(path).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Reads a whole file that must not be empty.
fn read_nonempty(path: &Path) -> Result<Vec<u8>, DataError> {
    let bytes = read_bytes(path)?;
    if bytes.is_empty() {
        return Err(empty(path, "0 bytes"));
    }
    Ok(bytes)
}

fn empty(path: &Path, what: &str) -> DataError {
    DataError::Empty {
        path: path.to_path_buf(),
        what: what.to_string(),
    }
}

fn truncated(path: &Path, message: impl Into<String>) -> DataError {
    DataError::Truncated {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

fn format_err(path: &Path, message: impl Into<String>) -> DataError {
    DataError::Format {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

/// The points a reader found (not organised; [`RawPoints::organised`] says otherwise), or an
/// error for a file with no point. [`CloudHygiene`] turns them into a cloud.
fn finish(path: &Path, points: Vec<Point3<f64>>) -> Result<RawPoints, DataError> {
    if points.is_empty() {
        return Err(empty(path, "no points"));
    }
    Ok(RawPoints {
        points,
        organised: false,
    })
}

/// Little-endian f64 at `offset` of `bytes` (the caller checked the length).
fn le_f64(bytes: &[u8], offset: usize) -> f64 {
    let mut b = [0u8; 8];
    b.copy_from_slice(&bytes[offset..offset + 8]);
    f64::from_le_bytes(b)
}

/// Little-endian f32 at `offset` of `bytes` (the caller checked the length).
fn le_f32(bytes: &[u8], offset: usize) -> f32 {
    let mut b = [0u8; 4];
    b.copy_from_slice(&bytes[offset..offset + 4]);
    f32::from_le_bytes(b)
}
