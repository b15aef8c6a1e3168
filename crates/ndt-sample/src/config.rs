//! [`SamplerConfig`]: every knob of the filter G, with the paper's values as defaults and the
//! project's documented choices for what the paper leaves open.

use ndt_core::{DEFAULT_MIN_POINTS_PER_CELL, Regularisation};

use crate::SampleError;

/// Radius search backend of step 2. Both return exactly the points with `|p - q| <= r`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RadiusSearch {
    /// A dense bucket grid of cells `radius / 2` when its index fits (at most 4 cells per point
    /// plus 2^20), otherwise the kiddo KD-tree. The grid is several times faster on submaps.
    #[default]
    Auto,
    /// Always the kiddo KD-tree (`ImmutableKdTree::within_unsorted`).
    KdTree,
}

/// Configuration of the spatially distributed sampling filter G (method.md section 2).
///
/// Lengths are in the units of the cloud (`_m`: metres for dense submaps; for the normalised
/// PointNetVLAD clouds use [`SamplerConfig::pointnetvlad`], whose lengths are in benchmark units).
///
/// Choices the paper leaves open, besides the fields below: seeds are the centroids of the occupied
/// voxels (PCL VoxelGrid); if no voxel size lands the seed count in the window, the tried size
/// whose count is closest to `k c` among counts `>= k` is taken; KL candidate pairs are cells in
/// neighbouring voxels; of the most redundant pair the cell with fewer points is removed, on equal
/// counts the later one in voxel-key order; fewer than `k` usable cells is an error
/// ([`SampleError::TooFewCells`]), never padding.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SamplerConfig {
    /// `k`: cells out, exactly. Paper: 2000.
    pub n_cells: usize,
    /// `r`: radius of the search in the original cloud around each seed, in the cloud's units
    /// (metres for dense submaps, benchmark units for normalised clouds). Paper: the NDT
    /// resolution, 0.8 m. Files written before the rename call it `radius_m` (still read).
    #[serde(alias = "radius_m")]
    pub radius: f64,
    /// `c`: step 1 aims at `k * c` seeds (must exceed `1 + tolerance`). Not in the paper; 1.5 leaves
    /// room for seeds dropped by `min_points_per_cell` and for pruning to choose from.
    pub oversample: f64,
    /// `t`: relative tolerance of the seed count, the window is `[k c (1 - t), k c (1 + t)]`.
    /// Not in the paper; 0.05.
    pub tolerance: f64,
    /// Cells with fewer original points within `radius` are dropped in step 2. Not in the paper;
    /// 5 (see [`DEFAULT_MIN_POINTS_PER_CELL`]).
    pub min_points_per_cell: usize,
    /// Eigenvalue floor relative to the largest eigenvalue for the KL divergence (Magnusson 1e-3).
    /// The output cells keep the raw covariance.
    pub eigen_floor_ratio: f64,
    /// Absolute eigenvalue floor in squared cloud units (identical points), default 1e-10.
    pub min_eigenvalue: f64,
    /// Most voxel sizes tried by the search of step 1 before settling for the closest count.
    pub max_voxel_iterations: usize,
    /// Radius search backend of step 2 (both exact; see [`RadiusSearch`]).
    pub radius_search: RadiusSearch,
    /// If fewer than `n_cells` cells survive step 2, step 1 is redone with a proportionally larger
    /// seed target, at most this many times, before [`SampleError::TooFewCells`].
    pub max_retries: usize,
}

impl Default for SamplerConfig {
    fn default() -> Self {
        Self::paper()
    }
}

impl SamplerConfig {
    /// The paper's setting for dense submaps in metres: k = 2000, r = 0.8 m, c = 1.5, t = 0.05,
    /// 5 points per cell, eigenvalue floor 1e-3.
    pub fn paper() -> Self {
        let reg = Regularisation::default();
        Self {
            n_cells: 2000,
            radius: 0.8,
            oversample: 1.5,
            tolerance: 0.05,
            min_points_per_cell: DEFAULT_MIN_POINTS_PER_CELL,
            eigen_floor_ratio: reg.ratio,
            min_eigenvalue: reg.min_eigenvalue,
            max_voxel_iterations: 40,
            max_retries: 3,
            radius_search: RadiusSearch::Auto,
        }
    }

