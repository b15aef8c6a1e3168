//! Point cloud IO: round trips for every format, hand-written files in the layouts other tools
//! write, and rejection of empty, truncated and NaN-laden files with an error naming the file.

use std::path::{Path, PathBuf};

use nalgebra::Point3;
use ndt_core::Cloud;
use ndt_data::DataError;
use ndt_data::cloud_io::{
    CloudFormat, Encoding, read_cloud, read_cloud_as, write_cloud_as, write_pcd,
    write_pcd_compressed, write_ply,
};
use npyz::WriterBuilder;

type Result<T> = std::result::Result<T, Box<dyn std::error::Error>>;

/// A deterministic cloud with awkward values (non-terminating binary fractions, tiny and large
/// magnitudes, negative zero).
fn awkward_cloud(n: usize) -> Cloud {
    let points = (0..n)
        .map(|i| {
            let t = i as f64;
            Point3::new(
                t / 3.0 - 17.0,
                (t * 0.731).sin() * 1.0e-7 + if i % 5 == 0 { -0.0 } else { 1234.5678 },
                -(t * 0.1).cos() * 25.0,
            )
        })
        .collect();
    Cloud::new(points).expect("finite by construction")
}

fn write_bytes(dir: &Path, name: &str, bytes: &[u8]) -> Result<PathBuf> {
    let path = dir.join(name);
    std::fs::write(&path, bytes)?;
    Ok(path)
}

/// Asserts that `result` is an error whose message starts with the file's path and contains
/// `needle`.
fn assert_fails<T: std::fmt::Debug>(
    result: std::result::Result<T, DataError>,
    path: &Path,
    needle: &str,
) {
    let err = result.expect_err("reading should fail");
    let msg = err.to_string();
    assert!(
        msg.starts_with(&path.display().to_string()),
        "message does not start with the path {}: {msg}",
        path.display()
    );
    assert!(msg.contains(needle), "message lacks {needle:?}: {msg}");
}

fn assert_same(a: &Cloud, b: &Cloud, tol: f64) {
    assert_eq!(a.len(), b.len());
    for (i, (p, q)) in a.points().iter().zip(b.points()).enumerate() {
        let d = (p - q).abs().max();
        assert!(d <= tol, "point {i}: {p} vs {q} (|d| = {d} > {tol})");
    }
}

/// Every writer/reader pair: exact for the float64 formats, f32 rounding for KITTI, half a scale
/// step (1e-6 here) for LAS.
#[test]
fn every_format_round_trips() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let cloud = awkward_cloud(1000);
    for format in CloudFormat::ALL {
        let path = dir
            .path()
            .join(format!("cloud_{}.{}", format.name(), format.extension()));
        write_cloud_as(&path, &cloud, format)?;
        let back = read_cloud_as(&path, format)?;
        match format {
            CloudFormat::KittiBin => {
                let rounded: Vec<_> = cloud
                    .points()
                    .iter()
                    .map(|p| p.map(|v| f64::from(v as f32)))
                    .collect();
                assert_same(&Cloud::new(rounded)?, &back, 0.0);
            }
            CloudFormat::Las => assert_same(&cloud, &back, 0.5e-6 + 1e-9),
            _ => assert_eq!(cloud, back, "{format} does not round-trip exactly"),
        }
    }
    for encoding in [Encoding::Ascii, Encoding::Binary] {
        let pcd = dir.path().join(format!("{encoding:?}.pcd"));
        write_pcd(&pcd, &cloud, encoding)?;
        assert_eq!(read_cloud(&pcd)?, cloud, "pcd {encoding:?}");
        let ply = dir.path().join(format!("{encoding:?}.ply"));
        write_ply(&ply, &cloud, encoding)?;
        assert_eq!(read_cloud(&ply)?, cloud, "ply {encoding:?}");
    }
    let compressed = dir.path().join("compressed.pcd");
    write_pcd_compressed(&compressed, &cloud)?;
    assert_eq!(read_cloud(&compressed)?, cloud, "pcd binary_compressed");
    // The repetitive columns must actually compress (back references were used).
    let large = awkward_cloud(20_000);
    write_pcd_compressed(&compressed, &large)?;
    assert!(
        std::fs::metadata(&compressed)?.len() < 20_000 * 24,
        "LZF did not compress"
    );
    assert_eq!(read_cloud(&compressed)?, large);
    Ok(())
}

