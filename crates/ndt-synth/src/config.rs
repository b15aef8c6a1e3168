//! [`SynthConfig`]: every knob of the synthetic city (serde), the presets `tiny`, `small` and
//! `oxford` ([`Preset`]), and the option enums a command line parses ([`Preset`], [`LidarKind`],
//! [`Output`]: `FromStr`, and `clap::ValueEnum` with the `clap` feature).
//!
//! The city is laid out in the UTM-like frame of Oxford so that the official test regions
//! (`ndt_data::oxford::TEST_REGION_CENTRES`) select queries unchanged.

use std::fmt;
use std::str::FromStr;

use ndt_data::ground::GroundConfig;
use serde::{Deserialize, Serialize};

use crate::SynthError;

/// A named configuration of the city.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    /// 3 runs of a 0.6 km route (tests).
    Tiny,
    /// 8 runs of a 3.2 km loop through the four test regions (the demo).
    Small,
    /// 44 runs of a 6.3 km route (real-benchmark sized).
    Oxford,
    /// An evaluation city of Oxford's evaluation size: the `oxford` route (6.2 km), 23 full
    /// runs (as Oxford's evaluation), test submaps every 13 m, so a run's database holds
    /// about as many places as Oxford's (410-445 over its ~10 km at 20 m) and 1% of it is
    /// several places.
    #[serde(rename = "oxford-eval")]
    #[cfg_attr(feature = "clap", value(name = "oxford-eval"))]
    OxfordEval,
}

impl Preset {
    /// Every preset, in size order.
    pub const ALL: [Preset; 4] = [
        Preset::Tiny,
        Preset::Small,
        Preset::Oxford,
        Preset::OxfordEval,
    ];

    /// The spelling of the command line and of `synth_config.json`.
    pub fn name(self) -> &'static str {
        match self {
            Preset::Tiny => "tiny",
            Preset::Small => "small",
            Preset::Oxford => "oxford",
            Preset::OxfordEval => "oxford-eval",
        }
    }

    /// The configuration of this preset with `seed`.
    pub fn config(self, seed: u64) -> SynthConfig {
        match self {
            Preset::Tiny => SynthConfig::tiny(seed),
            Preset::Small => SynthConfig::small(seed),
            Preset::Oxford => SynthConfig::oxford(seed),
            Preset::OxfordEval => SynthConfig::oxford_eval(seed),
        }
    }
}

/// Which lidar scans the scene.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum LidarKind {
    /// The push-broom SICK LMS-151 of Oxford RobotCar (`lms_front`).
    Lms,
    /// A 32-beam spinning lidar (HDL-32E-like); raw output is a KITTI-odometry sequence.
    Velodyne32,
}

impl LidarKind {
    /// Every lidar.
    pub const ALL: [LidarKind; 2] = [LidarKind::Lms, LidarKind::Velodyne32];

    /// The spelling of the command line and of `synth_config.json`.
    pub fn name(self) -> &'static str {
        match self {
            LidarKind::Lms => "lms",
            LidarKind::Velodyne32 => "velodyne32",
        }
    }
}

/// One of the three outputs of [`Outputs`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum Output {
    /// Raw RobotCar-style runs (or KITTI sequences for the Velodyne).
    Raw,
    /// The PointNetVLAD benchmark layout.
    Benchmark,
    /// Dense submaps in metres.
    Dense,
}

impl Output {
    /// Every output.
    pub const ALL: [Output; 3] = [Output::Raw, Output::Benchmark, Output::Dense];

    /// The spelling of the command line.
    pub fn name(self) -> &'static str {
        match self {
            Output::Raw => "raw",
            Output::Benchmark => "benchmark",
            Output::Dense => "dense",
        }
    }
}

