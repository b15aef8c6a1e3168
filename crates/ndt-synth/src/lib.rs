//! The synthetic city benchmark in the Oxford layout: a deterministic procedural city, a vehicle
//! driving a fixed route on many dates, a simulated LMS-151 push-broom (or 32-beam spinning)
//! lidar, INS noise and drift, and writers for the raw RobotCar-style runs, the PointNetVLAD
//! benchmark layout and dense metric submaps.
//!
//! Output tree under `out/` (every part optional, see [`Outputs`]):
//! ```text
//! synth_config.json                          the config used (reproducible)
//! raw/extrinsics/{lms_front,lms_rear,ins}.txt
//! raw/<run>/lms_front/<us>.bin               float64 (x, y, reflectance) valid returns only
//! raw/<run>/lms_front.timestamps             "<us> 1"
//! raw/<run>/gps/ins.csv                      RobotCar header, NED, radians
//! benchmark_datasets/oxford/<run>/pointcloud_20m_10overlap/<us>.bin  + pointcloud_locations_20m_10overlap.csv
//! benchmark_datasets/oxford/<run>/pointcloud_20m/<us>.bin            + pointcloud_locations_20m.csv
//! dense/oxford/<run>/...                     same layout, float64 xyz metres (first scan's INS axes, centroid origin)
//! kitti/sequences/<NN>/{velodyne/<6 digits>.bin, poses.txt, times.txt}   (--lidar velodyne32)
//! ```
//! Determinism: every random stream is derived from `(seed, domain, run, scan or submap)`, so the
//! same config gives byte-identical files whatever the thread count.
//!
//! ```no_run
//! use ndt_synth::{SynthConfig, generate};
//! let cfg = SynthConfig::tiny(7);
//! let summary = generate(&cfg, std::path::Path::new("/tmp/synth"), &|_| {})?;
//! println!("{} training submaps", summary.train_submaps());
//! # Ok::<(), ndt_synth::SynthError>(())
//! ```
//!
//! Built on `ndt-data` (the benchmark layout, cloud writers, the one ground removal) and used by
//! `ndt synth` / `cargo xtask prepare-synthetic` and the demo; nothing below it depends on it.

// The README's example runs as a doc test, so it cannot rot.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
struct ReadmeDoctest;

pub mod baseline;
mod city;
mod config;
mod error;
#[cfg(feature = "figure")]
mod figure;
mod ins;
mod rng;
mod runs;
mod scene;
mod sensors;
mod submaps;
mod writers;

use std::path::{Path, PathBuf};
use std::time::Instant;

use nalgebra::{Isometry3, Point3, UnitQuaternion, Vector3};
use rayon::prelude::*;

pub use city::{City, ORIGIN_NE, Polyline};
pub use config::{
    CityConfig, GridConfig, InsConfig, LidarKind, Output, Outputs, Preset, RouteConfig, RunsConfig,
    SensorConfig, SubmapConfig, SynthConfig,
};
#[cfg(feature = "figure")]
pub use figure::render_figure;
pub use ins::{INS_XYZRPY, InsSample, LMS_REAR_XYZRPY, interpolate, se3};
pub use runs::{RunPlan, VEHICLE_ORIGIN_HEIGHT_M, civil_from_days, days_from_civil, plan_runs};
pub use sensors::VELODYNE_XYZRPY;
pub use submaps::{Segment, normalise, search_voxel_size, segments, voxel_average};
pub use writers::INS_CSV_HEADER;

pub use error::SynthError;
use ndt_data::oxford::SubmapSet;
use rng::Domain;
use scene::{Material, Scene};

/// A progress report: `done` of `total` units of `stage` in run `run` of `n_runs`.
#[derive(Debug, Clone, Copy)]
pub struct Progress {
    /// Run index.
    pub run: usize,
    /// Number of runs.
    pub n_runs: usize,
    /// `"scans"` or `"submaps"`.
    pub stage: &'static str,
    /// Units done.
    pub done: usize,
    /// Units in the stage.
    pub total: usize,
}

/// What one run produced.
#[derive(Debug, Clone, PartialEq)]
pub struct RunSummary {
    /// Folder name.
    pub name: String,
    /// Scans simulated.
    pub scans: usize,
    /// Points returned (all scans).
    pub points: usize,
    /// Training-set submaps written.
    pub train_submaps: usize,
    /// Test-set submaps written.
    pub test_submaps: usize,
    /// Segments dropped for having fewer than `n_points` points after ground removal.
    pub dropped: usize,
    /// Whether the run took the detour variant.
    pub detour: bool,
    /// Arc length driven, metres.
    pub driven_m: f64,
}

