//! `ndt cells`: point clouds to NDT cell files with the spatially distributed sampling filter.
//!
//! ```text
//! ndt cells INPUT... --output DIR|FILE [--cells 2000 | --weights W [--net-config PRESET|JSON]]
//!           [--radius 0.8] [--preset paper|pointnetvlad] [--format official|ndt]
//!           [--input-format auto|pointnetvlad-bin|kitti-bin|pcd|ply|las|npy] [--threads N]
//!           [--drop-non-finite[=false]] [--max-range M] [--crop XMIN,YMIN,ZMIN,XMAX,YMAX,ZMAX]
//!           [--allow-degenerate]
//! ```
//!
//! - INPUT: cloud files and/or directories; a directory contributes the cloud files directly in
//!   it (not recursive; with `--input-format auto` the files with a known extension, else those
//!   with the format's extension), sorted by name, whatever their names' encoding. Hidden files
//!   and `*_ndt.bin` files (official cell files, which would also parse as float64 `.bin`
//!   clouds) are skipped silently; subdirectories and other files are skipped with one note on
//!   stderr naming them.
//! - OUTPUT is a FILE when exactly one cloud file is given and OUTPUT is neither an existing
//!   directory nor ends with `/`; otherwise it is a DIR (created if needed) receiving
//!   `<stem>_ndt.bin` (`--format official`, the official N x 12 float64 layout) or `<stem>.ndt`
//!   (`--format ndt`, with point counts and the sampler parameters). Existing output files are
//!   replaced. Two inputs with the same output name, and an output that is one of the inputs
//!   (a cloud, `--weights`, a `--net-config` file; by device and inode, so also through links),
//!   are refused before anything runs, naming both paths.
//! - `--preset` picks the base [`SamplerConfig`] (`paper`: k = 2000, r = 0.8 m for dense
//!   submaps in metres; `pointnetvlad`: the normalised 4096-point benchmark clouds), then
//!   `--cells` and `--radius` override it. `--weights W` sets the cell count to the one the
//!   network W expects (the config stored in W, or `--net-config`, else the paper's 2000, as
//!   `ndt describe` reads W), so the cells fit the model that describes them; only the config is
//!   read, not the tensors.
//! - `.bin` is PointNetVLAD float64 x,y,z unless `--input-format kitti-bin`.
//! - Cloud hygiene ([`CloudArgs`], `ndt_data::cloud_io::CloudHygiene`): points with a NaN or
//!   infinite coordinate are dropped from organised PCDs (HEIGHT > 1) and are an error naming the
//!   point elsewhere (`--drop-non-finite[=false]` forces either way); `--max-range M` drops
//!   points farther than M from the frame's origin (the sensor), `--crop` points outside a box.
//!   Every drop is counted in a `note:` line on stderr per cloud (and a total after the summary);
//!   a cloud left empty fails, naming the file.
//! - Units check: a `warning:` line on stderr names a cloud whose extent is outside 5 to 500
//!   radii (wrong units, or `--preset paper` on normalised clouds and the reverse); cells that
//!   are all one Gaussian (every mean in one spot, or every covariance zero) are an error unless
//!   `--allow-degenerate`.
//! - Clouds are processed in parallel (rayon, `--threads` or all cores) with a progress bar on
//!   stderr (drawn only on a terminal). Every output is written atomically: complete under a
//!   temporary name, then renamed, so a killed run never leaves a half-written file under a final
//!   name; the files (and their directory) are synced once after the last cloud, not one `fsync`
//!   per file ([`SyncBatch`]), and the run reports success only after that sync. A killed run's
//!   temporary files are removed by the next run into the same directory ([`ndt_fs`]). A cloud
//!   that fails (unreadable, too few points) is reported on stderr and counted, and the others
//!   are still converted (as `ndt locate` does); the run then exits non-zero. One summary line goes to stdout: clouds, cells, failures, wall time (the final
//!   sync included), ms per cloud and clouds/s, the mean read / sample / write time per
//!   converted cloud (writes without sync) and the time of the final sync.

use std::collections::BTreeMap;
use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use ndt_data::cell_io::{CellFile, write_cell_file_in, write_official_cells_in};
use ndt_data::cloud_io::{CloudFormat, CloudHygiene};
use ndt_fs::{InputGuard, Output, SyncBatch};
use ndt_sample::{SamplerConfig, SamplerPreset, check_not_degenerate, sample_cells};
use rayon::prelude::*;