#[test]
fn format_names_parse_back_and_extensions_dispatch() {
    for format in CloudFormat::ALL {
        assert_eq!(format.name().parse::<CloudFormat>(), Ok(format));
    }
    assert!("xyz".parse::<CloudFormat>().is_err());
    assert_eq!(
        CloudFormat::from_path(Path::new("a/b.BIN")),
        Some(CloudFormat::PointNetVladBin)
    );
    assert_eq!(
        CloudFormat::from_path(Path::new("x.Pcd")),
        Some(CloudFormat::Pcd)
    );
    assert_eq!(CloudFormat::from_path(Path::new("x.laz")), None);
    assert_eq!(CloudFormat::from_path(Path::new("noext")), None);
}

#[test]
fn unknown_extension_is_an_error_naming_the_file() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let path = write_bytes(dir.path(), "cloud.xyz", b"1 2 3\n")?;
    assert_fails(read_cloud(&path), &path, "unknown point cloud format");
    Ok(())
}

/// The `.bin` rule: a 98,304-byte file is 4096 PointNetVLAD points unless KITTI is asked for.
#[test]
fn bin_is_pointnetvlad_unless_kitti_is_asked_for() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let bytes: Vec<u8> = (0..98_304 / 8)
        .flat_map(|i| (f64::from(i % 97) * 0.01).to_le_bytes())
        .collect();
    let path = write_bytes(dir.path(), "submap.bin", &bytes)?;
    assert_eq!(read_cloud(&path)?.len(), 4096);
    // The same bytes read as float32 quadruples: 6144 points (finite, since every f64 half is).
    let kitti_bytes: Vec<u8> = (0..6144 * 4)
        .flat_map(|i| (i as f32 * 0.5).to_le_bytes())
        .collect();
    let kitti = write_bytes(dir.path(), "velo.bin", &kitti_bytes)?;
    let cloud = read_cloud_as(&kitti, CloudFormat::KittiBin)?;
    assert_eq!(cloud.len(), 6144);
    assert_eq!(cloud.points()[1], Point3::new(2.0, 2.5, 3.0));
    // 16 * 7 = 112 bytes is no multiple of 24: PointNetVLAD refuses it and hints at kitti-bin.
    let odd = write_bytes(dir.path(), "odd.bin", &kitti_bytes[..112])?;
    assert_fails(read_cloud(&odd), &odd, "kitti-bin");
    Ok(())
}

