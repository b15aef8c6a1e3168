//! [`Sampler`], [`sample_cells`] and [`sample_many`]: the three steps of G wired together, with
//! the scratch buffers that one run needs kept for the next.

use std::cell::RefCell;
use std::time::{Duration, Instant};

use nalgebra::Point3;
use ndt_core::{Cloud, GaussianCell, NdtCell};
use ndt_cpu::Isa;
use rayon::prelude::*;

use crate::downsample::{Coords, GridFrame, VoxelPass, downsample};
use crate::estimate::{Searcher, estimate_cells};
use crate::grid::PointGrid;
use crate::prune::{PruneScratch, prune};
use crate::{RadiusSearch, SampleError, SamplerConfig};

/// Exactly `n_cells` cells of one cloud, with what the filter chose on the way.
#[derive(Debug, Clone, PartialEq)]
pub struct Sampled {
    /// The cells, `n_cells` of them, in voxel-key order of their seeds (deterministic). Raw
    /// (unregularised) covariances.
    pub cells: Vec<NdtCell>,
    /// The seed (voxel centroid of step 1, the centre of the radius search) of each cell.
    pub seeds: Vec<Point3<f64>>,
    /// Voxel size of step 1 (cloud units).
    pub voxel_size_m: f64,
    /// Seeds (occupied voxels) of step 1.
    pub n_seeds: usize,
    /// Cells with at least `min_points_per_cell` points after step 2 (before pruning).
    pub n_usable: usize,
    /// Whether the seed count landed inside the tolerance window (otherwise the closest count
    /// `>= n_cells` was taken).
    pub seeds_in_window: bool,
    /// Count passes of the voxel size search (all attempts).
    pub voxel_iterations: usize,
}

/// Runs the filter G on one cloud: exactly `config.n_cells` cells, or an error saying why not.
///
/// Deterministic: the same cloud and config give the same cells, bit for bit, on any number of
/// threads (rayon only parallelises independent per-seed work, collected in seed order).
///
/// Runs the SIMD kernels of [`ndt_cpu::isa`] (the CPU's level, lowered by `NDT_ISA`); every
/// level gives the same cells, bit for bit.
///
/// Reuses the calling thread's scratch buffers between calls (like a [`Sampler`] per thread;
/// clouds above `KEEP_SCRATCH_POINTS` = 2^18 points do not keep theirs), so a stream of submaps
/// allocates little after the first.
pub fn sample_cells(cloud: &Cloud, config: &SamplerConfig) -> Result<Sampled, SampleError> {
    sample_cells_timed(cloud, config).map(|(s, _)| s)
}

/// Clouds of more points than this do not leave their scratch buffers in the thread's cache
/// (memory stays bounded by about this many points' worth per thread).
const KEEP_SCRATCH_POINTS: usize = 1 << 18;

thread_local! {
    static SCRATCH: RefCell<Scratch> = RefCell::new(Scratch::default());
}

/// A reusable sampler: a validated [`SamplerConfig`] and the scratch buffers of one run (bucket
/// grid, voxel table, cells, candidate pairs), kept between runs so that converting many clouds
/// allocates little. Gives exactly the cells of [`sample_cells`].
pub struct Sampler {
    config: SamplerConfig,
    scratch: Scratch,
    isa: Isa,
}

impl Sampler {
    /// A sampler with `config` (checked), running the kernels of [`ndt_cpu::isa`].
    pub fn new(config: SamplerConfig) -> Result<Self, SampleError> {
        Self::with_isa(config, ndt_cpu::isa())
    }

