//! The parsers under test ([`Parser`]): for each, the valid seed inputs made by the project's
//! own writers, the input's [`Structure`] and words, and the public reader the commands call.

use std::path::{Path, PathBuf};

use candle_core::Device;
use ndt_core::NdtCell;
use ndt_core::nalgebra::Point3;
use ndt_data::cell_io::{self, CellFile};
use ndt_data::cloud_io::{self, Encoding};
use ndt_data::oxford;
use ndt_data::sets::{TrainingQueries, TrainingTuple};
use ndt_data::sets_pickle::OfficialEvalSets;
use ndt_index::{DescriptorDb, Descriptors, PlaceMeta};
use ndt_net::{NdtTransformer, NetConfig};
use ndt_places::{EvalQuery, EvalSets, Place, Position, Timestamp};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::FuzzError;
use crate::mutate::Structure;

/// Every parser of user files, by the name `--parser` takes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Parser {
    /// PCD, `DATA ascii` and `DATA binary` (`cloud_io::read_cloud`).
    Pcd,
    /// PCD `DATA binary_compressed`: the LZF decompressor behind `read_cloud`.
    Lzf,
    /// PLY, ascii and binary little-endian (`read_cloud`).
    Ply,
    /// LAS 1.2 (`read_cloud`).
    Las,
    /// PointNetVLAD `.bin`, float64 xyz (`read_cloud`).
    PointNetVladBin,
    /// KITTI `.bin`, float32 xyzi (`cloud_io::read_kitti_bin`).
    KittiBin,
    /// `.npy` clouds (`read_cloud`).
    NpyCloud,
    /// Our `.ndt` cell files (`cell_io::read_cell_file`).
    CellsNdt,
    /// The official cell files, N x 12 float64 (`cell_io::read_official_cells`).
    CellsOfficial,
    /// `.npy` descriptor matrices (`ndt_index::Descriptors::read_npy`).
    NpyDescriptors,
    /// The official evaluation database pickle (`EvalSets::read_official`, with a valid query
    /// pickle).
    PickleEvalDatabase,
    /// The official evaluation query pickle (`EvalSets::read_official`, with a valid database
    /// pickle).
    PickleEvalQuery,
    /// The official training pickle (`TrainingQueries::read_official`).
    PickleTraining,
    /// Our safetensors weights with their config (`ndt_net::open_weights`).
    Safetensors,
    /// An official-style `.pth.tar` checkpoint (`open_weights` with a config).
    Pth,
    /// A location CSV of places (`oxford::read_locations_csv`, skipping bad rows).
    PlacesCsv,
    /// A raw run's `ins.csv` (`oxford::raw::read_ins_csv`).
    InsCsv,
    /// A `--net-config` JSON file (`ndt_net::parse_net_config`).
    NetConfig,
    /// A training config TOML (`TrainConfig::from_toml_file`).
    TrainConfig,
    /// A `--sampler` JSON file (`ndt_app::parse_sampler_config`).
    SamplerSpec,
    /// A prepared benchmark's `manifest.json` (`oxford::Manifest::read`).
    Manifest,
    /// A prepared benchmark's evaluation sets JSON (`EvalSets::read_json`).
    EvalSetsJson,
    /// A descriptor database's `places.json` (`DescriptorDb::load`).
    PlacesJson,
}

impl Parser {
    /// Every parser, in report order.
    pub const ALL: [Parser; 23] = [
        Parser::Pcd,
        Parser::Lzf,
        Parser::Ply,
        Parser::Las,
        Parser::PointNetVladBin,
        Parser::KittiBin,
        Parser::NpyCloud,
        Parser::CellsNdt,
        Parser::CellsOfficial,
        Parser::NpyDescriptors,
        Parser::PickleEvalDatabase,
        Parser::PickleEvalQuery,
        Parser::PickleTraining,
        Parser::Safetensors,
        Parser::Pth,
        Parser::PlacesCsv,
        Parser::InsCsv,
        Parser::NetConfig,
        Parser::TrainConfig,
        Parser::SamplerSpec,
        Parser::Manifest,
        Parser::EvalSetsJson,
        Parser::PlacesJson,
    ];

