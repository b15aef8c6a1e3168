//! KITTI-odometry sequences and submaps built from them (for loop closure).
//!
//! A sequence directory holds `velodyne/<NNNNNN>.bin` (float32 `x y z intensity` scans in the
//! sensor frame), `poses.txt` (one 3x4 row-major `[R | t]` per scan: `origin_from_sensor`) and
//! optionally `times.txt` (seconds, one per scan). [`KittiSequence::open`] checks that the three
//! agree; [`KittiSequence::submaps`] plans submaps of `scans_per_submap` consecutive scans every
//! `stride` scans and [`KittiSequence::build_submap`] accumulates one in the frame of its anchor
//! scan (first or middle, [`SubmapAnchor`]).

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion};
use ndt_core::Cloud;
use serde::{Deserialize, Serialize};

use crate::DataError;
use crate::cloud_io::{CloudFormat, CloudHygiene, HygieneReport, read_cloud_with};

/// A KITTI-odometry sequence on disk: scan files, one pose per scan, optional times.
#[derive(Debug, Clone)]
pub struct KittiSequence {
    /// The sequence directory.
    pub dir: PathBuf,
    /// Scan files in name order (`velodyne/*.bin`).
    pub scans: Vec<PathBuf>,
    /// `origin_from_sensor` per scan (`poses.txt`).
    pub poses: Vec<Isometry3<f64>>,
    /// Seconds per scan (`times.txt`), if present.
    pub times_s: Option<Vec<f64>>,
}

/// Which scan of a submap gives its frame (and its pose, time and index).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum SubmapAnchor {
    /// The first scan.
    First,
    /// The middle scan (index `start + scans_per_submap / 2`).
    #[default]
    Middle,
}

/// How submaps are cut from a sequence.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SequenceSubmapConfig {
    /// Consecutive scans accumulated per submap. Default 10.
    pub scans_per_submap: usize,
    /// Scans between the first scans of consecutive submaps. Default 5.
    pub stride: usize,
    /// The scan whose frame the submap is expressed in. Default middle.
    pub anchor: SubmapAnchor,
}

impl Default for SequenceSubmapConfig {
    fn default() -> Self {
        Self {
            scans_per_submap: 10,
            stride: 5,
            anchor: SubmapAnchor::Middle,
        }
    }
}

/// One planned submap: scans `start..start + len` expressed in scan `anchor`'s frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SubmapPlan {
    /// First scan index.
    pub start: usize,
    /// Number of scans.
    pub len: usize,
    /// Anchor scan index (its frame, pose and time are the submap's).
    pub anchor: usize,
    /// `origin_from_sensor` of the anchor scan.
    pub origin_from_submap: Isometry3<f64>,
    /// Time of the anchor scan, seconds (if the sequence has times).
    pub time_s: Option<f64>,
}

impl SubmapPlan {
    /// Position of the submap's origin in the sequence frame, metres.
    pub fn position_m(&self) -> [f64; 3] {
        let t = self.origin_from_submap.translation.vector;
        [t.x, t.y, t.z]
    }
}

fn line_err(path: &Path, line: usize, message: impl Into<String>) -> DataError {
    DataError::Line {
        path: path.to_path_buf(),
        line,
        message: message.into(),
    }
}

fn read_text(path: &Path) -> Result<String, DataError> {
    std::fs::read_to_string(path).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Parses KITTI `poses.txt`: 12 numbers per non-empty line, a 3x4 row-major `[R | t]`. The
/// rotation is re-orthonormalised (files hold 9-10 significant digits).
pub fn read_kitti_poses(path: &Path) -> Result<Vec<Isometry3<f64>>, DataError> {
    let text = read_text(path)?;
    let mut poses = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let vals: Vec<f64> = line
            .split_whitespace()
            .map(|s| s.parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|e| line_err(path, i + 1, format!("not a number ({e})")))?;
        if vals.len() != 12 {
            return Err(line_err(
                path,
                i + 1,
                format!("{} values, a 3x4 pose needs 12", vals.len()),
            ));
        }
        if vals.iter().any(|v| !v.is_finite()) {
            return Err(line_err(path, i + 1, "non-finite value"));
        }
        let m = Matrix3::new(
            vals[0], vals[1], vals[2], vals[4], vals[5], vals[6], vals[8], vals[9], vals[10],
        );
        let det = m.determinant();
        if (det - 1.0).abs() > 1e-3 {
            return Err(line_err(
                path,
                i + 1,
                format!("rotation has determinant {det:.6}, not 1"),
            ));
        }
        let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&m));
        poses.push(Isometry3::from_parts(
            Translation3::new(vals[3], vals[7], vals[11]),
            rot,
        ));
    }
    if poses.is_empty() {
        return Err(DataError::Empty {
            path: path.to_path_buf(),
            what: "no poses".into(),
        });
    }
    Ok(poses)
}