/// PCD as PCL writes it: F4 x y z among other fields of other types and counts.
#[test]
fn pcd_with_f4_xyz_among_other_fields() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let header = |data: &str| {
        format!(
            "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n\
             FIELDS intensity x y z normal rgb\nSIZE 2 4 4 4 4 4\nTYPE U F F F F U\n\
             COUNT 1 1 1 1 3 1\nWIDTH 3\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 3\nDATA {data}\n"
        )
    };
    let rows = [
        [1.5f32, -2.25, 3.0],
        [0.125, 8.0, -0.5],
        [100.0, 200.0, 300.0],
    ];
    let expected = Cloud::new(rows.iter().map(|r| r.map(f64::from).into()).collect())?;

    let mut ascii = header("ascii");
    for (i, r) in rows.iter().enumerate() {
        ascii.push_str(&format!(
            "{i} {} {} {} 0 0 1 4278190080\n",
            r[0], r[1], r[2]
        ));
    }
    let path = write_bytes(dir.path(), "ascii.pcd", ascii.as_bytes())?;
    assert_eq!(read_cloud(&path)?, expected);

    let mut binary = header("binary").into_bytes();
    for (i, r) in rows.iter().enumerate() {
        binary.extend_from_slice(&(i as u16).to_le_bytes());
        for v in r {
            binary.extend_from_slice(&v.to_le_bytes());
        }
        for v in [0.0f32, 0.0, 1.0] {
            binary.extend_from_slice(&v.to_le_bytes());
        }
        binary.extend_from_slice(&0xff00_0000u32.to_le_bytes());
    }
    let path = write_bytes(dir.path(), "binary.pcd", &binary)?;
    assert_eq!(read_cloud(&path)?, expected);

    // Truncated binary payload: one byte short.
    let cut = write_bytes(dir.path(), "cut.pcd", &binary[..binary.len() - 1])?;
    assert_fails(read_cloud(&cut), &cut, "truncated");

    // binary_compressed: the fields one after another (3 intensities, 3 x, 3 y, 3 z, 9 normal
    // values, 3 rgb), LZF-coded here as literal runs only (a valid LZF stream).
    let mut soa = Vec::new();
    for i in 0..3u16 {
        soa.extend_from_slice(&i.to_le_bytes());
    }
    for axis in 0..3 {
        for r in &rows {
            soa.extend_from_slice(&r[axis].to_le_bytes());
        }
    }
    for v in [0.0f32, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0] {
        soa.extend_from_slice(&v.to_le_bytes());
    }
    for _ in 0..3 {
        soa.extend_from_slice(&0xff00_0000u32.to_le_bytes());
    }
    let mut lzf = Vec::new();
    for chunk in soa.chunks(32) {
        lzf.push((chunk.len() - 1) as u8);
        lzf.extend_from_slice(chunk);
    }
    let mut compressed = header("binary_compressed").into_bytes();
    compressed.extend_from_slice(&(lzf.len() as u32).to_le_bytes());
    compressed.extend_from_slice(&(soa.len() as u32).to_le_bytes());
    compressed.extend_from_slice(&lzf);
    let path = write_bytes(dir.path(), "compressed.pcd", &compressed)?;
    assert_eq!(read_cloud(&path)?, expected);
    let cut = write_bytes(
        dir.path(),
        "cut_compressed.pcd",
        &compressed[..compressed.len() - 3],
    )?;
    assert_fails(read_cloud(&cut), &cut, "truncated");
    let mut lying = compressed.clone();
    let at = lying.len() - lzf.len() - 4;
    lying[at..at + 4].copy_from_slice(&(soa.len() as u32 + 4).to_le_bytes());
    let path = write_bytes(dir.path(), "lying.pcd", &lying)?;
    assert_fails(read_cloud(&path), &path, "declares");

    let no_z = "VERSION 0.7\nFIELDS x y\nSIZE 4 4\nTYPE F F\nWIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA ascii\n1 2\n";
    let path = write_bytes(dir.path(), "no_z.pcd", no_z.as_bytes())?;
    assert_fails(read_cloud(&path), &path, "no x, y and z");
    Ok(())
}

/// PLY as other tools write it: float x y z with colours, a face element after the vertices,
/// and big-endian binary.
#[test]
fn ply_with_float_xyz_colours_and_faces() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let ascii = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n\
                 property float z\nproperty uchar red\nelement face 1\n\
                 property list uchar int vertex_indices\nend_header\n\
                 0.5 1 -2 255\n3 4.25 5 0\n-6 7 8.125 12\n3 0 1 2\n";
    let path = write_bytes(dir.path(), "mesh.ply", ascii.as_bytes())?;
    let expected = Cloud::from_xyz(&[0.5, 1.0, -2.0, 3.0, 4.25, 5.0, -6.0, 7.0, 8.125])?;
    assert_eq!(read_cloud(&path)?, expected);

    let mut be = b"ply\nformat binary_big_endian 1.0\nelement vertex 3\nproperty float x\n\
                   property float y\nproperty float z\nend_header\n"
        .to_vec();
    for v in [0.5f32, 1.0, -2.0, 3.0, 4.25, 5.0, -6.0, 7.0, 8.125] {
        be.extend_from_slice(&v.to_be_bytes());
    }
    let path = write_bytes(dir.path(), "be.ply", &be)?;
    assert_eq!(read_cloud(&path)?, expected);

    let no_vertex = "ply\nformat ascii 1.0\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n";
    let path = write_bytes(dir.path(), "no_vertex.ply", no_vertex.as_bytes())?;
    assert_fails(read_cloud(&path), &path, "vertex");
    Ok(())
}