    /// The name `--parser` takes (and the findings folder).
    pub fn name(self) -> &'static str {
        match self {
            Parser::Pcd => "pcd",
            Parser::Lzf => "lzf",
            Parser::Ply => "ply",
            Parser::Las => "las",
            Parser::PointNetVladBin => "pointnetvlad-bin",
            Parser::KittiBin => "kitti-bin",
            Parser::NpyCloud => "npy-cloud",
            Parser::CellsNdt => "cells-ndt",
            Parser::CellsOfficial => "cells-official",
            Parser::NpyDescriptors => "npy-descriptors",
            Parser::PickleEvalDatabase => "pickle-eval-database",
            Parser::PickleEvalQuery => "pickle-eval-query",
            Parser::PickleTraining => "pickle-training",
            Parser::Safetensors => "safetensors",
            Parser::Pth => "pth",
            Parser::PlacesCsv => "places-csv",
            Parser::InsCsv => "ins-csv",
            Parser::NetConfig => "net-config",
            Parser::TrainConfig => "train-config",
            Parser::SamplerSpec => "sampler-spec",
            Parser::Manifest => "manifest",
            Parser::EvalSetsJson => "eval-sets-json",
            Parser::PlacesJson => "places-json",
        }
    }

    /// The input's file name (the readers dispatch on the extension).
    pub fn file_name(self) -> &'static str {
        match self {
            Parser::Pcd | Parser::Lzf => "input.pcd",
            Parser::Ply => "input.ply",
            Parser::Las => "input.las",
            Parser::PointNetVladBin | Parser::KittiBin | Parser::CellsOfficial => "input.bin",
            Parser::NpyCloud | Parser::NpyDescriptors => "input.npy",
            Parser::CellsNdt => "input.ndt",
            Parser::PickleEvalDatabase | Parser::PickleEvalQuery | Parser::PickleTraining => {
                "input.pickle"
            }
            Parser::Safetensors => "input.safetensors",
            Parser::Pth => "input.pth.tar",
            Parser::PlacesCsv | Parser::InsCsv => "input.csv",
            Parser::NetConfig | Parser::SamplerSpec | Parser::EvalSetsJson => "input.json",
            Parser::TrainConfig => "input.toml",
            Parser::Manifest => "manifest.json",
            Parser::PlacesJson => "places.json",
        }
    }

    /// How the input is built.
    pub fn structure(self) -> Structure {
        match self {
            Parser::Pcd | Parser::Lzf | Parser::Ply | Parser::NpyCloud => Structure::TextHeader,
            Parser::NpyDescriptors | Parser::CellsNdt | Parser::Safetensors => {
                Structure::TextHeader
            }
            Parser::Las | Parser::PointNetVladBin | Parser::KittiBin | Parser::CellsOfficial => {
                Structure::Binary
            }
            Parser::PickleEvalDatabase | Parser::PickleEvalQuery | Parser::PickleTraining => {
                Structure::Pickle
            }
            Parser::Pth => Structure::Zip,
            _ => Structure::Text,
        }
    }

    /// Words of the format, for token edits.
    pub fn tokens(self) -> &'static [&'static [u8]] {
        match self {
            Parser::Pcd | Parser::Lzf => &[
                b"ascii",
                b"binary",
                b"binary_compressed",
                b"FIELDS",
                b"SIZE",
                b"TYPE",
                b"COUNT",
                b"WIDTH",
                b"HEIGHT",
                b"POINTS",
                b"VIEWPOINT",
                b"DATA",
                b"F",
                b"U",
                b"I",
                b"x y z",
                b"x x x",
                b"rgb",
                b"_",
            ],
            Parser::Ply => &[
                b"ply",
                b"format",
                b"ascii",
                b"binary_little_endian",
                b"binary_big_endian",
                b"element vertex",
                b"element face",
                b"property",
                b"float",
                b"double",
                b"uchar",
                b"list uchar int",
                b"end_header",
                b"comment",
            ],
            Parser::NpyCloud | Parser::NpyDescriptors => &[
                b"'descr'",
                b"'<f4'",
                b"'<f8'",
                b"'>f8'",
                b"'|u1'",
                b"'<i8'",
                b"'fortran_order'",
                b"True",
                b"False",
                b"'shape'",
                b"()",
                b"(0,)",
                b"(0, 3)",
                b"(4294967296, 4294967296)",
                b"(3,)",
            ],
            Parser::CellsNdt
            | Parser::Safetensors
            | Parser::NetConfig
            | Parser::SamplerSpec
            | Parser::Manifest
            | Parser::EvalSetsJson
            | Parser::PlacesJson => &[
                b"null",
                b"true",
                b"false",
                b"\"\"",
                b"[]",
                b"{}",
                b"[1e400]",
                b"\"F32\"",
                b"\"F64\"",
                b"\"I64\"",
                b"\"BOOL\"",
                b"\"dtype\"",
                b"\"shape\"",
                b"\"data_offsets\"",
                b"\"__metadata__\"",
                b"\"n_cells\"",
                b"\"version\"",
                b"\"format\"",
                b"-1",
                b"1e999",
                b"18446744073709551616",
            ],
            Parser::TrainConfig => &[
                b"true",
                b"false",
                b"\"\"",
                b"[]",
                b"{}",
                b"nan",
                b"inf",
                b"-inf",
                b"1e400",
                b"-1",
                b"[table]",
                b"[[array]]",
                b"epochs",
                b"lr",
                b"batch",
                b"=",
            ],
            Parser::PlacesCsv | Parser::InsCsv => &[
                b"timestamp",
                b"northing",
                b"easting",
                b"down",
                b"roll",
                b"pitch",
                b"yaw",
                b"\"\"",
                b"NaN",
                b"1e30",
                b",",
                b"\"",
            ],
            Parser::Pth => &[b"FloatStorage", b"LongStorage", b"state_dict", b"cpu"],
            Parser::Las | Parser::PointNetVladBin | Parser::KittiBin | Parser::CellsOfficial => &[],
            Parser::PickleEvalDatabase | Parser::PickleEvalQuery | Parser::PickleTraining => &[],
        }
    }

    /// Writes this parser's seed inputs (and any file the reader needs beside its input) under
    /// `dir` with the project's writers; returns the seeds' bytes.
    pub fn seeds(self, dir: &Path) -> Result<Vec<Vec<u8>>, FuzzError> {
        std::fs::create_dir_all(dir).map_err(|e| FuzzError::io(dir, e))?;
        let file = |name: &str| dir.join(name);
        let w = |what: &str, r: Result<(), String>| {
            r.map_err(|message| FuzzError::Seed {
                parser: self.name(),
                message: format!("{what}: {message}"),
            })
        };
        let mut paths: Vec<PathBuf> = Vec::new();
        match self {
            Parser::Pcd => {
                for (name, enc) in [("a.pcd", Encoding::Ascii), ("b.pcd", Encoding::Binary)] {
                    let p = file(name);
                    w("pcd", cloud_io::write_pcd(&p, &cloud(20), enc).map_err(s))?;
                    paths.push(p);
                }
            }
            Parser::Lzf => {
                for (name, n) in [("a.pcd", 20), ("b.pcd", 3)] {
                    let p = file(name);
                    w(
                        "pcd",
                        cloud_io::write_pcd_compressed(&p, &cloud(n)).map_err(s),
                    )?;
                    paths.push(p);
                }
            }
            Parser::Ply => {
                for (name, enc) in [("a.ply", Encoding::Ascii), ("b.ply", Encoding::Binary)] {
                    let p = file(name);
                    w("ply", cloud_io::write_ply(&p, &cloud(20), enc).map_err(s))?;
                    paths.push(p);
                }
            }
            Parser::Las => {
                let p = file("a.las");
                w("las", cloud_io::write_las(&p, &cloud(20)).map_err(s))?;
                paths.push(p);
            }
            Parser::PointNetVladBin => {
                let p = file("a.bin");
                w(
                    "bin",
                    cloud_io::write_pointnetvlad_bin(&p, &cloud(20)).map_err(s),
                )?;
                paths.push(p);
            }
            Parser::KittiBin => {
                let p = file("a.bin");
                w("bin", cloud_io::write_kitti_bin(&p, &cloud(20)).map_err(s))?;
                paths.push(p);
            }
            Parser::NpyCloud => {
                let p = file("a.npy");
                w("npy", cloud_io::write_npy(&p, &cloud(20)).map_err(s))?;
                paths.push(p);
            }
            Parser::CellsNdt => {
                let p = file("a.ndt");
                let mut cf = CellFile::from_cells(cells(4));
                cf.source = Some("seed.bin".into());
                cf.sampler = Some(ndt_sample::SamplerConfig::paper());
                cf.voxel_size_m = Some(0.25);
                w("ndt", cell_io::write_cell_file(&p, &cf).map_err(s))?;
                paths.push(p);
            }
            Parser::CellsOfficial => {
                let p = file("a.bin");
                w(
                    "cells",
                    cell_io::write_official_cells(&p, &cells(4)).map_err(s),
                )?;
                paths.push(p);
            }
            Parser::NpyDescriptors => {
                let p = file("a.npy");
                let d =
                    Descriptors::from_vec((0..24).map(|i| i as f32 * 0.25).collect(), 8, "seed")
                        .map_err(|e| FuzzError::seed(self, e))?;
                w("npy", d.write_npy(&p).map_err(s))?;
                paths.push(p);
            }
            Parser::PickleEvalDatabase | Parser::PickleEvalQuery => {
                let (db, q) = (file("database.pickle"), file("query.pickle"));
                w("pickles", eval_sets().write_official(&db, &q).map_err(s))?;
                paths.push(if self == Parser::PickleEvalDatabase {
                    db
                } else {
                    q
                });
            }
            Parser::PickleTraining => {
                let p = file("training.pickle");
                w("pickle", training_queries().write_official(&p).map_err(s))?;
                paths.push(p);
            }
            Parser::Safetensors => {
                let p = file("a.safetensors");
                w("safetensors", tiny_net()?.save(&p).map_err(s))?;
                paths.push(p);
            }
            Parser::Pth => {
                let p = file("a.pth.tar");
                w("pth", tiny_net()?.export_pth(&p).map_err(s))?;
                paths.push(p);
            }
            Parser::PlacesCsv => {
                let p = file("a.csv");
                let rows = [
                    (1_400_000_000_000_000, 5_735_000.5, 620_000.25),
                    (1_400_000_000_100_000, 5_735_010.0, 620_001.0),
                ];
                w("csv", oxford::write_locations_csv(&p, &rows).map_err(s))?;
                paths.push(p);
            }
            Parser::InsCsv => {
                let p = file("ins.csv");
                let text = "timestamp,ins_status,latitude,longitude,altitude,northing,easting,down,\
                            velocity_north,velocity_east,velocity_down,roll,pitch,yaw\n\
                            1400000000000000,INS_SOLUTION_GOOD,51.7,-1.2,100.0,5735000.0,620000.0,-100.0,0,0,0,0.01,0.02,1.5\n\
                            1400000000050000,INS_SOLUTION_GOOD,51.7,-1.2,100.0,5735000.5,620000.1,-100.0,0,0,0,0.01,0.02,1.5\n";
                w("csv", std::fs::write(&p, text).map_err(s))?;
                paths.push(p);
            }
            Parser::NetConfig => {
                let p = file("net.json");
                let json = serde_json::to_string_pretty(&tiny_config()).map_err(s);
                w("json", json.and_then(|j| std::fs::write(&p, j).map_err(s)))?;
                paths.push(p);
            }
            Parser::TrainConfig => {
                let p = file("train.toml");
                let toml = ndt_net::train::TrainConfig::default()
                    .to_toml_string()
                    .map_err(s);
                w("toml", toml.and_then(|t| std::fs::write(&p, t).map_err(s)))?;
                paths.push(p);
            }
            Parser::SamplerSpec => {
                let p = file("sampler.json");
                let json =
                    serde_json::to_string_pretty(&ndt_sample::SamplerConfig::paper()).map_err(s);
                w("json", json.and_then(|j| std::fs::write(&p, j).map_err(s)))?;
                paths.push(p);
            }
            Parser::Manifest => {
                let p = file("manifest.json");
                w("manifest", manifest().write(&p).map_err(s))?;
                paths.push(p);
            }
            Parser::EvalSetsJson => {
                let p = file("evaluation.json");
                w("json", eval_sets().write_json(&p).map_err(s))?;
                paths.push(p);
            }
            Parser::PlacesJson => {
                let db_dir = file("db");
                std::fs::create_dir_all(&db_dir).map_err(|e| FuzzError::io(&db_dir, e))?;
                w("db", descriptor_db()?.save(&db_dir).map_err(s))?;
                paths.push(db_dir.join("places.json"));
            }
        }
        paths
            .iter()
            .map(|p| std::fs::read(p).map_err(|e| FuzzError::io(p, e)))
            .collect()
    }

    /// Files the reader needs beside its input (copied into the input's folder once).
    pub fn companions(self, seed_dir: &Path) -> Vec<(PathBuf, &'static str)> {
        match self {
            Parser::PickleEvalDatabase => vec![(seed_dir.join("query.pickle"), "query.pickle")],
            Parser::PickleEvalQuery => {
                vec![(seed_dir.join("database.pickle"), "database.pickle")]
            }
            Parser::PlacesJson => vec![(seed_dir.join("db/descriptors.npy"), "descriptors.npy")],
            _ => Vec::new(),
        }
    }

    /// Runs the reader on `input` (companions beside it); the error's text on failure.
    pub fn read(self, input: &Path) -> Result<(), String> {
        let dir = input.parent().unwrap_or(Path::new("."));
        match self {
            Parser::Pcd
            | Parser::Lzf
            | Parser::Ply
            | Parser::Las
            | Parser::PointNetVladBin
            | Parser::NpyCloud => cloud_io::read_cloud(input).map(drop).map_err(s),
            Parser::KittiBin => cloud_io::read_kitti_bin(input).map(drop).map_err(s),
            Parser::CellsNdt => cell_io::read_cell_file(input).map(drop).map_err(s),
            Parser::CellsOfficial => cell_io::read_official_cells(input).map(drop).map_err(s),
            Parser::NpyDescriptors => Descriptors::read_npy(input).map(drop).map_err(s),
            Parser::PickleEvalDatabase => EvalSets::read_official(input, &dir.join("query.pickle"))
                .map(drop)
                .map_err(s),
            Parser::PickleEvalQuery => EvalSets::read_official(&dir.join("database.pickle"), input)
                .map(drop)
                .map_err(s),
            Parser::PickleTraining => TrainingQueries::read_official(input).map(drop).map_err(s),
            Parser::Safetensors => ndt_net::open_weights(input, None, &Device::Cpu)
                .map(drop)
                .map_err(s),
            Parser::Pth => ndt_net::open_weights(input, Some(tiny_config()), &Device::Cpu)
                .map(drop)
                .map_err(s),
            Parser::PlacesCsv => {
                let mut skipped = Vec::new();
                oxford::read_locations_csv(input, oxford::BadInput::Skip, &mut skipped)
                    .map(drop)
                    .map_err(s)
            }
            Parser::InsCsv => oxford::raw::read_ins_csv(input).map(drop).map_err(s),
            Parser::NetConfig => ndt_net::parse_net_config(&input.to_string_lossy())
                .map(drop)
                .map_err(s),
            Parser::TrainConfig => ndt_net::train::TrainConfig::from_toml_file(input)
                .map(drop)
                .map_err(s),
            Parser::SamplerSpec => ndt_app::parse_sampler_config(&input.to_string_lossy())
                .map(drop)
                .map_err(|e| format!("{e:#}")),
            Parser::Manifest => oxford::Manifest::read(input).map(drop).map_err(s),
            Parser::EvalSetsJson => EvalSets::read_json(input).map(drop).map_err(s),
            Parser::PlacesJson => DescriptorDb::load(dir).map(drop).map_err(s),
        }
    }
}