/// `FromStr` and `Display` by [`name`](Preset::name) for the option enums, with an error that
/// lists the accepted spellings.
macro_rules! spelled {
    ($t:ty, $what:literal) => {
        impl FromStr for $t {
            type Err = SynthError;

            fn from_str(s: &str) -> Result<Self, SynthError> {
                <$t>::ALL
                    .into_iter()
                    .find(|v| v.name() == s.trim())
                    .ok_or_else(|| {
                        let names: Vec<&str> = <$t>::ALL.iter().map(|v| v.name()).collect();
                        SynthError::Config(format!(
                            "unknown {} {s:?} (expected {})",
                            $what,
                            names.join(", ")
                        ))
                    })
            }
        }

        impl fmt::Display for $t {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(self.name())
            }
        }
    };
}

spelled!(Preset, "synthetic preset");
spelled!(LidarKind, "lidar");
spelled!(Output, "output");

/// Which outputs are written.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Outputs {
    /// (a) raw RobotCar-style runs under `raw/` (or a KITTI sequence under `kitti/` for Velodyne).
    pub raw: bool,
    /// (b) the PointNetVLAD benchmark layout under `benchmark_datasets/oxford/`.
    pub benchmark: bool,
    /// (c) dense submaps in metres under `dense/oxford/` (same CSV layout).
    pub dense: bool,
}

impl Outputs {
    /// No output.
    pub const NONE: Outputs = Outputs {
        raw: false,
        benchmark: false,
        dense: false,
    };

    /// Exactly the listed outputs.
    pub fn only(list: &[Output]) -> Self {
        let mut o = Self::NONE;
        for output in list {
            match output {
                Output::Raw => o.raw = true,
                Output::Benchmark => o.benchmark = true,
                Output::Dense => o.dense = true,
            }
        }
        o
    }
}

impl Default for Outputs {
    fn default() -> Self {
        Self {
            raw: true,
            benchmark: true,
            dense: true,
        }
    }
}

/// The street grid: lines of constant northing and of constant easting.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GridConfig {
    /// Northing of line 0, metres (UTM-like).
    pub north0_m: f64,
    /// Easting of line 0, metres.
    pub east0_m: f64,
    /// Spacing of the constant-northing streets, metres.
    pub north_spacing_m: f64,
    /// Spacing of the constant-easting streets, metres.
    pub east_spacing_m: f64,
    /// Number of constant-northing streets.
    pub n_north_lines: usize,
    /// Number of constant-easting streets.
    pub n_east_lines: usize,
    /// Uniform jitter of each line position, metres (seeded).
    pub jitter_m: f64,
}

/// The route as grid nodes `[northing line, easting line]`; consecutive nodes share a line except
/// for curved legs, which are drawn as S-curves (curved roads).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RouteConfig {
    /// Nodes of the route, in driving order.
    pub nodes: Vec<[usize; 2]>,
    /// Indices of legs (node i to i+1) drawn as curved roads.
    pub curved_legs: Vec<usize>,
    /// Indices of straight legs where some runs take a detour around the next block.
    pub detour_legs: Vec<usize>,
    /// Radius of the fillet at junction corners, metres.
    pub corner_radius_m: f64,
}

/// City generation knobs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CityConfig {
    /// Half-width of the carriageway, metres.
    pub street_half_width_m: f64,
    /// Sidewalk width, metres.
    pub sidewalk_m: f64,
    /// Only lots within this distance of a route (any variant) are built, metres.
    pub visible_margin_m: f64,
    /// Probability that a lot is green space (trees, hedge, wall) instead of a building.
    pub green_lot_probability: f64,
    /// Probability of a street tree at each 12 m slot.
    pub street_tree_probability: f64,
    /// Number of building archetypes in use (1..=6); fewer means more repetition.
    pub n_archetypes: usize,
    /// Number of construction sites that change state during the run sequence.
    pub n_construction_sites: usize,
    /// Probability that a parking slot holds a car in a given run.
    pub parked_occupancy: f64,
}