/// Parses KITTI `times.txt`: one number (seconds) per non-empty line.
pub fn read_kitti_times(path: &Path) -> Result<Vec<f64>, DataError> {
    let text = read_text(path)?;
    let mut times = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let s = line.trim();
        if s.is_empty() {
            continue;
        }
        let t: f64 = s
            .parse()
            .map_err(|e| line_err(path, i + 1, format!("not a time in seconds ({e})")))?;
        if !t.is_finite() {
            return Err(line_err(path, i + 1, "non-finite time"));
        }
        times.push(t);
    }
    Ok(times)
}

impl KittiSequence {
    /// Opens a sequence directory: lists `velodyne/*.bin` (name order), reads `poses.txt` and
    /// `times.txt` if present; errors if the directory, the scans or the poses are missing or if
    /// their counts differ.
    pub fn open(dir: &Path) -> Result<Self, DataError> {
        if !dir.is_dir() {
            return Err(DataError::Dataset {
                path: dir.to_path_buf(),
                message: "no such sequence directory".into(),
            });
        }
        let vel = dir.join("velodyne");
        let entries = std::fs::read_dir(&vel).map_err(|source| DataError::Io {
            path: vel.clone(),
            source,
        })?;
        let mut scans = Vec::new();
        for e in entries {
            let e = e.map_err(|source| DataError::Io {
                path: vel.clone(),
                source,
            })?;
            let p = e.path();
            if p.extension().is_some_and(|x| x == "bin") {
                scans.push(p);
            }
        }
        scans.sort();
        if scans.is_empty() {
            return Err(DataError::Empty {
                path: vel,
                what: "no .bin scans".into(),
            });
        }
        let poses_path = dir.join("poses.txt");
        if !poses_path.is_file() {
            return Err(DataError::Dataset {
                path: poses_path,
                message: "missing (a KITTI sequence needs one pose per scan)".into(),
            });
        }
        let poses = read_kitti_poses(&poses_path)?;
        if poses.len() != scans.len() {
            return Err(DataError::Dataset {
                path: poses_path,
                message: format!("{} poses for {} scans", poses.len(), scans.len()),
            });
        }
        let times_path = dir.join("times.txt");
        let times_s = if times_path.is_file() {
            let t = read_kitti_times(&times_path)?;
            if t.len() != scans.len() {
                return Err(DataError::Dataset {
                    path: times_path,
                    message: format!("{} times for {} scans", t.len(), scans.len()),
                });
            }
            Some(t)
        } else {
            None
        };
        Ok(Self {
            dir: dir.to_path_buf(),
            scans,
            poses,
            times_s,
        })
    }

    /// Number of scans.
    pub fn len(&self) -> usize {
        self.scans.len()
    }

    /// Whether the sequence has no scan (never true for an opened one).
    pub fn is_empty(&self) -> bool {
        self.scans.is_empty()
    }

    /// Plans the submaps: starts `0, stride, 2 stride, ...` while a full window of
    /// `scans_per_submap` scans fits. Errors on a zero size or stride.
    pub fn submaps(&self, cfg: &SequenceSubmapConfig) -> Result<Vec<SubmapPlan>, DataError> {
        if cfg.scans_per_submap == 0 || cfg.stride == 0 {
            return Err(DataError::Dataset {
                path: self.dir.clone(),
                message: "scans per submap and stride must be at least 1".into(),
            });
        }
        let n = self.len();
        let mut plans = Vec::new();
        let mut start = 0;
        while start + cfg.scans_per_submap <= n {
            let anchor = match cfg.anchor {
                SubmapAnchor::First => start,
                SubmapAnchor::Middle => start + cfg.scans_per_submap / 2,
            };
            plans.push(SubmapPlan {
                start,
                len: cfg.scans_per_submap,
                anchor,
                origin_from_submap: self.poses[anchor],
                time_s: self.times_s.as_ref().map(|t| t[anchor]),
            });
            start += cfg.stride;
        }
        Ok(plans)
    }