/// What [`generate`] produced.
#[derive(Debug, Clone, PartialEq)]
pub struct Summary {
    /// Per run, in date order.
    pub runs: Vec<RunSummary>,
    /// Primitives in the static city.
    pub city_primitives: usize,
    /// Main route length, metres.
    pub route_m: f64,
    /// Wall-clock seconds.
    pub seconds: f64,
}

impl Summary {
    /// Training-set submaps over all runs.
    pub fn train_submaps(&self) -> usize {
        self.runs.iter().map(|r| r.train_submaps).sum()
    }
    /// Test-set submaps over all runs.
    pub fn test_submaps(&self) -> usize {
        self.runs.iter().map(|r| r.test_submaps).sum()
    }
    /// Scans over all runs.
    pub fn scans(&self) -> usize {
        self.runs.iter().map(|r| r.scans).sum()
    }
}

/// One accumulated submap before writing (exposed for the figure and tests).
#[derive(Debug, Clone)]
pub struct BuiltSubmap {
    /// UNIX microseconds of the first scan.
    pub timestamp_us: i64,
    /// Centroid of the ground-removed points, UTM-like `[northing, easting]`.
    pub centroid_ne: [f64; 2],
    /// The same centroid in the local NED frame `[north, east, down]` (origin [`ORIGIN_NE`]).
    pub centroid_local_m: [f64; 3],
    /// Points after ground removal (before any downsampling).
    pub n_ground_removed: usize,
    /// Rotation from the submap frame (the first scan's INS axes) to the local NED frame.
    pub world_from_submap_rotation: UnitQuaternion<f64>,
    /// Ground-removed points in metres: axes of the first scan's INS frame, origin at the
    /// centroid (downsampled by `dense_voxel_m`).
    pub dense_m: Vec<Point3<f64>>,
    /// The 4096 normalised points.
    pub normalised: Vec<Point3<f64>>,
}

/// A run's simulated data: scan times, world points per scan (local NED, from the noisy INS, as
/// consumers would rebuild them) and cumulative INS distance.
struct RunScans {
    stamps_us: Vec<i64>,
    /// Rotation of the noisy `world_from_ins` at each scan.
    ins_rotation: Vec<UnitQuaternion<f64>>,
    world: Vec<Vec<[f32; 3]>>,
    dist_m: Vec<f64>,
    points: usize,
}

/// A simulated run: its scans, its noisy INS samples and the true sensor poses per scan.
type SimulatedRun = (RunScans, Vec<InsSample>, Vec<Isometry3<f64>>);
/// One simulated scan: timestamp, world points (f32, local NED) and the true sensor pose.
type ScanResult = Result<(i64, Vec<[f32; 3]>, Isometry3<f64>), SynthError>;
/// One submap's CSV row, or None when it was dropped.
type RowResult = Result<Option<(i64, f64, f64)>, SynthError>;

fn io_dir(path: &Path) -> impl FnOnce(std::io::Error) -> SynthError + '_ {
    move |source| SynthError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// The scene of one run: the static primitives present in the run (foliage scaled by season)
/// plus the run's parked cars.
fn run_scene(city: &City, plan: &RunPlan, objects: &runs::RunObjects) -> Scene {
    let mut prims: Vec<scene::Prim> = city
        .prims
        .iter()
        .filter(|(_, pres)| pres.in_run(plan.index))
        .map(|(p, _)| {
            let mut p = *p;
            if p.material == Material::Foliage {
                p.hit_prob *= plan.foliage;
            }
            p
        })
        .collect();
    prims.extend(objects.parked.iter().copied());
    Scene::new(prims, 4.0)
}