    /// A sampler that runs the SIMD kernels of level `isa`, capped at what this CPU runs
    /// ([`ndt_cpu::detected`]), whatever `NDT_ISA` says: for benchmarks and tests that compare
    /// the levels in one process. Every level gives the same cells, bit for bit.
    pub fn with_isa(config: SamplerConfig, isa: Isa) -> Result<Self, SampleError> {
        config.validate()?;
        Ok(Self {
            config,
            scratch: Scratch::default(),
            isa: isa.min(ndt_cpu::detected()),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &SamplerConfig {
        &self.config
    }

    /// The level of the SIMD kernels this sampler runs.
    pub fn isa(&self) -> Isa {
        self.isa
    }

    /// [`sample_cells`] with this sampler's buffers.
    pub fn sample(&mut self, cloud: &Cloud) -> Result<Sampled, SampleError> {
        self.sample_timed(cloud).map(|(s, _)| s)
    }

    /// [`sample_cells_timed`] with this sampler's buffers.
    pub fn sample_timed(&mut self, cloud: &Cloud) -> Result<(Sampled, StageTimes), SampleError> {
        run(cloud, &self.config, &mut self.scratch, self.isa)
    }
}

/// Every buffer of one run that can be reused by the next.
#[derive(Default)]
struct Scratch {
    grid: Option<PointGrid>,
    rel_unsorted: Coords,
    pass: VoxelPass,
    estimated: Vec<Option<NdtCell>>,
    keys: Vec<u64>,
    cells: Vec<NdtCell>,
    centres: Vec<Point3<f64>>,
    gauss: Vec<GaussianCell>,
    n_points: Vec<u32>,
    prune: PruneScratch,
}

/// Wall time of each stage of one [`sample_cells_timed`] run (retries included).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StageTimes {
    /// Building the radius search structure (bucket grid or KD-tree) of the original points.
    pub tree: Duration,
    /// Step 1: voxel size search and seed centroids.
    pub downsample: Duration,
    /// Step 2: radius searches and cell moments.
    pub estimate: Duration,
    /// Regularisation and Cholesky of the usable cells.
    pub regularise: Duration,
    /// Step 3: candidate pairs, their KL and the greedy pruning.
    pub prune: Duration,
}

impl StageTimes {
    /// Sum of the stages.
    pub fn total(&self) -> Duration {
        self.tree + self.downsample + self.estimate + self.regularise + self.prune
    }
}

/// [`sample_cells`] that also reports where the time went.
pub fn sample_cells_timed(
    cloud: &Cloud,
    config: &SamplerConfig,
) -> Result<(Sampled, StageTimes), SampleError> {
    SCRATCH.with(|cached| match cached.try_borrow_mut() {
        Ok(mut scratch) => {
            let out = run(cloud, config, &mut scratch, ndt_cpu::isa());
            if cloud.len() > KEEP_SCRATCH_POINTS {
                *scratch = Scratch::default();
            }
            out
        }
        // Re-entered on this thread (rayon ran another cloud while this one waited): own buffers.
        Err(_) => run(cloud, config, &mut Scratch::default(), ndt_cpu::isa()),
    })
}

/// The filter G with the given buffers, running the kernels of level `isa` (capped at the
/// CPU's by each kernel family).
fn run(
    cloud: &Cloud,
    config: &SamplerConfig,
    scratch: &mut Scratch,
    isa: Isa,
) -> Result<(Sampled, StageTimes), SampleError> {
    let Scratch {
        grid: grid_buf,
        rel_unsorted,
        pass,
        estimated,
        keys,
        cells,
        centres,
        gauss,
        n_points,
        prune: prune_scratch,
    } = scratch;
    let mut times = StageTimes::default();
    let mut clock = Instant::now();
    let mut lap = |slot: &mut Duration| {
        let now = Instant::now();
        *slot += now - clock;
        clock = now;
    };
    config.validate()?;
    let k = config.n_cells;
    let points = cloud.points();
    if points.is_empty() {
        return Err(SampleError::EmptyCloud { needed: k });
    }
    if points.len() < k {
        return Err(SampleError::TooFewPoints {
            points: points.len(),
            needed: k,
        });
    }
    let frame = GridFrame::of(points);
    // A side (or the search's upper bound, twice it) that overflows would make voxel sizes
    // infinite: an error naming the outliers instead.
    if !frame.extent.iter().all(|e| (2.0 * e).is_finite()) {
        return Err(with_outliers(
            SampleError::ExtentOverflow {
                extent: frame.extent,
            },
            points,
        ));
    }
    let grid_cell = 0.5 * config.radius;
    let grid = match config.radius_search {
        RadiusSearch::Auto => {
            let grid = grid_buf.get_or_insert_with(PointGrid::empty);
            grid.rebuild(points, &frame, grid_cell, isa)
                .then_some(&*grid)
        }
        RadiusSearch::KdTree => None,
    };
    // Without a grid, step 1 needs the relative coordinates in input order.
    if grid.is_none() {
        frame.relative_into(points, rel_unsorted);
    }
    let searcher = match grid {
        Some(grid) => Searcher::Grid {
            grid,
            min: frame.min,
        },
        None => Searcher::tree(points),
    };
    // Step 1 runs on the grid's spatially sorted copy when there is one (same voxel set, and
    // consecutive points mostly share a voxel).
    let rel: &Coords = match &searcher {
        Searcher::Grid { grid, .. } => &grid.rel,
        Searcher::Tree { .. } => rel_unsorted,
    };
    lap(&mut times.tree);
    let reg = config.regularisation();
    let mut target = config.seed_target();
    // The grid's occupied cells are exact voxel counts at its cell size and at twice that (same
    // anchor); the KD-tree path counts the same sizes with passes, so both take the same path.
    let known = match &searcher {
        Searcher::Grid { grid, .. } => [
            (grid.cell_size(), Some(grid.occupied)),
            (2.0 * grid.cell_size(), Some(grid.occupied_double())),
        ],
        Searcher::Tree { .. } => [(grid_cell, None), (2.0 * grid_cell, None)],
    };
    let mut iterations = 0;
    let mut attempt = 0;
    loop {
        let seeds = downsample(
            pass,
            rel,
            &frame,
            target,
            config.tolerance,
            k,
            config.max_voxel_iterations,
            &known,
            isa,
        )
        .map_err(|e| {
            let cause = SampleError::TooFewSeeds {
                seeds: e.max_seeds,
                voxel_size_m: e.voxel_size,
                points: points.len(),
                needed: k,
            };
            with_outliers(cause, points)
        })?;
        iterations += seeds.iterations;
        lap(&mut times.downsample);
        estimate_cells(
            &searcher,
            &seeds.centroids,
            config.radius,
            config.min_points_per_cell,
            estimated,
        );
        keys.clear();
        cells.clear();
        centres.clear();
        for ((cell, &key), seed) in estimated.iter().zip(&seeds.keys).zip(&seeds.centroids) {
            if let Some(cell) = cell {
                keys.push(key);
                cells.push(*cell);
                centres.push(*seed);
            }
        }
        let n_usable = cells.len();
        lap(&mut times.estimate);
        if n_usable < k {
            // Not enough seeds have enough points: ask for more seeds, if the grid can give them.
            let more = target * (k as f64 / n_usable.max(1) as f64) * 1.1;
            if attempt < config.max_retries && seeds.centroids.len() < points.len() {
                attempt += 1;
                target = more;
                continue;
            }
            let cause = SampleError::TooFewCells {
                usable: n_usable,
                seeds: seeds.centroids.len(),
                min_points: config.min_points_per_cell,
                radius: config.radius,
                points: points.len(),
                needed: k,
            };
            return Err(with_outliers(cause, points));
        }
        let prepare = |(index, c): (usize, &NdtCell)| {
            GaussianCell::new(c, &reg)
                .map_err(|source| SampleError::DegenerateCell { index, source })
        };
        // One thread: a plain loop into the reused vector (rayon's collect into a `Result` goes
        // through per-task vectors and a copy). Same cells either way.
        if rayon::current_num_threads() == 1 {
            gauss.clear();
            for item in cells.iter().enumerate() {
                gauss.push(prepare(item)?);
            }
        } else {
            *gauss = cells
                .par_iter()
                .with_min_len(256)
                .enumerate()
                .map(prepare)
                .collect::<Result<_, _>>()?;
        }
        lap(&mut times.regularise);
        n_points.clear();
        n_points.extend(cells.iter().map(|c| c.n_points));
        let kept = prune(keys, gauss, n_points, k, prune_scratch);
        let out_seeds = kept.iter().map(|&i| centres[i]).collect();
        let cells = kept.into_iter().map(|i| cells[i]).collect();
        lap(&mut times.prune);
        let sampled = Sampled {
            cells,
            seeds: out_seeds,
            voxel_size_m: seeds.voxel_size,
            n_seeds: seeds.centroids.len(),
            n_usable,
            seeds_in_window: seeds.in_window,
            voxel_iterations: iterations,
        };
        return Ok((sampled, times));
    }
}

/// `cause`, with the points far outside the bulk of the cloud when there are any (the error
/// path only: this sorts a copy of each axis).
fn with_outliers(cause: SampleError, points: &[Point3<f64>]) -> SampleError {
    match crate::plausible::far_outliers(points) {
        Some(outliers) => SampleError::FarOutliers {
            cause: Box::new(cause),
            outliers,
        },
        None => cause,
    }
}

/// [`sample_cells`] on many clouds in parallel (rayon across clouds); results in input order.
pub fn sample_many(clouds: &[Cloud], config: &SamplerConfig) -> Vec<Result<Sampled, SampleError>> {
    clouds.par_iter().map(|c| sample_cells(c, config)).collect()
}