/// Run ("date") knobs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunsConfig {
    /// Number of runs.
    pub n_runs: usize,
    /// Date of the first run, `YYYY-MM-DD`.
    pub first_date: String,
    /// Date of the last run, `YYYY-MM-DD`.
    pub last_date: String,
    /// Cruise speed range, metres per second.
    pub speed_mps: [f64; 2],
    /// Fraction of runs that cover only part of the route.
    pub partial_fraction: f64,
    /// Fraction of runs that take the detours.
    pub detour_fraction: f64,
    /// Standard deviation of the per-run lane offset, metres (the lane centre is 1.75 m left).
    pub lane_offset_sd_m: f64,
    /// Probability that a run drives in the outer lane (3.5 m further left).
    pub outer_lane_probability: f64,
    /// Traffic-light stops per kilometre.
    pub stops_per_km: f64,
    /// Moving cars (oncoming lane) per kilometre of route.
    pub cars_per_km: f64,
    /// Pedestrians per kilometre of route.
    pub pedestrians_per_km: f64,
}

/// INS noise and drift.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InsConfig {
    /// INS sample rate, Hz.
    pub rate_hz: f64,
    /// Amplitude of the slow horizontal drift, metres.
    pub drift_m: f64,
    /// Amplitude of the slow vertical drift, metres.
    pub drift_down_m: f64,
    /// Amplitude of the slow heading drift, degrees.
    pub drift_yaw_deg: f64,
    /// White position noise per sample, metres.
    pub white_m: f64,
    /// White attitude noise per sample, degrees.
    pub white_deg: f64,
}

/// Lidar knobs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SensorConfig {
    /// Which lidar.
    pub lidar: LidarKind,
    /// LMS-151 beams per scan (541 over 270 degrees).
    pub lms_beams: usize,
    /// LMS-151 field of view, degrees.
    pub lms_fov_deg: f64,
    /// LMS-151 scan rate, Hz.
    pub lms_rate_hz: f64,
    /// `lms_front` extrinsics in the vehicle frame `x y z roll pitch yaw` (oxford.md section 6).
    pub lms_front_xyzrpy: [f64; 6],
    /// Velodyne beams (elevations evenly from -30.67 to +10.67 degrees).
    pub velodyne_beams: usize,
    /// Velodyne azimuth steps per revolution.
    pub velodyne_azimuths: usize,
    /// Velodyne rotation rate, Hz.
    pub velodyne_rate_hz: f64,
    /// Maximum range, metres.
    pub max_range_m: f64,
    /// Minimum range, metres.
    pub min_range_m: f64,
    /// Range noise standard deviation, metres.
    pub range_noise_m: f64,
    /// Random dropout probability per beam.
    pub dropout: f64,
}

/// Submap building (oxford.md section 1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SubmapConfig {
    /// Trajectory length per submap, metres.
    pub length_m: f64,
    /// Spacing of training submaps (`pointcloud_20m_10overlap`), metres.
    pub train_spacing_m: f64,
    /// Spacing of test submaps (`pointcloud_20m`), metres.
    pub test_spacing_m: f64,
    /// Points per benchmark submap.
    pub n_points: usize,
    /// Ground plane distance threshold, metres.
    pub ground_threshold_m: f64,
    /// RANSAC iterations of the ground fit.
    pub ransac_iterations: usize,
    /// Voxel size search step, metres.
    pub voxel_step_m: f64,
    /// Velodyne only: points farther than this from the sensor are not accumulated, metres.
    pub velodyne_crop_m: f64,
    /// Voxel-average size of the dense (metric) submaps, metres (0: keep every point). Keeps the
    /// dense output at a few hundred kB per submap; far below the paper's 0.8 m NDT resolution.
    pub dense_voxel_m: f64,
}

impl SubmapConfig {
    /// The ground removal of the synthetic submaps: RANSAC on 2000 points drawn with replacement,
    /// near-horizontal planes only (`|n_z| >= 0.9`), `ransac_iterations` trials (at least one).
    pub fn ground(&self) -> GroundConfig {
        GroundConfig {
            threshold_m: self.ground_threshold_m,
            trials: self.ransac_iterations.max(1),
            fit_subset: Some(2000),
            min_normal_z: 0.9,
            seed: 0,
        }
    }
}