/// `.npy` as numpy writes it: `[N, 4]` float32, and a Fortran-ordered `[N, 3]` float64.
#[test]
fn npy_f32_with_extra_columns_and_fortran_order() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("xyzi.npy");
    let mut bytes = Vec::new();
    let mut w = npyz::WriteOptions::<f32>::new()
        .default_dtype()
        .shape(&[2, 4])
        .writer(&mut bytes)
        .begin_nd()?;
    w.extend([1.0f32, 2.0, 3.0, 0.9, 4.0, 5.0, 6.5, 0.1])?;
    w.finish()?;
    std::fs::write(&path, &bytes)?;
    assert_eq!(
        read_cloud(&path)?,
        Cloud::from_xyz(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.5])?
    );

    let path = dir.path().join("fortran.npy");
    let mut bytes = Vec::new();
    let mut w = npyz::WriteOptions::<f64>::new()
        .default_dtype()
        .order(npyz::Order::Fortran)
        .shape(&[2, 3])
        .writer(&mut bytes)
        .begin_nd()?;
    // Column-major: x of both points, then y, then z.
    w.extend([1.0, 4.0, 2.0, 5.0, 3.0, 6.0])?;
    w.finish()?;
    std::fs::write(&path, &bytes)?;
    assert_eq!(
        read_cloud(&path)?,
        Cloud::from_xyz(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0])?
    );

    let path = dir.path().join("flat.npy");
    let mut bytes = Vec::new();
    let mut w = npyz::WriteOptions::<f64>::new()
        .default_dtype()
        .writer(std::io::Cursor::new(&mut bytes))
        .begin_1d()?;
    w.extend([1.0, 2.0, 3.0])?;
    w.finish()?;
    std::fs::write(&path, &bytes)?;
    assert_fails(read_cloud(&path), &path, "shape");
    Ok(())
}

/// Every reader rejects a 0-byte file, naming it.
#[test]
fn every_reader_rejects_an_empty_file() -> Result<()> {
    let dir = tempfile::tempdir()?;
    for format in CloudFormat::ALL {
        let path = write_bytes(
            dir.path(),
            &format!("empty_{}.{}", format.name(), format.extension()),
            b"",
        )?;
        assert_fails(read_cloud_as(&path, format), &path, "empty");
    }
    Ok(())
}

/// A header-only file with zero points is an error too (no format yields an empty cloud).
#[test]
fn every_reader_rejects_a_file_without_points() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let empty = Cloud::new(Vec::new())?;
    for format in [
        CloudFormat::Pcd,
        CloudFormat::Ply,
        CloudFormat::Las,
        CloudFormat::Npy,
    ] {
        let path = dir.path().join(format!("nopoints.{}", format.extension()));
        write_cloud_as(&path, &empty, format)?;
        assert_fails(read_cloud_as(&path, format), &path, "no points");
    }
    Ok(())
}

/// Every reader rejects a truncated file, naming it: the binary layouts lose 5 bytes, the text
/// layouts lose their last rows (a cut inside the last number cannot be seen in text).
#[test]
fn every_reader_rejects_a_truncated_file() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let cloud = awkward_cloud(200);
    let mut cases = Vec::new();
    for format in CloudFormat::ALL {
        let path = dir
            .path()
            .join(format!("full_{}.{}", format.name(), format.extension()));
        write_cloud_as(&path, &cloud, format)?;
        cases.push((format, path, 5usize));
    }
    let compressed = dir.path().join("compressed.pcd");
    write_pcd_compressed(&compressed, &cloud)?;
    cases.push((CloudFormat::Pcd, compressed, 5));
    for (format, name) in [
        (CloudFormat::Pcd, "ascii.pcd"),
        (CloudFormat::Ply, "ascii.ply"),
    ] {
        let path = dir.path().join(name);
        if format == CloudFormat::Pcd {
            write_pcd(&path, &cloud, Encoding::Ascii)?;
        } else {
            write_ply(&path, &cloud, Encoding::Ascii)?;
        }
        let len = std::fs::metadata(&path)?.len() as usize;
        cases.push((format, path, len / 3));
    }
    for (format, full, cut) in cases {
        let bytes = std::fs::read(&full)?;
        let name = format!(
            "cut_{}",
            full.file_name().and_then(|n| n.to_str()).unwrap_or("x")
        );
        let path = write_bytes(dir.path(), &name, &bytes[..bytes.len() - cut])?;
        let err = read_cloud_as(&path, format).expect_err("truncated file accepted");
        let msg = err.to_string();
        assert!(
            msg.starts_with(&path.display().to_string()),
            "{format}: {msg}"
        );
        assert!(
            matches!(err, DataError::Truncated { .. }),
            "{format}: not reported as truncated: {msg}"
        );
    }
    Ok(())
}

