//! The files a localiser reads, by any path type: point clouds (every format of
//! `ndt_data::cloud_io`, by extension) and descriptor databases (`ndt index build` output).

use std::path::Path;

use ndt_core::Cloud;
use ndt_data::cloud_io::{CloudFormat, CloudHygiene, HygieneReport};
use ndt_index::DescriptorDb;

use crate::Result;

/// Reads a point cloud, its format from the extension (`.bin` = PointNetVLAD float64 xyz,
/// `.pcd`, `.ply`, `.las`, `.npy`), with the default hygiene (NaN points dropped from organised
/// PCDs only).
pub fn read_cloud(path: impl AsRef<Path>) -> Result<Cloud> {
    Ok(ndt_data::cloud_io::read_cloud(path.as_ref())?)
}

/// Reads a point cloud (format from the extension, or `format`) with `hygiene` (non-finite
/// points, range, crop), as `ndt cells` and `ndt locate` do; returns what was dropped.
pub fn read_cloud_with(
    path: impl AsRef<Path>,
    format: Option<CloudFormat>,
    hygiene: &CloudHygiene,
) -> Result<(Cloud, HygieneReport)> {
    Ok(ndt_data::cloud_io::read_cloud_with(
        path.as_ref(),
        format,
        hygiene,
    )?)
}

/// Loads a descriptor database directory (`descriptors.npy` memory-mapped, `places.json`).
pub fn load_map(dir: impl AsRef<Path>) -> Result<DescriptorDb> {
    Ok(DescriptorDb::load(dir.as_ref())?)
}
