//! Readers check the sizes a header declares against the file before allocating, and refuse a
//! header that declares more (or, for PCD, fewer) points than the data holds, naming both counts;
//! a KITTI float32 `.bin` read as PointNetVLAD float64 says to read it as kitti-bin.

use std::path::{Path, PathBuf};

use nalgebra::Point3;
use ndt_core::Cloud;
use ndt_data::DataError;
use ndt_data::cloud_io::{
    CloudFormat, read_cloud, read_cloud_as, write_kitti_bin, write_las, write_pointnetvlad_bin,
};

type Result<T> = std::result::Result<T, Box<dyn std::error::Error>>;

fn write_bytes(dir: &Path, name: &str, bytes: &[u8]) -> Result<PathBuf> {
    let path = dir.join(name);
    std::fs::write(&path, bytes)?;
    Ok(path)
}

fn assert_fails<T: std::fmt::Debug>(result: std::result::Result<T, DataError>, needles: &[&str]) {
    let msg = result.expect_err("reading should fail").to_string();
    for needle in needles {
        assert!(msg.contains(needle), "message lacks {needle:?}: {msg}");
    }
}

/// A lidar-like cloud in metres: a ring of points around the sensor.
fn scan(n: usize) -> Cloud {
    let points = (0..n)
        .map(|i| {
            let a = i as f64 * 0.0137;
            let r = 3.0 + (i % 97) as f64 * 0.5;
            Point3::new(r * a.cos(), r * a.sin(), -1.7 + (i % 13) as f64 * 0.2)
        })
        .collect();
    Cloud::new(points).expect("finite")
}

fn pcd_header(points: usize, data: &str) -> String {
    format!(
        "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {points}\n\
         HEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {points}\nDATA {data}\n"
    )
}

#[test]
fn pcd_declaring_fewer_points_than_its_data_is_an_error_naming_both_counts() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let data: Vec<u8> = (1..=9).flat_map(|v| (v as f32).to_le_bytes()).collect();
    let mut bytes = pcd_header(2, "binary").into_bytes();
    bytes.extend_from_slice(&data);
    let path = write_bytes(dir.path(), "fewer.pcd", &bytes)?;
    assert_fails(
        read_cloud(&path),
        &["fewer.pcd", "declares 2 points", "holds 3 points"],
    );
    // A byte after the last record (no room for another point) is tolerated.
    let mut bytes = pcd_header(3, "binary").into_bytes();
    bytes.extend_from_slice(&data);
    bytes.push(b'\n');
    let path = write_bytes(dir.path(), "three.pcd", &bytes)?;
    assert_eq!(read_cloud(&path)?.len(), 3);

    let text = format!("{}1 2 3\n4 5 6\n7 8 9\n", pcd_header(2, "ascii"));
    let path = write_bytes(dir.path(), "fewer_ascii.pcd", text.as_bytes())?;
    assert_fails(
        read_cloud(&path),
        &["fewer_ascii.pcd", "declares 2 points", "holds 3 rows"],
    );
    Ok(())
}

#[test]
fn pcd_compressed_sizes_beyond_what_lzf_can_give_are_refused() -> Result<()> {
    let dir = tempfile::tempdir()?;
    // 100 million points of 12 bytes declared, 4 compressed bytes present.
    let n = 100_000_000usize;
    let mut bytes = pcd_header(n, "binary_compressed").into_bytes();
    bytes.extend_from_slice(&4u32.to_le_bytes());
    bytes.extend_from_slice(&((n * 12) as u32).to_le_bytes());
    bytes.extend_from_slice(&[0, 0, 0, 0]);
    let path = write_bytes(dir.path(), "huge.pcd", &bytes)?;
    assert_fails(
        read_cloud(&path),
        &["huge.pcd", "cannot give the declared 1200000000 bytes"],
    );
    Ok(())
}

#[test]
fn kitti_float32_bin_read_as_pointnetvlad_says_to_read_it_as_kitti() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let cloud = scan(3000); // 48,000 bytes as float32 x,y,z,i: divides by 48
    let path = dir.path().join("000000.bin");
    write_kitti_bin(&path, &cloud)?;
    assert_fails(read_cloud(&path), &["000000.bin", "read it as kitti-bin"]);
    assert_eq!(read_cloud_as(&path, CloudFormat::KittiBin)?.len(), 3000);
    // A float64 cloud of the same size, in metres or normalised, is read as it is.
    for scale in [1.0, 1.0 / 64.0] {
        let points = cloud.points().iter().map(|p| p * scale).collect();
        let f64_path = dir.path().join("f64.bin");
        write_pointnetvlad_bin(&f64_path, &Cloud::new(points)?)?;
        assert_eq!(read_cloud(&f64_path)?.len(), 3000);
    }
    Ok(())
}

#[test]
fn ply_element_counts_beyond_the_data_are_refused_before_reading() -> Result<()> {
    let dir = tempfile::tempdir()?;
    // A property-less element of 10^12 members before the vertices: a reader that believed it
    // would loop 10^12 times and allocate a vertex per member.
    let bytes = b"ply\nformat binary_little_endian 1.0\nelement junk 1000000000000\n\
        element vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n\
        \0\0\x80?\0\0\0@\0\0@@";
    let path = write_bytes(dir.path(), "junk.ply", bytes)?;
    assert_fails(
        read_cloud(&path),
        &["junk.ply", "\"junk\" declares 1000000000000 elements"],
    );
    let bytes = b"ply\nformat binary_little_endian 1.0\nelement vertex 1000000000\n\
        property double x\nproperty double y\nproperty double z\nend_header\n\0\0\0\0";
    let path = write_bytes(dir.path(), "many.ply", bytes)?;
    assert_fails(
        read_cloud(&path),
        &[
            "many.ply",
            "\"vertex\" declares 1000000000 elements",
            "24 bytes per element",
        ],
    );
    let bytes = b"ply\nformat ascii 1.0\nelement vertex 5\nproperty float x\n\
        property float y\nproperty float z\nend_header\n1 2 3\n";
    let path = write_bytes(dir.path(), "short.ply", bytes)?;
    assert_fails(read_cloud(&path), &["short.ply", "declares 5 elements"]);
    Ok(())
}

#[test]
fn las_point_count_beyond_the_file_is_refused_before_reading() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("a.las");
    write_las(&path, &scan(10))?;
    let mut bytes = std::fs::read(&path)?;
    assert_eq!(read_cloud(&path)?.len(), 10);
    // The legacy point count (offset 107) of a LAS 1.2 header: 4 billion points.
    bytes[107..111].copy_from_slice(&4_000_000_000u32.to_le_bytes());
    let path = write_bytes(dir.path(), "big.las", &bytes)?;
    assert_fails(
        read_cloud(&path),
        &[
            "big.las",
            "declares 4000000000 points of 20 bytes",
            "more than the file's",
        ],
    );
    Ok(())
}