impl std::fmt::Display for Parser {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Parser {
    type Err = String;

    fn from_str(name: &str) -> Result<Self, Self::Err> {
        Parser::ALL
            .into_iter()
            .find(|p| p.name() == name)
            .ok_or_else(|| {
                let names: Vec<_> = Parser::ALL.iter().map(|p| p.name()).collect();
                format!("unknown parser {name:?} (one of {})", names.join(", "))
            })
    }
}

/// An error's text, `{:#}`-style (the source chain once).
fn s(e: impl std::fmt::Display) -> String {
    e.to_string()
}

/// A small deterministic cloud: `n` points around a corner of a room, metres.
fn cloud(n: usize) -> ndt_core::Cloud {
    let mut rng = ChaCha8Rng::seed_from_u64(0x5eed);
    let points = (0..n)
        .map(|_| {
            Point3::new(
                rng.random_range(-5.0..5.0),
                rng.random_range(-5.0..5.0),
                rng.random_range(0.0..2.0),
            )
        })
        .collect();
    ndt_core::Cloud::new(points).unwrap_or_else(|_| unreachable!("finite points"))
}

/// `n` cells of 8 points each.
fn cells(n: usize) -> Vec<NdtCell> {
    let pts = cloud(8 * n);
    pts.points()
        .chunks(8)
        .filter_map(|c| NdtCell::from_points(c).ok())
        .collect()
}

/// The tiny network of the weight seeds (one layer, `d_model` 8, 8 cells, no T-Net: its fixed
/// 0.8 M parameters would make every seed 3 MB).
pub fn tiny_config() -> NetConfig {
    NetConfig {
        tnet: false,
        n_cells: 8,
        d_model: 8,
        heads: 2,
        feed_forward: 16,
        layers: 1,
        emb_dims: 16,
        clusters: 4,
        output_dim: 8,
        seed: 1,
        ..NetConfig::paper()
    }
}

fn tiny_net() -> Result<NdtTransformer, FuzzError> {
    NdtTransformer::new(tiny_config(), &Device::Cpu).map_err(|e| FuzzError::Seed {
        parser: "weights",
        message: e.to_string(),
    })
}

fn place(i: usize) -> Place {
    Place::new(
        format!(
            "run/pointcloud_20m/{}.bin",
            1_400_000_000_000_000u64 + i as u64
        ),
        Position::new(5_735_000.0 + i as f64 * 7.5, 620_000.0 - i as f64 * 2.25),
    )
}

/// Two runs of three places; every query has a true neighbour in the other run.
fn eval_sets() -> EvalSets {
    let databases = vec![(0..3).map(place).collect(), (3..6).map(place).collect()];
    let queries = vec![
        vec![EvalQuery {
            place: place(0),
            true_neighbours: [(1, vec![0, 2])].into_iter().collect(),
        }],
        vec![EvalQuery {
            place: place(4),
            true_neighbours: [(0, vec![1])].into_iter().collect(),
        }],
    ];
    EvalSets {
        run_names: vec!["2014-05-19-13-20-57".into(), "2014-06-24-14-47-45".into()],
        databases,
        queries,
    }
}

fn training_queries() -> TrainingQueries {
    let tuples = (0..4)
        .map(|i| TrainingTuple {
            place: place(i),
            positives: vec![(i + 1) % 4],
            negatives: vec![(i + 2) % 4, (i + 3) % 4],
        })
        .collect();
    TrainingQueries { tuples }
}

fn descriptor_db() -> Result<DescriptorDb, FuzzError> {
    let rows = Descriptors::from_vec((0..24).map(|i| i as f32).collect(), 8, "seed")
        .map_err(|e| FuzzError::seed(Parser::PlacesJson, e))?;
    let places = (0..3)
        .map(|i| PlaceMeta {
            run: "run".into(),
            file: place(i).file,
            timestamp: Timestamp::from_micros(1_400_000_000_000_000 + i as i64),
            position: place(i).position,
        })
        .collect();
    DescriptorDb::from_parts(rows, places).map_err(|e| FuzzError::seed(Parser::PlacesJson, e))
}

fn manifest() -> oxford::Manifest {
    oxford::Manifest {
        format: oxford::MANIFEST_FORMAT.into(),
        version: oxford::MANIFEST_VERSION,
        crate_version: "0.1.0".into(),
        inputs: oxford::Inputs {
            benchmark_root: PathBuf::from("benchmark_datasets"),
            raw_root: None,
            training_runs: vec!["2014-05-19-13-20-57".into()],
            eval_runs: vec!["2014-06-24-14-47-45".into()],
        },
        settings: oxford::Settings {
            cells: oxford::CellsMode::Dense,
            naming: oxford::PlaceNaming::default(),
            training: oxford::TrainingOptions::default(),
            eval: oxford::EvalOptions::default(),
            sampler: Some(ndt_sample::SamplerConfig::paper()),
            dense: None,
            bad_input: oxford::BadInput::Error,
            cell_count: oxford::CellCountPolicy::default(),
            expected_cells: 1000,
        },
        cells: oxford::CellsLocation::Prepared {
            dir: "cells".into(),
        },
        counts: oxford::Counts::default(),
        skipped: Vec::new(),
    }
}