/// The whole configuration of the synthetic benchmark. Same config, same bytes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SynthConfig {
    /// The preset it was made from (informational: every knob below is what counts).
    pub preset: Preset,
    /// The seed every random stream derives from.
    pub seed: u64,
    /// Street grid.
    pub grid: GridConfig,
    /// Route.
    pub route: RouteConfig,
    /// City.
    pub city: CityConfig,
    /// Runs.
    pub runs: RunsConfig,
    /// INS.
    pub ins: InsConfig,
    /// Sensor.
    pub sensor: SensorConfig,
    /// Submaps.
    pub submaps: SubmapConfig,
    /// Outputs.
    pub outputs: Outputs,
}

fn grid() -> GridConfig {
    GridConfig {
        north0_m: 5_734_550.0,
        east0_m: 619_750.0,
        north_spacing_m: 160.0,
        east_spacing_m: 150.0,
        n_north_lines: 10,
        n_east_lines: 8,
        jitter_m: 8.0,
    }
}

impl SynthConfig {
    /// The `small` preset: the demo, 8 runs of a 3.2 km loop through the four test regions
    /// (a few hundred submaps per run).
    pub fn small(seed: u64) -> Self {
        Self {
            preset: Preset::Small,
            seed,
            grid: grid(),
            route: RouteConfig {
                // Along N7 east through p1 and p2, south along E5 through p3, curved road to p4,
                // west along N1, north along E0 back to the start.
                nodes: vec![[7, 0], [7, 5], [4, 5], [1, 2], [1, 0], [7, 0]],
                curved_legs: vec![2],
                detour_legs: vec![4],
                corner_radius_m: 12.0,
            },
            city: CityConfig {
                street_half_width_m: 7.0,
                sidewalk_m: 3.0,
                visible_margin_m: 70.0,
                green_lot_probability: 0.15,
                street_tree_probability: 0.45,
                n_archetypes: 6,
                n_construction_sites: 3,
                parked_occupancy: 0.55,
            },
            runs: RunsConfig {
                n_runs: 8,
                first_date: "2014-05-19".into(),
                last_date: "2015-11-13".into(),
                speed_mps: [7.0, 11.0],
                partial_fraction: 0.2,
                detour_fraction: 0.25,
                lane_offset_sd_m: 0.5,
                outer_lane_probability: 0.25,
                stops_per_km: 0.6,
                cars_per_km: 6.0,
                pedestrians_per_km: 25.0,
            },
            ins: InsConfig {
                rate_hz: 50.0,
                drift_m: 1.0,
                drift_down_m: 0.3,
                drift_yaw_deg: 0.3,
                white_m: 0.01,
                white_deg: 0.03,
            },
            sensor: SensorConfig {
                lidar: LidarKind::Lms,
                lms_beams: 541,
                lms_fov_deg: 270.0,
                lms_rate_hz: 50.0,
                lms_front_xyzrpy: [1.7589, 0.2268, 1.0411, -0.0437, -1.4572, 0.0356],
                velodyne_beams: 32,
                velodyne_azimuths: 1024,
                velodyne_rate_hz: 10.0,
                max_range_m: 50.0,
                min_range_m: 0.5,
                range_noise_m: 0.02,
                dropout: 0.01,
            },
            submaps: SubmapConfig {
                length_m: 20.0,
                train_spacing_m: 10.0,
                test_spacing_m: 20.0,
                n_points: 4096,
                ground_threshold_m: 0.5,
                ransac_iterations: 60,
                voxel_step_m: 0.025,
                velodyne_crop_m: 40.0,
                dense_voxel_m: 0.2,
            },
            // Raw runs are large (about 0.3 GB per run here): opt in with `--outputs raw,...`.
            outputs: Outputs {
                raw: false,
                benchmark: true,
                dense: true,
            },
        }
    }