    /// Reads the scans of `plan` and accumulates them in the anchor scan's frame
    /// (`submap_from_sensor = origin_from_submap^-1 * origin_from_sensor`).
    pub fn build_submap(&self, plan: &SubmapPlan) -> Result<Cloud, DataError> {
        Ok(self.build_submap_with(plan, &CloudHygiene::default())?.0)
    }

    /// [`Self::build_submap`] with `hygiene` applied to each scan in its own sensor frame (so
    /// `max_range_m` is the range from the lidar that took the point, and the crop box is in
    /// sensor coordinates), and what it dropped over all the scans. A scan that hygiene leaves
    /// empty is an error naming it.
    pub fn build_submap_with(
        &self,
        plan: &SubmapPlan,
        hygiene: &CloudHygiene,
    ) -> Result<(Cloud, HygieneReport), DataError> {
        let submap_from_origin = plan.origin_from_submap.inverse();
        let mut points: Vec<Point3<f64>> = Vec::new();
        let mut dropped = HygieneReport::default();
        for k in plan.start..plan.start + plan.len {
            let (scan, report) =
                read_cloud_with(&self.scans[k], Some(CloudFormat::KittiBin), hygiene)?;
            dropped += report;
            let submap_from_sensor = submap_from_origin * self.poses[k];
            points.extend(scan.points().iter().map(|p| submap_from_sensor * p));
        }
        let path = &self.scans[plan.anchor];
        let cloud = Cloud::new(points).map_err(|source| DataError::InvalidCloud {
            path: path.clone(),
            source,
        })?;
        Ok((cloud, dropped))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud_io::write_kitti_bin;
    use nalgebra::Vector3;

    type Result<T> = std::result::Result<T, Box<dyn std::error::Error>>;

    fn write_seq(dir: &Path, poses: &[Isometry3<f64>], pts: &[Point3<f64>]) -> Result<()> {
        std::fs::create_dir_all(dir.join("velodyne"))?;
        let mut lines = String::new();
        for (k, pose) in poses.iter().enumerate() {
            // Each scan sees the same world points in its own sensor frame.
            let local: Vec<Point3<f64>> = pts.iter().map(|p| pose.inverse() * p).collect();
            write_kitti_bin(
                &dir.join(format!("velodyne/{k:06}.bin")),
                &Cloud::new(local)?,
            )?;
            let m = pose.to_homogeneous();
            let v: Vec<String> = (0..3)
                .flat_map(|r| (0..4).map(move |c| format!("{:.12e}", m[(r, c)])))
                .collect();
            lines.push_str(&v.join(" "));
            lines.push('\n');
        }
        std::fs::write(dir.join("poses.txt"), lines)?;
        Ok(())
    }

    #[test]
    fn submaps_are_in_the_anchor_frame() -> Result<()> {
        let dir = tempfile::tempdir()?;
        let poses: Vec<Isometry3<f64>> = (0..7)
            .map(|k| {
                Isometry3::new(
                    Vector3::new(k as f64 * 2.0, 0.5 * k as f64, 0.0),
                    Vector3::z() * 0.1 * k as f64,
                )
            })
            .collect();
        let world = vec![Point3::new(5.0, 1.0, 0.5), Point3::new(-3.0, 4.0, 1.0)];
        write_seq(dir.path(), &poses, &world)?;
        let seq = KittiSequence::open(dir.path())?;
        assert_eq!(seq.len(), 7);
        assert!(seq.times_s.is_none());
        let cfg = SequenceSubmapConfig {
            scans_per_submap: 3,
            stride: 2,
            anchor: SubmapAnchor::Middle,
        };
        let plans = seq.submaps(&cfg)?;
        assert_eq!(
            plans
                .iter()
                .map(|p| (p.start, p.anchor))
                .collect::<Vec<_>>(),
            vec![(0, 1), (2, 3), (4, 5)]
        );
        for plan in &plans {
            let cloud = seq.build_submap(plan)?;
            assert_eq!(cloud.len(), 3 * world.len());
            let expect: Vec<Point3<f64>> = world
                .iter()
                .map(|p| poses[plan.anchor].inverse() * p)
                .collect();
            for (i, p) in cloud.points().iter().enumerate() {
                // float32 scans: about 1e-6 relative.
                assert!(
                    (p - expect[i % world.len()]).norm() < 1e-4,
                    "{p} vs {}",
                    expect[i % 2]
                );
            }
        }
        Ok(())
    }

    #[test]
    fn submap_hygiene_ranges_from_each_scans_own_sensor() -> Result<()> {
        let dir = tempfile::tempdir()?;
        // The sensor moves 10 m along x per scan; two world points.
        let poses: Vec<Isometry3<f64>> = (0..3)
            .map(|k| Isometry3::translation(10.0 * k as f64, 0.0, 0.0))
            .collect();
        let world = vec![Point3::new(1.0, 0.0, 0.0), Point3::new(21.0, 0.0, 0.0)];
        write_seq(dir.path(), &poses, &world)?;
        let seq = KittiSequence::open(dir.path())?;
        let plan = &seq.submaps(&SequenceSubmapConfig {
            scans_per_submap: 3,
            stride: 3,
            anchor: SubmapAnchor::First,
        })?[0];
        // Ranges from the sensors at x = 0, 10, 20: point 1 at 1, 9, 19; point 2 at 21, 11, 1.
        // Within 15 m: scan 0 keeps point 1, scan 1 both, scan 2 point 2.
        let hygiene = CloudHygiene {
            max_range_m: Some(15.0),
            ..CloudHygiene::default()
        };
        let (cloud, report) = seq.build_submap_with(plan, &hygiene)?;
        assert_eq!(cloud.len(), 4);
        assert_eq!(report.beyond_range, 2);
        let mut xs: Vec<f64> = cloud.points().iter().map(|p| p.x).collect();
        xs.sort_by(f64::total_cmp);
        for (x, want) in xs.iter().zip([1.0, 1.0, 21.0, 21.0]) {
            assert!((x - want).abs() < 1e-4, "{xs:?}");
        }
        // Without hygiene, the same six points as build_submap.
        let (all, none) = seq.build_submap_with(plan, &CloudHygiene::default())?;
        assert_eq!((all.len(), none.dropped()), (6, 0));
        assert_eq!(all.points(), seq.build_submap(plan)?.points());
        // A scan left empty is an error naming it.
        let tight = CloudHygiene {
            max_range_m: Some(0.5),
            ..CloudHygiene::default()
        };
        let e = seq.build_submap_with(plan, &tight).unwrap_err().to_string();
        assert!(e.contains("000000.bin"), "{e}");
        Ok(())
    }

    #[test]
    fn bad_sequences_are_errors_naming_the_file() -> Result<()> {
        let dir = tempfile::tempdir()?;
        let missing = KittiSequence::open(&dir.path().join("nope"))
            .unwrap_err()
            .to_string();
        assert!(missing.contains("no such sequence directory"), "{missing}");
        let poses = vec![Isometry3::identity(); 2];
        write_seq(dir.path(), &poses, &[Point3::new(1.0, 2.0, 3.0)])?;
        std::fs::write(dir.path().join("poses.txt"), "1 0 0 0 0 1 0 0 0 0 1 0\n")?;
        let e = KittiSequence::open(dir.path()).unwrap_err().to_string();
        assert!(
            e.contains("poses.txt") && e.contains("1 poses for 2 scans"),
            "{e}"
        );
        std::fs::write(
            dir.path().join("poses.txt"),
            "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 x\n",
        )?;
        let e = KittiSequence::open(dir.path()).unwrap_err().to_string();
        assert!(e.contains("poses.txt:2"), "{e}");
        std::fs::write(
            dir.path().join("poses.txt"),
            "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1 0\n",
        )?;
        std::fs::write(dir.path().join("times.txt"), "0.0\n")?;
        let e = KittiSequence::open(dir.path()).unwrap_err().to_string();
        assert!(e.contains("1 times for 2 scans"), "{e}");
        Ok(())
    }
}