/// Simulates every scan of a run (rayon over scans) and writes the raw output if asked.
fn simulate_run(
    cfg: &SynthConfig,
    city: &City,
    plan: &RunPlan,
    out: &Path,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<SimulatedRun, SynthError> {
    let route = &city.routes[plan.variant];
    let motion = runs::simulate(cfg, plan, route);
    let ins = ins::ins_samples(cfg, plan, &motion, route);
    let objects = runs::RunObjects::new(cfg, city, plan);
    let scene = run_scene(city, plan, &objects);
    let velodyne = cfg.sensor.lidar == LidarKind::Velodyne32;
    let rate = if velodyne {
        cfg.sensor.velodyne_rate_hz
    } else {
        cfg.sensor.lms_rate_hz
    };
    let n_scans = (motion.duration_s() * rate).floor() as usize;
    let ext = if velodyne {
        se3(&VELODYNE_XYZRPY)
    } else {
        se3(&cfg.sensor.lms_front_xyzrpy)
    };
    let ins_from_sensor = se3(&INS_XYZRPY).inverse() * ext;
    let run_dir = out.join("raw").join(&plan.name);
    let kitti_dir = out
        .join("kitti")
        .join("sequences")
        .join(format!("{:02}", plan.index));
    let done = std::sync::atomic::AtomicUsize::new(0);
    let results: Vec<ScanResult> = (0..n_scans)
        .into_par_iter()
        .map(|k| {
            let t_s = k as f64 / rate;
            let t_us = plan.start_us + (t_s * 1e6).round() as i64;
            let vehicle = motion.vehicle_pose(route, t_s);
            let sensor = vehicle * ext;
            let s_now = motion.s_at(t_s);
            let dynamic = objects.dynamic_at(route, t_s, s_now, cfg.sensor.max_range_m + 10.0);
            let key = rng::key(cfg.seed, Domain::Scan, plan.index as u64, k as u64);
            let mut r = rng::stream(cfg.seed, Domain::Scan, plan.index as u64, k as u64);
            let world_from_sensor = interpolate(&ins, t_us) * ins_from_sensor;
            let world: Vec<[f32; 3]> = if velodyne {
                let pts =
                    sensors::velodyne_scan(&scene, &dynamic, &sensor, &cfg.sensor, key, &mut r);
                if cfg.outputs.raw {
                    writers::write_kitti_scan(
                        &kitti_dir.join("velodyne").join(format!("{k:06}.bin")),
                        &pts,
                    )?;
                }
                let crop2 = cfg.submaps.velodyne_crop_m * cfg.submaps.velodyne_crop_m;
                pts.iter()
                    .filter(|p| p[0] * p[0] + p[1] * p[1] + p[2] * p[2] <= crop2 as f32)
                    .map(|p| {
                        let w =
                            world_from_sensor * Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
                        [w.x as f32, w.y as f32, w.z as f32]
                    })
                    .collect()
            } else {
                let pts = sensors::lms_scan(&scene, &dynamic, &sensor, &cfg.sensor, key, &mut r);
                if cfg.outputs.raw {
                    ndt_data::cloud_io::write_f64_bin(
                        &run_dir.join("lms_front").join(format!("{t_us}.bin")),
                        pts.iter().flatten().copied(),
                    )?;
                }
                pts.iter()
                    .map(|p| {
                        let w = world_from_sensor * Point3::new(p[0], p[1], 0.0);
                        [w.x as f32, w.y as f32, w.z as f32]
                    })
                    .collect()
            };
            let d = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            if d.is_multiple_of(500) || d == n_scans {
                progress(Progress {
                    run: plan.index,
                    n_runs: cfg.runs.n_runs,
                    stage: "scans",
                    done: d,
                    total: n_scans,
                });
            }
            Ok((t_us, world, sensor))
        })
        .collect();
    let mut stamps_us = Vec::with_capacity(n_scans);
    let mut world = Vec::with_capacity(n_scans);
    let mut true_sensor = Vec::with_capacity(n_scans);
    for r in results {
        let (t, w, s) = r?;
        stamps_us.push(t);
        world.push(w);
        true_sensor.push(s);
    }
    let mut dist_m = Vec::with_capacity(n_scans);
    let mut ins_rotation = Vec::with_capacity(n_scans);
    let mut acc = 0.0;
    let mut prev: Option<Vector3<f64>> = None;
    for &t in &stamps_us {
        let pose = interpolate(&ins, t);
        ins_rotation.push(pose.rotation);
        let p = pose.translation.vector;
        if let Some(q) = prev {
            acc += (p.x - q.x).hypot(p.y - q.y);
        }
        prev = Some(p);
        dist_m.push(acc);
    }
    let points = world.iter().map(Vec::len).sum();
    Ok((
        RunScans {
            stamps_us,
            ins_rotation,
            world,
            dist_m,
            points,
        },
        ins,
        true_sensor,
    ))
}

/// Builds one submap from the scans of `seg` (None if too few points after ground removal).
fn build_submap(
    cfg: &SynthConfig,
    scans: &RunScans,
    seg: Segment,
    r: &mut rand_chacha::ChaCha8Rng,
) -> Option<BuiltSubmap> {
    let pts: Vec<Point3<f64>> = scans.world[seg.first..seg.end]
        .iter()
        .flatten()
        .map(|p| Point3::new(p[0] as f64, p[1] as f64, p[2] as f64))
        .collect();
    let kept = ndt_data::ground::remove_ground_with(&pts, &cfg.submaps.ground(), r);
    if kept.len() < cfg.submaps.n_points {
        return None;
    }
    let c = kept.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / kept.len() as f64;
    // Axes of the first scan's INS frame, origin at the centroid (as generate_submaps.m).
    let rotation = scans.ins_rotation[seg.first];
    let inv = rotation.inverse();
    let centred: Vec<Point3<f64>> = kept
        .iter()
        .map(|p| Point3::from(inv * (p.coords - c)))
        .collect();
    let normalised = normalise(&centred, &cfg.submaps, r);
    let dense_m = if cfg.submaps.dense_voxel_m > 0.0 {
        voxel_average(&centred, cfg.submaps.dense_voxel_m)
    } else {
        centred
    };
    Some(BuiltSubmap {
        timestamp_us: scans.stamps_us[seg.first],
        centroid_ne: [c.x + ORIGIN_NE[0], c.y + ORIGIN_NE[1]],
        centroid_local_m: [c.x, c.y, c.z],
        world_from_submap_rotation: rotation,
        n_ground_removed: kept.len(),
        dense_m,
        normalised,
    })
}

/// Builds and writes one submap set (training or test) of a run; returns (written, dropped).
fn write_set(
    cfg: &SynthConfig,
    plan: &RunPlan,
    scans: &RunScans,
    out: &Path,
    train: bool,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<(usize, usize), SynthError> {
    let sc = &cfg.submaps;
    let spacing = if train {
        sc.train_spacing_m
    } else {
        sc.test_spacing_m
    };
    let set = if train {
        SubmapSet::Training
    } else {
        SubmapSet::Test
    };
    let (dir, csv) = (set.cloud_dir(), set.csv_name());
    let segs = segments(&scans.dist_m, sc.length_m, spacing);
    let bench = out
        .join("benchmark_datasets")
        .join("oxford")
        .join(&plan.name);
    let dense = out.join("dense").join("oxford").join(&plan.name);
    let done = std::sync::atomic::AtomicUsize::new(0);
    let rows: Vec<RowResult> = segs
        .par_iter()
        .enumerate()
        .map(|(i, &seg)| {
            let mut r = rng::stream(
                cfg.seed,
                Domain::Submap,
                plan.index as u64,
                (i as u64) << 1 | train as u64,
            );
            let built = build_submap(cfg, scans, seg, &mut r);
            let d = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            if d.is_multiple_of(50) || d == segs.len() {
                progress(Progress {
                    run: plan.index,
                    n_runs: cfg.runs.n_runs,
                    stage: "submaps",
                    done: d,
                    total: segs.len(),
                });
            }
            let Some(b) = built else { return Ok(None) };
            let name = format!("{}.bin", b.timestamp_us);
            if cfg.outputs.benchmark {
                writers::write_points_f64(&bench.join(dir).join(&name), &b.normalised)?;
            }
            if cfg.outputs.dense {
                writers::write_points_f64(&dense.join(dir).join(&name), &b.dense_m)?;
            }
            Ok(Some((b.timestamp_us, b.centroid_ne[0], b.centroid_ne[1])))
        })
        .collect();
    let mut kept = Vec::new();
    let mut dropped = 0;
    for r in rows {
        match r? {
            Some(row) => kept.push(row),
            None => dropped += 1,
        }
    }
    if cfg.outputs.benchmark {
        ndt_data::oxford::write_locations_csv(&bench.join(csv), &kept)?;
    }
    if cfg.outputs.dense {
        ndt_data::oxford::write_locations_csv(&dense.join(csv), &kept)?;
    }
    Ok((kept.len(), dropped))
}

/// Generates the benchmark of `cfg` under `out` (created if missing). Deterministic in `cfg`.
pub fn generate(
    cfg: &SynthConfig,
    out: &Path,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<Summary, SynthError> {
    let t0 = Instant::now();
    cfg.validate()?;
    std::fs::create_dir_all(out).map_err(io_dir(out))?;
    let json = serde_json::to_vec_pretty(cfg)
        .map_err(|e| SynthError::Config(format!("serialising config: {e}")))?;
    ndt_fs::write(&out.join("synth_config.json"), &json)?;
    let city = City::generate(cfg);
    let plans = plan_runs(cfg, &city)?;
    let velodyne = cfg.sensor.lidar == LidarKind::Velodyne32;
    if cfg.outputs.raw && !velodyne {
        let ext = out.join("raw").join("extrinsics");
        writers::write_extrinsics(&ext.join("lms_front.txt"), &cfg.sensor.lms_front_xyzrpy)?;
        writers::write_extrinsics(&ext.join("lms_rear.txt"), &LMS_REAR_XYZRPY)?;
        writers::write_extrinsics(&ext.join("ins.txt"), &INS_XYZRPY)?;
    }
    let mut summaries = Vec::with_capacity(plans.len());
    for plan in &plans {
        let (scans, ins, true_sensor) = simulate_run(cfg, &city, plan, out, progress)?;
        if cfg.outputs.raw && !velodyne {
            let run_dir = out.join("raw").join(&plan.name);
            writers::write_timestamps(&run_dir.join("lms_front.timestamps"), &scans.stamps_us)?;
            writers::write_ins_csv(&run_dir.join("gps").join("ins.csv"), &ins)?;
        }
        if cfg.outputs.raw && velodyne {
            let dir = out
                .join("kitti")
                .join("sequences")
                .join(format!("{:02}", plan.index));
            let first = true_sensor
                .first()
                .copied()
                .unwrap_or_else(Isometry3::identity)
                .inverse();
            let poses: Vec<Isometry3<f64>> = true_sensor.iter().map(|p| first * p).collect();
            writers::write_kitti_poses(&dir.join("poses.txt"), &poses)?;
            let t0_us = scans.stamps_us.first().copied().unwrap_or(0);
            let times: Vec<f64> = scans
                .stamps_us
                .iter()
                .map(|t| (t - t0_us) as f64 * 1e-6)
                .collect();
            writers::write_kitti_times(&dir.join("times.txt"), &times)?;
        }
        let (mut train, mut test, mut dropped) = (0, 0, 0);
        if cfg.outputs.benchmark || cfg.outputs.dense {
            let (a, b) = write_set(cfg, plan, &scans, out, true, progress)?;
            let (c, d) = write_set(cfg, plan, &scans, out, false, progress)?;
            (train, test, dropped) = (a, c, b + d);
        }
        summaries.push(RunSummary {
            name: plan.name.clone(),
            scans: scans.stamps_us.len(),
            points: scans.points,
            train_submaps: train,
            test_submaps: test,
            dropped,
            detour: plan.variant == 1,
            driven_m: plan.s_range_m[1] - plan.s_range_m[0],
        });
    }
    Ok(Summary {
        runs: summaries,
        city_primitives: city.prims.len(),
        route_m: city.routes[0].len_m(),
        seconds: t0.elapsed().as_secs_f64(),
    })
}

/// Builds the submaps of one run in memory without writing anything (for figures and tests):
/// the run's plan, its INS trajectory and its test-set submaps.
pub fn preview_run(
    cfg: &SynthConfig,
    run: usize,
) -> Result<(City, RunPlan, Vec<InsSample>, Vec<BuiltSubmap>), SynthError> {
    cfg.validate()?;
    let city = City::generate(cfg);
    let plans = plan_runs(cfg, &city)?;
    let plan = plans.get(run).cloned().ok_or_else(|| {
        SynthError::Config(format!("run {run} out of range ({} runs)", plans.len()))
    })?;
    let mut c = cfg.clone();
    c.outputs = Outputs {
        raw: false,
        benchmark: false,
        dense: false,
    };
    let (scans, ins, _) = simulate_run(&c, &city, &plan, Path::new("."), &|_| {})?;
    let segs = segments(
        &scans.dist_m,
        cfg.submaps.length_m,
        cfg.submaps.test_spacing_m,
    );
    let subs = segs
        .par_iter()
        .enumerate()
        .filter_map(|(i, &seg)| {
            let mut r = rng::stream(cfg.seed, Domain::Submap, run as u64, (i as u64) << 1);
            build_submap(cfg, &scans, seg, &mut r)
        })
        .collect();
    Ok((city, plan, ins, subs))
}

/// The path of a run folder in the benchmark layout.
pub fn benchmark_run_dir(out: &Path, run: &str) -> PathBuf {
    out.join("benchmark_datasets").join("oxford").join(run)
}