use super::cloud_args::{CloudArgs, read_cloud_checked};
use super::dir_inputs::{Entry, list_dir, name_ends_with};

/// Arguments of `ndt cells`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Point cloud files or directories of them.
    #[arg(required = true, value_name = "INPUT")]
    inputs: Vec<PathBuf>,
    /// Output file (one cloud) or directory (many clouds, or a directory input); existing
    /// output files are replaced, an output that is an input is refused.
    #[arg(short, long, value_name = "DIR|FILE")]
    output: PathBuf,
    /// Cells per cloud, k (default: the preset's, 2000, or the count of --weights).
    #[arg(long, value_name = "K", conflicts_with = "weights")]
    cells: Option<usize>,
    /// Make as many cells as these network weights expect (the config in the file, or
    /// --net-config; an official `.pth.tar` without it: the paper's 2000).
    #[arg(long, value_name = "FILE")]
    weights: Option<PathBuf>,
    /// With --weights: network sizes, a preset (paper, small, official-small), inline JSON or a
    /// JSON file (as for `ndt describe`).
    #[arg(long, value_name = "PRESET|JSON", requires = "weights")]
    net_config: Option<String>,
    /// Radius of the cell neighbourhood in cloud units (default: the preset's, 0.8 m for paper;
    /// `--radius-m` is the old spelling).
    #[arg(long, value_name = "R", alias = "radius-m")]
    radius: Option<f64>,
    /// Base sampler configuration.
    #[arg(long, value_enum, default_value_t = SamplerPreset::Paper)]
    preset: SamplerPreset,
    /// Cell file format written.
    #[arg(long, value_enum, default_value_t = OutputFormat::Official)]
    format: OutputFormat,
    /// Point cloud format read (`auto`: from the extension, `.bin` = PointNetVLAD float64).
    #[arg(long, value_enum, default_value_t = InputFormat::Auto)]
    input_format: InputFormat,
    /// Worker threads (default: all cores).
    #[arg(long, value_name = "N")]
    threads: Option<usize>,
    /// Cloud hygiene: non-finite points, range, crop.
    #[command(flatten)]
    cloud: CloudArgs,
    /// Write the cells even when they are all one Gaussian (all means in one spot or every
    /// covariance zero: a cloud in other units than the radius), which is an error otherwise.
    #[arg(long)]
    allow_degenerate: bool,
    /// Sync every cell file to disk as it is written (slower), instead of syncing the whole
    /// batch once at the end (the default; either way no file is ever seen half-written).
    #[arg(long)]
    sync_each: bool,
}

/// `--format`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum OutputFormat {
    /// `<stem>_ndt.bin`: raw float64 N x 12 (mu, C row-major), the official layout.
    Official,
    /// `<stem>.ndt`: own format with point counts, sampler parameters and source.
    Ndt,
}

/// `--input-format`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum InputFormat {
    /// From the extension (`.bin` = PointNetVLAD float64).
    Auto,
    /// Raw float64 x,y,z.
    PointnetvladBin,
    /// Raw float32 x,y,z,intensity (KITTI/velodyne).
    KittiBin,
    /// PCL PCD.
    Pcd,
    /// PLY.
    Ply,
    /// LAS.
    Las,
    /// numpy [N, >=3].
    Npy,
}

impl InputFormat {
    /// The explicit format, or `None` to choose by extension.
    pub fn cloud_format(self) -> Option<CloudFormat> {
        match self {
            InputFormat::Auto => None,
            InputFormat::PointnetvladBin => Some(CloudFormat::PointNetVladBin),
            InputFormat::KittiBin => Some(CloudFormat::KittiBin),
            InputFormat::Pcd => Some(CloudFormat::Pcd),
            InputFormat::Ply => Some(CloudFormat::Ply),
            InputFormat::Las => Some(CloudFormat::Las),
            InputFormat::Npy => Some(CloudFormat::Npy),
        }
    }
}

/// One cloud to convert.
struct Job {
    input: PathBuf,
    output: PathBuf,
}

/// What a finished cloud reports.
struct Done {
    cells: usize,
    /// Points dropped by hygiene.
    dropped: usize,
    /// Seconds spent reading, sampling and writing (wall time of the worker thread).
    stages_s: [f64; 3],
}