    /// Preset for the PointNetVLAD benchmark clouds: 4096 points, centroid 0, mean distance 0.5,
    /// inside `[-1, 1]^3` (oxford.md section 1), so lengths are in benchmark units, not metres.
    ///
    /// k stays 2000 (the network's input size) and the 5-point minimum is kept. One unit is
    /// roughly 20-25 m, so the paper's 0.8 m would be about 0.035 units. Measured on the
    /// `pointnetvlad_cloud` bench fixture (seeds 0-2, ~2900 seeds each), points per ball:
    ///
    /// | radius (units) | seeds with >= 5 points | median | 10th percentile |
    /// |---|---|---|---|
    /// | 0.035 (= 0.8 m) | 89-90 % | 9 | 5 |
    /// | 0.05 | 99.6 % | 16 | 9 |
    /// | 0.07 | 100 % | 29 | 18 |
    /// | 0.1 | 100 % | 57 | 36 |
    ///
    /// With 4096 points a 0.8 m ball is too sparse: a tenth of the seeds are dropped and most
    /// covariances come from 5-10 points, which is noise for a 3x3 covariance (6 parameters).
    /// `radius = 0.1` (about 2-2.5 m) gives every seed a cell of ~57 points (>= 36 for 90 %),
    /// enough for a stable covariance, while the ball stays a local structure (a few times the
    /// paper's scale; 4096 points over ~20-25 m are far sparser than the paper's dense submaps).
    /// 0.07 would also be usable (~29 points); 0.1 is the value the committed small model was
    /// trained with (`data/models/`), so it stays the preset.
    pub fn pointnetvlad() -> Self {
        Self {
            radius: 0.1,
            ..Self::paper()
        }
    }

    /// The regularisation used for KL pruning.
    pub fn regularisation(&self) -> Regularisation {
        Regularisation {
            ratio: self.eigen_floor_ratio,
            min_eigenvalue: self.min_eigenvalue,
        }
    }

    /// Seed target `k * c` of step 1.
    pub fn seed_target(&self) -> f64 {
        self.n_cells as f64 * self.oversample
    }

    /// Checks every field's range.
    pub fn validate(&self) -> Result<(), SampleError> {
        let bad = |name, value: f64, reason| {
            Err(SampleError::InvalidConfig {
                name,
                value,
                reason,
            })
        };
        if self.n_cells == 0 {
            return bad("n_cells", 0.0, "must be >= 1");
        }
        if !(self.radius.is_finite() && self.radius > 0.0) {
            return bad("radius", self.radius, "must be finite and > 0");
        }
        if !(self.tolerance.is_finite() && (0.0..1.0).contains(&self.tolerance)) {
            return bad("tolerance", self.tolerance, "must be in [0, 1)");
        }
        if !(self.oversample.is_finite() && self.oversample > 1.0 + self.tolerance) {
            return bad(
                "oversample",
                self.oversample,
                "must be finite and > 1 + tolerance",
            );
        }
        if self.min_points_per_cell < 2 {
            return bad(
                "min_points_per_cell",
                self.min_points_per_cell as f64,
                "must be >= 2 (unbiased covariance)",
            );
        }
        if self.max_voxel_iterations == 0 {
            return bad("max_voxel_iterations", 0.0, "must be >= 1");
        }
        self.regularisation().validate().map_err(|e| match e {
            ndt_core::CoreError::InvalidParameter {
                name,
                value,
                reason,
            } => SampleError::InvalidConfig {
                name: if name == "ratio" {
                    "eigen_floor_ratio"
                } else {
                    "min_eigenvalue"
                },
                value,
                reason,
            },
            other => SampleError::DegenerateCell {
                index: 0,
                source: other,
            },
        })
    }
}
