//! Dense submaps in metres from a raw RobotCar run, written in the benchmark layout.
//!
//! Per scan `t` (from `lms_front.timestamps`): the INS pose `P(t)` interpolated from
//! `gps/ins.csv`, and the lidar pose `P(t) * G` with `G = SE3(ins)^-1 * SE3(lms_front)`. Scans
//! closer than `min_scan_spacing_m` AND less rotated than `min_scan_rotation_deg` from the last kept
//! scan are dropped (the vehicle stands still). Within each chunk, a submap starts at a scan `s`
//! and takes the scans up to the first one `submap_length_m` (20 m) or farther from `s` (2-D INS
//! positions); the next submap starts at the first scan more than `training_stride_m` (10 m) from
//! `s` for the training set, right after the last scan for the (disjoint) test set. The points are
//! taken to the INS frame of the first scan, the ground plane is removed (RANSAC, 0.5 m), and a
//! submap with fewer than `min_points` points left is discarded (recorded as skipped).
//!
//! Output: a float64 `x, y, z` `.bin` per submap, in metres, in the axes of the first scan's INS
//! frame and centred on the centroid of the kept points; the CSV row has the first scan's
//! timestamp and the centroid's UTM northing and easting, as the official `generate_submaps.m`.

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Point3};
use ndt_core::Cloud;
use ndt_places::{Position, Timestamp};
use rayon::prelude::*;

use super::extrinsics::Extrinsics;
use super::ins::read_ins_csv;
use super::lms::{ScanStamp, read_scan, read_timestamps};
use super::se3::{StampedPose, interpolate_pose};
use crate::DataError;
use crate::ground::{GroundConfig, remove_ground};
use crate::oxford::layout::{BenchmarkLayout, SubmapSet, write_locations_csv};
use crate::oxford::report::{BadInput, Skipped, apply_policy};

/// Configuration of the dense submaps (official `generate_submaps.m` values as defaults).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct DenseSubmapConfig {
    /// Trajectory length covered by a submap, metres (20).
    pub submap_length_m: f64,
    /// Distance between training submap starts, metres (10: 50 % overlap).
    pub training_stride_m: f64,
    /// A scan closer than this to the last kept one (and less rotated than
    /// `min_scan_rotation_deg`) is dropped, metres (0.025).
    pub min_scan_spacing_m: f64,
    /// See `min_scan_spacing_m`, degrees (30).
    pub min_scan_rotation_deg: f64,
    /// Scans dropped at the start of the first chunk (5000: the car park).
    pub skip_first_scans: usize,
    /// Scans dropped at the end of the last chunk (1000).
    pub skip_last_scans: usize,
    /// Submaps with fewer points after ground removal are discarded (4096).
    pub min_points: usize,
    /// Ground-plane removal.
    pub ground: GroundConfig,
}

impl Default for DenseSubmapConfig {
    fn default() -> Self {
        Self {
            submap_length_m: 20.0,
            training_stride_m: 10.0,
            min_scan_spacing_m: 0.025,
            min_scan_rotation_deg: 30.0,
            skip_first_scans: 5000,
            skip_last_scans: 1000,
            min_points: 4096,
            ground: GroundConfig::default(),
        }
    }
}

/// One dense submap.
#[derive(Debug, Clone, PartialEq)]
pub struct DenseSubmap {
    /// UNIX microseconds of its first scan (the file stem).
    pub timestamp: Timestamp,
    /// UTM position of the centroid.
    pub position: Position,
    /// Points in metres: axes of the first scan's INS frame, origin at the centroid.
    pub points: Cloud,
}

/// A raw RobotCar run folder (`lms_front/`, `lms_front.timestamps`, `gps/ins.csv`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawRun {
    /// The run folder.
    pub dir: PathBuf,
}

/// A submap, or the reason it was discarded (too few points), or a bad input.
type BuiltSubmap = Result<Result<DenseSubmap, String>, DataError>;

struct PosedScan {
    stamp: ScanStamp,
    world_from_ins: Isometry3<f64>,
}

impl RawRun {
    /// The run at `dir`.
    pub fn new(dir: impl Into<PathBuf>) -> Self {
        Self { dir: dir.into() }
    }

    /// `lms_front.timestamps`.
    pub fn timestamps_path(&self) -> PathBuf {
        self.dir.join("lms_front.timestamps")
    }

    /// `gps/ins.csv`.
    pub fn ins_path(&self) -> PathBuf {
        self.dir.join("gps").join("ins.csv")
    }

    /// `lms_front/<timestamp>.bin`.
    pub fn scan_path(&self, timestamp: i64) -> PathBuf {
        self.dir.join("lms_front").join(format!("{timestamp}.bin"))
    }

