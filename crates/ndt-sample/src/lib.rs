//! `ndt-sample`: the spatially distributed sampling filter G of NDT-Transformer (paper eq. 3).
//!
//! Turns a cloud into exactly `k` NDT cells: voxel-grid downsampling to about `k * c` seeds
//! ([`SamplerConfig::oversample`], safeguarded secant search on the voxel size), one cell per seed
//! from the ORIGINAL points within `radius` (an exact bucket-grid search, or the kiddo KD-tree,
//! see [`RadiusSearch`]), then KL-divergence pruning of the most redundant cells until `k` remain
//! (one scan of the candidate pairs in KL order, sorted a batch at a time, no rescans).
//!
//! Plausibility (module `plausible`): [`check_extent`] warns when a cloud's extent does not fit
//! the radius (wrong units or preset), [`check_not_degenerate`] refuses cells that are all one
//! Gaussian, and a failed voxel size search names the points far outside the bulk of the cloud
//! ([`SampleError::FarOutliers`]); none of them changes any cell.
//!
//! Start reading at [`sample_cells`] (module `sampler`); each step is a private module
//! (`downsample`, `estimate` with `grid`, `prune`) whose doc states its choices. A [`Sampler`]
//! keeps the scratch buffers of one run for the next (as [`sample_cells`] does per thread), so a
//! stream of submaps allocates little.
//!
//! The SIMD kernels (AVX2, AVX-512VL) run at the level `ndt_cpu::isa()` gives: the CPU's,
//! lowered by `NDT_ISA=avx2|portable`; [`Sampler::with_isa`] picks a level for one sampler.
//! Every level gives the same cells, bit for bit.
//!
//! ```
//! use ndt_core::Cloud;
//! use ndt_sample::{SamplerConfig, sample_cells};
//! // A 60 x 60 grid on a plane with a little relief.
//! let xyz: Vec<f64> = (0..3600)
//!     .flat_map(|i| {
//!         let (x, y) = ((i % 60) as f64 * 0.1, (i / 60) as f64 * 0.1);
//!         [x, y, 0.01 * (x * 3.0).sin()]
//!     })
//!     .collect();
//! let cloud = Cloud::from_xyz(&xyz).unwrap();
//! let config = SamplerConfig { n_cells: 100, radius: 0.3, ..SamplerConfig::paper() };
//! let sampled = sample_cells(&cloud, &config).unwrap();
//! assert_eq!(sampled.cells.len(), 100);
//! ```

// The README's example runs as a doc test, so it cannot rot.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
struct ReadmeDoctest;

mod config;
mod downsample;
mod error;
mod estimate;
mod grid;
mod plausible;
mod preset;
mod prune;
mod sampler;

pub use config::{RadiusSearch, SamplerConfig};
pub use error::SampleError;
/// The SIMD level type of [`Sampler::with_isa`] (re-exported from `ndt-cpu`).
pub use ndt_cpu::Isa;
pub use plausible::{
    DEGENERATE_SPREAD_RADII, EXTENT_MAX_RADII, EXTENT_MIN_RADII, ExtentWarning, FarOutliers,
    check_extent, check_not_degenerate,
};
pub use preset::SamplerPreset;
pub use sampler::{Sampled, Sampler, StageTimes, sample_cells, sample_cells_timed, sample_many};
