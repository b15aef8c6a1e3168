//! The cloud hygiene options of the commands that read point clouds (`ndt cells`, `ndt locate`):
//! `--drop-non-finite[=BOOL]`, `--max-range M`, `--crop XMIN,YMIN,ZMIN,XMAX,YMAX,ZMAX`, turned into
//! an [`ndt_data::cloud_io::CloudHygiene`] (the library type, so a library user reads a cloud
//! exactly as the binary does), and the notes a read prints on stderr: what hygiene dropped and
//! the units check ([`ndt_sample::check_extent`]).

use std::path::Path;

use anyhow::Result;
use ndt_core::Cloud;
use ndt_data::cloud_io::{CloudHygiene, CropBox, HygieneReport, NonFinite, read_cloud_with};
use ndt_sample::{SamplerConfig, check_extent};

use super::cells::InputFormat;

/// `--drop-non-finite`, `--max-range`, `--crop`.
#[derive(Debug, Clone, clap::Args)]
pub struct CloudArgs {
    /// Drop points with a NaN or infinite coordinate (counted on stderr). Default: only from an
    /// organised PCD (HEIGHT > 1, where PCL/ROS write NaN for no return), an error naming the
    /// point elsewhere; `--drop-non-finite` drops them in every format,
    /// `--drop-non-finite=false` makes them an error in organised PCDs too.
    #[arg(
        long,
        value_name = "BOOL",
        num_args = 0..=1,
        require_equals = true,
        default_missing_value = "true"
    )]
    pub drop_non_finite: Option<bool>,
    /// Drop points farther than M from the sensor origin (0,0,0 of the cloud's frame),
    /// Euclidean, in the cloud's units; applied after reading, before sampling.
    #[arg(long, value_name = "M")]
    pub max_range: Option<f64>,
    /// Keep only the points inside this box (bounds inclusive, cloud units), after --max-range.
    #[arg(
        long,
        value_name = "XMIN,YMIN,ZMIN,XMAX,YMAX,ZMAX",
        allow_hyphen_values = true,
        value_parser = parse_crop
    )]
    pub crop: Option<CropBox>,
}

fn parse_crop(s: &str) -> Result<CropBox, String> {
    s.parse()
}

impl CloudArgs {
    /// The hygiene these options ask for; an error for a bad `--max-range`.
    pub fn hygiene(&self) -> Result<CloudHygiene> {
        let hygiene = CloudHygiene {
            non_finite: match self.drop_non_finite {
                None => NonFinite::Auto,
                Some(true) => NonFinite::Drop,
                Some(false) => NonFinite::Reject,
            },
            max_range_m: self.max_range,
            crop: self.crop,
        };
        hygiene
            .validate()
            .map_err(|m| anyhow::anyhow!("--max-range: {m}"))?;
        Ok(hygiene)
    }
}

/// A cloud read with `hygiene`, what was dropped, and the notes for stderr (one line each,
/// naming the file): the drop counts when any point was dropped, and the units warning of
/// [`check_extent`] for `config`.
pub struct ReadCloud {
    /// The cloud.
    pub cloud: Cloud,
    /// What hygiene dropped.
    pub report: HygieneReport,
    /// `note: FILE: dropped ...` / `warning: FILE: the cloud's extent ...` lines.
    pub notes: Vec<String>,
}

/// Reads `path` in `input_format` with `hygiene`, checking its extent against `config`.
pub fn read_cloud_checked(
    path: &Path,
    input_format: InputFormat,
    hygiene: &CloudHygiene,
    config: &SamplerConfig,
) -> Result<ReadCloud> {
    let (cloud, report) = read_cloud_with(path, input_format.cloud_format(), hygiene)?;
    let mut notes = Vec::new();
    if report.dropped() > 0 {
        notes.push(format!(
            "note: {}: {report}; {} points left",
            path.display(),
            cloud.len()
        ));
    }
    if let Some(w) = check_extent(&cloud, config) {
        notes.push(format!("warning: {}: {w}", path.display()));
    }
    Ok(ReadCloud {
        cloud,
        report,
        notes,
    })
}
