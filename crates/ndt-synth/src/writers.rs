//! Writers of the three outputs (all atomic, through `ndt-fs`): raw RobotCar-style runs
//! (`lms_front/<us>.bin` float64 `(x, y, reflectance)`, `lms_front.timestamps`, `gps/ins.csv`,
//! extrinsics), the PointNetVLAD CSVs and float64 `.bin` clouds, and KITTI-odometry sequences
//! (float32 `xyzi` scans, `poses.txt` with 3x4 row-major poses, `times.txt`).

use std::path::Path;

use nalgebra::{Isometry3, Point3};

use crate::SynthError;
use crate::city::ORIGIN_NE;
use crate::ins::InsSample;

use ndt_data::cloud_io::write_f64_bin;

/// The exact header of Oxford RobotCar `gps/ins.csv`.
pub const INS_CSV_HEADER: &str = "timestamp,ins_status,latitude,longitude,altitude,northing,easting,down,utm_zone,velocity_north,velocity_east,velocity_down,roll,pitch,yaw";

/// Writes points as interleaved float64 `x y z`.
pub fn write_points_f64(path: &Path, points: &[Point3<f64>]) -> Result<(), SynthError> {
    Ok(write_f64_bin(
        path,
        points.iter().flat_map(|p| [p.x, p.y, p.z]),
    )?)
}

/// Writes `lms_front.timestamps`: lines `<UNIX us> 1`.
pub fn write_timestamps(path: &Path, stamps: &[i64]) -> Result<(), SynthError> {
    Ok(ndt_fs::write_with(path, |w| {
        for t in stamps {
            writeln!(w, "{t} 1")?;
        }
        Ok(())
    })?)
}

/// Latitude and longitude (degrees) of a UTM-like position: linearised around Oxford (informative
/// only; every consumer uses northing and easting).
fn lat_lon(northing: f64, easting: f64) -> (f64, f64) {
    let lat = 51.7575 + (northing - 5_735_600.0) / 111_250.0;
    let lon = -1.2560 + (easting - 620_300.0) / (111_320.0 * lat.to_radians().cos());
    (lat, lon)
}

/// Writes `gps/ins.csv` (local poses shifted to the UTM-like frame; NED, radians).
pub fn write_ins_csv(path: &Path, samples: &[InsSample]) -> Result<(), SynthError> {
    Ok(ndt_fs::write_with(path, |w| {
        writeln!(w, "{INS_CSV_HEADER}")?;
        for s in samples {
            let t = s.pose.translation.vector;
            let (n, e, d) = (t.x + ORIGIN_NE[0], t.y + ORIGIN_NE[1], t.z);
            let (roll, pitch, yaw) = s.pose.rotation.euler_angles();
            let (lat, lon) = lat_lon(n, e);
            let v = s.velocity_ned;
            writeln!(
                w,
                "{},INS_SOLUTION_GOOD,{lat:.9},{lon:.9},{:.6},{n:.6},{e:.6},{d:.6},30U,{:.6},{:.6},{:.6},{roll:.9},{pitch:.9},{yaw:.9}",
                s.t_us,
                62.0 - d,
                v[0],
                v[1],
                v[2]
            )?;
        }
        Ok(())
    })?)
}

/// Writes an extrinsics file: one line `x y z roll pitch yaw`.
pub fn write_extrinsics(path: &Path, xyzrpy: &[f64; 6]) -> Result<(), SynthError> {
    let line = xyzrpy
        .iter()
        .map(|v| format!("{v}"))
        .collect::<Vec<_>>()
        .join(" ");
    Ok(ndt_fs::write(path, format!("{line}\n").as_bytes())?)
}

/// Writes a KITTI velodyne scan: float32 `x y z intensity` little-endian.
pub fn write_kitti_scan(path: &Path, points: &[[f32; 4]]) -> Result<(), SynthError> {
    let bytes: Vec<u8> = points
        .iter()
        .flat_map(|p| p.iter().flat_map(|v| v.to_le_bytes()))
        .collect();
    Ok(ndt_fs::write(path, &bytes)?)
}

/// Writes KITTI `poses.txt`: one 3x4 row-major `[R | t]` per line.
pub fn write_kitti_poses(path: &Path, poses: &[Isometry3<f64>]) -> Result<(), SynthError> {
    Ok(ndt_fs::write_with(path, |w| {
        for p in poses {
            let m = p.to_homogeneous();
            let vals: Vec<String> = (0..3)
                .flat_map(|r| (0..4).map(move |c| (r, c)))
                .map(|(r, c)| format!("{:.9e}", m[(r, c)]))
                .collect();
            writeln!(w, "{}", vals.join(" "))?;
        }
        Ok(())
    })?)
}

/// Writes KITTI `times.txt`: seconds since the first scan, one per line.
pub fn write_kitti_times(path: &Path, times_s: &[f64]) -> Result<(), SynthError> {
    Ok(ndt_fs::write_with(path, |w| {
        for t in times_s {
            writeln!(w, "{t:.6e}")?;
        }
        Ok(())
    })?)
}