    /// The kept scans with their INS poses. A scan the INS does not cover is an error naming the
    /// timestamps file and line (or skipped under [`BadInput::Skip`]).
    fn posed_scans(
        &self,
        config: &DenseSubmapConfig,
        policy: BadInput,
        skipped: &mut Vec<Skipped>,
    ) -> Result<Vec<PosedScan>, DataError> {
        let stamps_path = self.timestamps_path();
        let mut stamps = read_timestamps(&stamps_path)?;
        let ins_path = self.ins_path();
        let ins: Vec<StampedPose> = read_ins_csv(&ins_path)?;
        let n_scans = stamps.len();
        if let (Some(first), Some(last)) = (stamps.first().copied(), stamps.last().copied()) {
            let n_first = stamps.iter().take_while(|s| s.chunk == first.chunk).count();
            let n_last = stamps
                .iter()
                .rev()
                .take_while(|s| s.chunk == last.chunk)
                .count();
            let drop_end = config.skip_last_scans.min(n_last);
            stamps.truncate(stamps.len() - drop_end);
            let drop_start = config.skip_first_scans.min(n_first).min(stamps.len());
            stamps.drain(..drop_start);
        }
        if stamps.is_empty() {
            return Err(DataError::Dataset {
                path: self.dir.clone(),
                message: format!(
                    "{n_scans} scans in {}, all dropped by skip_first_scans = {} and \
                     skip_last_scans = {} (scans skipped at the start of the first chunk and the \
                     end of the last): no submap can be built; lower them, e.g. --dense-config \
                     '{{\"skip_first_scans\": 0, \"skip_last_scans\": 0}}'",
                    stamps_path.display(),
                    config.skip_first_scans,
                    config.skip_last_scans
                ),
            });
        }
        let (t0, t1) = (ins[0].timestamp, ins[ins.len() - 1].timestamp);
        let max_rot = config.min_scan_rotation_deg.to_radians();
        let mut kept: Vec<PosedScan> = Vec::new();
        for stamp in stamps {
            let pose = interpolate_pose(&ins, stamp.timestamp).ok_or_else(|| DataError::Line {
                path: stamps_path.clone(),
                line: stamp.line,
                message: format!(
                    "scan {} is not covered by {} (poses from {t0} to {t1})",
                    stamp.timestamp,
                    ins_path.display()
                ),
            });
            let Some(pose) = apply_policy(policy, &stamps_path, pose, skipped)? else {
                continue;
            };
            if let Some(prev) = kept.last().filter(|p| p.stamp.chunk == stamp.chunk) {
                let d = planar_distance(&prev.world_from_ins, &pose);
                let rot = prev.world_from_ins.rotation.angle_to(&pose.rotation);
                if d < config.min_scan_spacing_m && rot < max_rot {
                    continue;
                }
            }
            kept.push(PosedScan {
                stamp,
                world_from_ins: pose,
            });
        }
        Ok(kept)
    }

    /// Builds the dense submaps of one set. Bad scans (missing, not a whole number of points)
    /// are errors, or under [`BadInput::Skip`] their submap is skipped; submaps with too few
    /// points are always skipped with the reason.
    pub fn dense_submaps(
        &self,
        set: SubmapSet,
        extrinsics: &Extrinsics,
        config: &DenseSubmapConfig,
        policy: BadInput,
        skipped: &mut Vec<Skipped>,
    ) -> Result<Vec<DenseSubmap>, DataError> {
        let scans = self.posed_scans(config, policy, skipped)?;
        let segments = segments(&scans, set, config);
        let ins_from_lidar = extrinsics.ins_from_lms_front();
        let built: Vec<(PathBuf, BuiltSubmap)> = segments
            .par_iter()
            .map(|seg| {
                let first = &scans[seg.start];
                let file = self.scan_path(first.stamp.timestamp);
                (
                    file,
                    self.build_one(&scans[seg.clone()], ins_from_lidar, config),
                )
            })
            .collect();
        let mut out = Vec::new();
        for (file, result) in built {
            match apply_policy(policy, &file, result, skipped)? {
                Some(Ok(submap)) => out.push(submap),
                Some(Err(reason)) => skipped.push(Skipped {
                    file,
                    line: None,
                    reason,
                }),
                None => {}
            }
        }
        Ok(out)
    }

