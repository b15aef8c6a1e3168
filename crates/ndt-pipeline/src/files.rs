//! The files a localiser reads, by any path type: point clouds (every format of
//! `ndt_data::cloud_io`, by extension) and descriptor databases (`ndt index build` output).

use std::path::Path;

use ndt_core::Cloud;
use ndt_index::DescriptorDb;

use crate::Result;

/// Reads a point cloud, its format from the extension (`.bin` = PointNetVLAD float64 xyz,
/// `.pcd`, `.ply`, `.las`, `.npy`).
pub fn read_cloud(path: impl AsRef<Path>) -> Result<Cloud> {
    Ok(ndt_data::cloud_io::read_cloud(path.as_ref())?)
}

/// Loads a descriptor database directory (`descriptors.npy` memory-mapped, `places.json`).
pub fn load_map(dir: impl AsRef<Path>) -> Result<DescriptorDb> {
    Ok(DescriptorDb::load(dir.as_ref())?)
}