    /// The `tiny` preset: 3 runs of a 0.6 km L-shaped route through test regions p1, p2 and p3 (tests).
    pub fn tiny(seed: u64) -> Self {
        let mut c = Self::small(seed);
        c.preset = Preset::Tiny;
        c.route = RouteConfig {
            nodes: vec![[7, 3], [7, 5], [5, 5]],
            curved_legs: vec![],
            detour_legs: vec![],
            corner_radius_m: 12.0,
        };
        c.city.visible_margin_m = 60.0;
        c.runs.n_runs = 3;
        c.runs.partial_fraction = 0.0;
        c.runs.stops_per_km = 0.0;
        c.runs.speed_mps = [8.0, 10.0];
        c.runs.first_date = "2014-11-14".into();
        c.runs.last_date = "2015-06-09".into();
        c.submaps.ransac_iterations = 40;
        c.outputs = Outputs::default();
        c
    }

    /// The `oxford` preset: 44 runs of a 6.3 km route (the small loop plus an outer loop outside
    /// the test regions). Seed 0 gives 23,713 training-set submaps, 19,213 of them outside the
    /// test regions (the PointNetVLAD paper's Oxford training set: 21.7k), and 11,842 test-set
    /// submaps with 2,252 queries.
    pub fn oxford(seed: u64) -> Self {
        let mut c = Self::small(seed);
        c.preset = Preset::Oxford;
        c.route = RouteConfig {
            nodes: vec![
                [7, 0],
                [7, 5],
                [4, 5],
                [1, 2],
                [1, 0],
                [0, 0],
                [0, 7],
                [9, 7],
                [9, 0],
                [7, 0],
            ],
            curved_legs: vec![2],
            detour_legs: vec![4, 6],
            corner_radius_m: 12.0,
        };
        c.runs.n_runs = 44;
        c
    }

    /// The `oxford-eval` preset ([`Preset::OxfordEval`]): the `oxford` city and route, 23 full
    /// runs (no partial ones), test submaps every 13 m instead of 20 (about 430 database
    /// places per run: seed 7 gives 432-445 in its first three runs). Generate it with a seed
    /// the model never trained on to evaluate on an unseen city.
    pub fn oxford_eval(seed: u64) -> Self {
        let mut c = Self::oxford(seed);
        c.preset = Preset::OxfordEval;
        c.runs.n_runs = 23;
        c.runs.partial_fraction = 0.0;
        c.submaps.test_spacing_m = 13.0;
        c
    }

    /// Checks the knobs that would otherwise make generation fail or loop.
    pub fn validate(&self) -> Result<(), SynthError> {
        let bad = |m: &str| Err(SynthError::Config(format!("invalid synthetic config: {m}")));
        if self.route.nodes.len() < 2 {
            return bad("route needs at least 2 nodes");
        }
        for n in &self.route.nodes {
            if n[0] >= self.grid.n_north_lines || n[1] >= self.grid.n_east_lines {
                return bad("route node outside the grid");
            }
        }
        if self.runs.n_runs == 0
            || self.runs.speed_mps[0] <= 0.5
            || self.runs.speed_mps[1] < self.runs.speed_mps[0]
        {
            return bad("need runs and speeds 0.5 < min <= max");
        }
        if self.submaps.length_m <= 0.0
            || self.submaps.train_spacing_m <= 0.0
            || self.submaps.test_spacing_m <= 0.0
        {
            return bad("submap length and spacings must be positive");
        }
        if self.submaps.n_points == 0 || self.submaps.voxel_step_m <= 0.0 {
            return bad("n_points and voxel_step_m must be positive");
        }
        if self.sensor.lms_beams < 2
            || self.sensor.velodyne_beams < 2
            || self.sensor.velodyne_azimuths < 8
        {
            return bad("too few beams");
        }
        if !(1..=6).contains(&self.city.n_archetypes) {
            return bad("n_archetypes must be 1..=6");
        }
        Ok(())
    }
}