    /// One submap from its scans; `Ok(Err(reason))` if discarded for too few points.
    fn build_one(
        &self,
        scans: &[PosedScan],
        ins_from_lidar: Isometry3<f64>,
        config: &DenseSubmapConfig,
    ) -> BuiltSubmap {
        let origin = scans[0].world_from_ins;
        let submap_from_world = origin.inverse();
        let mut points = Vec::new();
        for scan in scans {
            let submap_from_lidar = submap_from_world * scan.world_from_ins * ins_from_lidar;
            for [x, y] in read_scan(&self.scan_path(scan.stamp.timestamp))? {
                points.push(submap_from_lidar * Point3::new(x, y, 0.0));
            }
        }
        let timestamp = scans[0].stamp.timestamp;
        let kept = remove_ground(&points, &config.ground, timestamp as u64);
        if kept.len() < config.min_points || kept.is_empty() {
            return Ok(Err(format!(
                "submap {timestamp}: {} points after ground removal, fewer than {}",
                kept.len(),
                config.min_points
            )));
        }
        let centroid = kept
            .iter()
            .fold(nalgebra::Vector3::zeros(), |a, p| a + p.coords)
            / kept.len() as f64;
        let centroid_world = origin * Point3::from(centroid);
        let centred: Vec<Point3<f64>> = kept
            .iter()
            .map(|p| Point3::from(p.coords - centroid))
            .collect();
        let points = Cloud::new(centred).map_err(|source| DataError::InvalidCloud {
            path: self.scan_path(timestamp),
            source,
        })?;
        Ok(Ok(DenseSubmap {
            timestamp: Timestamp::from_micros(timestamp),
            position: Position::new(centroid_world.x, centroid_world.y),
            points,
        }))
    }
}

fn planar_distance(a: &Isometry3<f64>, b: &Isometry3<f64>) -> f64 {
    let d = a.translation.vector - b.translation.vector;
    d.x.hypot(d.y)
}

/// Index ranges of the submaps over the kept scans (never across a chunk boundary).
fn segments(
    scans: &[PosedScan],
    set: SubmapSet,
    config: &DenseSubmapConfig,
) -> Vec<std::ops::Range<usize>> {
    let mut out = Vec::new();
    let mut chunk_start = 0;
    while chunk_start < scans.len() {
        let chunk = scans[chunk_start].stamp.chunk;
        let chunk_end = chunk_start
            + scans[chunk_start..]
                .iter()
                .take_while(|s| s.stamp.chunk == chunk)
                .count();
        let mut s = chunk_start;
        while s < chunk_end {
            let from_start =
                |k: usize| planar_distance(&scans[s].world_from_ins, &scans[k].world_from_ins);
            let Some(e) = (s + 1..chunk_end).find(|&k| from_start(k) >= config.submap_length_m)
            else {
                break;
            };
            out.push(s..e + 1);
            s = match set {
                SubmapSet::Training => (s + 1..=e)
                    .find(|&k| from_start(k) > config.training_stride_m)
                    .unwrap_or(e + 1),
                SubmapSet::Test => e + 1,
            };
        }
        chunk_start = chunk_end;
    }
    out
}

/// Builds both sets of every run of a raw RobotCar root and writes them in the benchmark layout
/// under `out` (`out/oxford/<run>/pointcloud_20m_10overlap/<ts>.bin` + CSV, and the same for
/// `pointcloud_20m`). Clouds are written before the CSV, each atomically, so a CSV only names
/// files that exist. Returns the number of submaps written per run and set.
pub fn write_dense_layout(
    raw_root: &Path,
    runs: &[String],
    out: &BenchmarkLayout,
    extrinsics: &Extrinsics,
    config: &DenseSubmapConfig,
    policy: BadInput,
    skipped: &mut Vec<Skipped>,
) -> Result<Vec<(String, SubmapSet, usize)>, DataError> {
    let mut counts = Vec::new();
    for run in runs {
        let raw = RawRun::new(raw_root.join(run));
        for set in [SubmapSet::Training, SubmapSet::Test] {
            let submaps = raw.dense_submaps(set, extrinsics, config, policy, skipped)?;
            submaps.par_iter().try_for_each(|m| {
                crate::cloud_io::write_pointnetvlad_bin(
                    &out.submap_path(run, set, m.timestamp),
                    &m.points,
                )
            })?;
            let rows: Vec<(i64, f64, f64)> = submaps
                .iter()
                .map(|m| {
                    (
                        m.timestamp.as_micros(),
                        m.position.northing_m,
                        m.position.easting_m,
                    )
                })
                .collect();
            write_locations_csv(&out.csv_path(run, set), &rows)?;
            counts.push((run.clone(), set, submaps.len()));
        }
    }
    Ok(counts)
}

/// The run folders of a raw RobotCar root (those with `lms_front.timestamps`), sorted.
pub fn list_raw_runs(raw_root: &Path) -> Result<Vec<String>, DataError> {
    let io = |source| DataError::Io {
        path: raw_root.to_path_buf(),
        source,
    };
    let mut runs = Vec::new();
    for entry in std::fs::read_dir(raw_root).map_err(io)? {
        let entry = entry.map_err(io)?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if !name.starts_with('.') && entry.path().join("lms_front.timestamps").is_file() {
            runs.push(name);
        }
    }
    runs.sort();
    Ok(runs)
}