/// Runs `ndt cells`.
pub fn run(args: Args) -> Result<()> {
    let config = sampler_config(&args)?;
    let hygiene = args.cloud.hygiene()?;
    let jobs = plan(&args)?;
    let pool = {
        let mut builder = rayon::ThreadPoolBuilder::new();
        if let Some(n) = args.threads {
            if n == 0 {
                bail!("--threads must be at least 1");
            }
            builder = builder.num_threads(n);
        }
        builder.build().context("cannot start the worker threads")?
    };
    let threads = pool.current_num_threads();
    let progress = indicatif::ProgressBar::new(jobs.len() as u64);
    if let Ok(style) =
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} clouds, {per_sec}, eta {eta}")
    {
        progress.set_style(style);
    }
    let single = jobs.len() == 1;
    let batch = if args.sync_each {
        SyncBatch::per_file()
    } else {
        SyncBatch::new()
    };
    let start = Instant::now();
    let results: Vec<Result<Done>> = pool.install(|| {
        jobs.par_iter()
            .map(|job| {
                // Read and write errors name their file; sampling errors get the input's.
                let note = |line: &str| progress.suspend(|| eprintln!("{line}"));
                let result = convert(job, &config, &hygiene, &args, &batch, &note);
                if let Err(err) = &result
                    && !single
                {
                    progress.suspend(|| eprintln!("error: {}", ndt_app::error_line(err)));
                }
                progress.inc(1);
                result
            })
            .collect()
    });
    progress.finish_and_clear();
    // One sync of every file written (also those of a run with failures), before any success.
    let sync_start = Instant::now();
    let synced = batch.finish().context("cannot sync the written cell files");
    let sync_ms = 1e3 * sync_start.elapsed().as_secs_f64();
    let wall_s = start.elapsed().as_secs_f64();
    synced?;

    let mut failures = Vec::new();
    let (mut n_ok, mut n_cells, mut stages_s) = (0usize, 0usize, [0.0f64; 3]);
    let mut dropped = 0usize;
    for result in results {
        match result {
            Ok(done) => {
                n_ok += 1;
                n_cells += done.cells;
                dropped += done.dropped;
                for (total, s) in stages_s.iter_mut().zip(done.stages_s) {
                    *total += s;
                }
            }
            Err(err) => failures.push(err),
        }
    }
    let n = jobs.len();
    let per_ok_ms = stages_s.map(|s| 1e3 * s / n_ok.max(1) as f64);
    println!(
        "ndt cells: {n} clouds, {n_cells} cells, {} failed in {:.3} s on {threads} threads: \
         {:.2} ms per cloud, {:.1} clouds/s (per converted cloud and thread: read {:.2} ms, \
         sample {:.2} ms, write {:.2} ms; final sync {sync_ms:.1} ms)",
        failures.len(),
        wall_s,
        1e3 * wall_s / n as f64,
        n as f64 / wall_s.max(1e-12),
        per_ok_ms[0],
        per_ok_ms[1],
        per_ok_ms[2],
    );
    if dropped > 0 {
        eprintln!("ndt cells: cloud hygiene dropped {dropped} points in all (per cloud above)");
    }
    match failures.len() {
        0 => Ok(()),
        _ if single => Err(failures.remove(0)),
        k => bail!("{k} of {n} clouds failed (listed above)"),
    }
}

/// Reads, samples and writes one cloud (synced later, with the whole `batch`); the read's notes
/// (hygiene counts, units warning) go to `note` as soon as the cloud is read.
fn convert(
    job: &Job,
    config: &SamplerConfig,
    hygiene: &CloudHygiene,
    args: &Args,
    batch: &SyncBatch,
    note: &dyn Fn(&str),
) -> Result<Done> {
    let t0 = Instant::now();
    let read = read_cloud_checked(&job.input, args.input_format, hygiene, config)?;
    for line in &read.notes {
        note(line);
    }
    let t1 = Instant::now();
    let at = || job.input.display().to_string();
    let sampled = sample_cells(&read.cloud, config).with_context(at)?;
    if !args.allow_degenerate {
        check_not_degenerate(&sampled, config)
            .map_err(|e| anyhow::anyhow!("{}: {e}; --allow-degenerate writes them anyway", at()))?;
    }
    let cells = sampled.cells.len();
    let t2 = Instant::now();
    match args.format {
        OutputFormat::Official => write_official_cells_in(batch, &job.output, &sampled.cells)?,
        OutputFormat::Ndt => {
            let source = Some(job.input.display().to_string());
            write_cell_file_in(
                batch,
                &job.output,
                &CellFile::from_sampled(sampled, config, source),
            )?;
        }
    }
    let t3 = Instant::now();
    let stages_s = [t1 - t0, t2 - t1, t3 - t2].map(|d| d.as_secs_f64());
    Ok(Done {
        cells,
        dropped: read.report.dropped(),
        stages_s,
    })
}