/// Every reader rejects a NaN coordinate, naming the file.
#[test]
fn every_reader_rejects_nan_points() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let xyz = [1.0, 2.0, 3.0, 4.0, f64::NAN, 6.0];

    let pnv: Vec<u8> = xyz.iter().flat_map(|v| v.to_le_bytes()).collect();
    let kitti: Vec<u8> = [1.0f32, 2.0, 3.0, 0.0, 4.0, f32::NAN, 6.0, 0.0]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    let pcd = "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\nHEIGHT 1\n\
               POINTS 2\nDATA ascii\n1 2 3\n4 nan 6\n";
    // ply-rs-bw refuses the text "nan" itself (tested below); binary NaN reaches Cloud::new.
    let mut ply = b"ply\nformat binary_little_endian 1.0\nelement vertex 2\nproperty double x\n\
                    property double y\nproperty double z\nend_header\n"
        .to_vec();
    ply.extend(xyz.iter().flat_map(|v| v.to_le_bytes()));
    let mut npy = Vec::new();
    let mut w = npyz::WriteOptions::<f64>::new()
        .default_dtype()
        .shape(&[2, 3])
        .writer(&mut npy)
        .begin_nd()?;
    w.extend(xyz)?;
    w.finish()?;
    // LAS stores integers, so the only way to a NaN coordinate is a NaN scale in the header
    // (x scale factor: 8 bytes at offset 131 of the public header block).
    let las_path = dir.path().join("ok.las");
    write_cloud_as(
        &las_path,
        &Cloud::from_xyz(&[1.0, 2.0, 3.0])?,
        CloudFormat::Las,
    )?;
    let mut las = std::fs::read(&las_path)?;
    las[131..139].copy_from_slice(&f64::NAN.to_le_bytes());

    let cases: [(CloudFormat, &str, &[u8]); 6] = [
        (CloudFormat::PointNetVladBin, "nan.bin", &pnv),
        (CloudFormat::KittiBin, "nan_kitti.bin", &kitti),
        (CloudFormat::Pcd, "nan.pcd", pcd.as_bytes()),
        (CloudFormat::Ply, "nan.ply", &ply),
        (CloudFormat::Npy, "nan.npy", &npy),
        (CloudFormat::Las, "nan.las", &las),
    ];
    for (format, name, bytes) in cases {
        let path = write_bytes(dir.path(), name, bytes)?;
        let err = read_cloud_as(&path, format).expect_err("NaN accepted");
        let msg = err.to_string();
        assert!(
            msg.starts_with(&path.display().to_string()),
            "{format}: {msg}"
        );
        if format != CloudFormat::Las {
            // The LAS crate may refuse the NaN scale itself; the others reach Cloud::new.
            assert!(
                matches!(err, DataError::NonFinitePoint { index: 1, .. }),
                "{format}: {msg}"
            );
            assert!(msg.contains("point 1"), "{format}: {msg}");
        }
    }
    Ok(())
}

#[test]
fn ascii_ply_with_nan_text_is_rejected_naming_the_file() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let ply = "ply\nformat ascii 1.0\nelement vertex 2\nproperty double x\nproperty double y\n\
               property double z\nend_header\n1 2 3\n4 nan 6\n";
    let path = write_bytes(dir.path(), "nan_ascii.ply", ply.as_bytes())?;
    assert_fails(read_cloud(&path), &path, "Line 9");
    Ok(())
}

#[test]
fn missing_file_is_an_io_error_naming_it() {
    let path = Path::new("/nonexistent/dir/cloud.pcd");
    assert_fails(read_cloud(path), path, "No such file");
}