/// The preset with the overrides, validated.
fn sampler_config(args: &Args) -> Result<SamplerConfig> {
    let mut config = args.preset.config();
    if let Some(k) = args.cells {
        config.n_cells = k;
    }
    if let Some(weights) = &args.weights {
        if !weights.is_file() {
            bail!("{}: no such weight file", weights.display());
        }
        let given = args
            .net_config
            .as_deref()
            .map(ndt_net::parse_net_config)
            .transpose()
            .context("--net-config")?;
        config.n_cells = ndt_net::weights_config(weights, given)
            .with_context(|| format!("reading the network config of {}", weights.display()))?
            .n_cells;
    }
    if let Some(r) = args.radius {
        config.radius = r;
    }
    config.validate().context("invalid --cells / --radius")?;
    Ok(config)
}

/// The output file name of a cloud: `<stem>_ndt.bin` or `<stem>.ndt` (the stem as it is, UTF-8
/// or not).
fn output_name(input: &Path, format: OutputFormat) -> Result<OsString> {
    let mut name = input
        .file_stem()
        .with_context(|| format!("{}: not a file name", input.display()))?
        .to_os_string();
    name.push(match format {
        OutputFormat::Official => "_ndt.bin",
        OutputFormat::Ndt => ".ndt",
    });
    Ok(name)
}

/// What a directory input does with one of its files (subdirectories and hidden files are
/// handled by [`list_dir`]).
fn classify(path: &Path, input_format: InputFormat) -> Entry {
    // Our own outputs (an official `_ndt.bin` is a valid float64 `.bin` too).
    if name_ends_with(path, "_ndt.bin") {
        return Entry::Ignore;
    }
    let is_cloud = match input_format.cloud_format() {
        None => CloudFormat::from_path(path).is_some(),
        Some(f) => path
            .extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| e.eq_ignore_ascii_case(f.extension())),
    };
    if is_cloud { Entry::Take } else { Entry::Other }
}

/// Expands the inputs and decides every output path (refusing collisions) before any work.
fn plan(args: &Args) -> Result<Vec<Job>> {
    let mut inputs = Vec::new();
    let mut any_dir = false;
    for input in &args.inputs {
        if input.is_dir() {
            any_dir = true;
            let found = list_dir("ndt cells", input, "point cloud", |p| {
                classify(p, args.input_format)
            })?;
            if found.is_empty() {
                bail!(
                    "{}: no point cloud files in this directory",
                    input.display()
                );
            }
            inputs.extend(found);
        } else if input.exists() {
            inputs.push(input.clone());
        } else {
            bail!("{}: no such file or directory", input.display());
        }
    }
    let ends_with_slash = args
        .output
        .as_os_str()
        .to_string_lossy()
        .ends_with(std::path::MAIN_SEPARATOR);
    // No output may be an input: a cloud, a directory input, the weights or a config file.
    let mut guard = InputGuard::new(args.inputs.iter().map(PathBuf::as_path));
    for input in &inputs {
        guard.add(input);
    }
    if let Some(w) = &args.weights {
        guard.add_as("--weights", w);
    }
    if let Some(c) = args
        .net_config
        .as_deref()
        .map(Path::new)
        .filter(|c| c.is_file())
    {
        guard.add_as("--net-config", c);
    }
    let to_file = inputs.len() == 1 && !any_dir && !args.output.is_dir() && !ends_with_slash;
    if to_file {
        guard.check(Output::File(&args.output))?;
        return Ok(vec![Job {
            input: inputs.remove(0),
            output: args.output.clone(),
        }]);
    }
    if args.output.exists() && !args.output.is_dir() {
        bail!(
            "{}: is a file, but {} clouds need an output directory",
            args.output.display(),
            inputs.len()
        );
    }
    let mut by_name: BTreeMap<OsString, PathBuf> = BTreeMap::new();
    let mut jobs = Vec::with_capacity(inputs.len());
    for input in inputs {
        let name = output_name(&input, args.format)?;
        if let Some(other) = by_name.insert(name.clone(), input.clone()) {
            bail!(
                "{} and {} would both write {}; convert them into different directories",
                other.display(),
                input.display(),
                Path::new(&name).display()
            );
        }
        let output = args.output.join(&name);
        guard.check(Output::File(&output))?;
        jobs.push(Job { output, input });
    }
    Ok(jobs)
}
