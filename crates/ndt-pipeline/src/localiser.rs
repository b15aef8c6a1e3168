//! [`Localiser`]: a sampler config and a network built for each other (the cell count is the
//! network's, checked once at construction), with everything between a scan and a place:
//! cells, descriptors (one cloud, many clouds in parallel, cells already made) and retrieval
//! in a [`DescriptorDb`] with typed [`Match`]es.

use std::path::Path;

use ndt_core::{Cloud, NdtCell};
use ndt_index::{Backend, DescriptorDb, Descriptors, Neighbour, PlaceMeta, Position};
use ndt_net::{CellBatch, FrozenNet, NetConfig};
use ndt_sample::{SamplerConfig, check_not_degenerate, sample_cells};

use crate::{PipelineError, Result};

/// Clouds per network forward when a caller does not choose (the eval forward's sweet spot on
/// a CPU: larger batches do not run faster per cloud).
pub const DEFAULT_BATCH: usize = 8;

/// One retrieved place: its rank (1 = nearest), row in the database, metadata (run, file,
/// timestamp, position) and descriptor distance (Euclidean).
#[derive(Debug, Clone, PartialEq)]
pub struct Match {
    /// 1 for the nearest place.
    pub rank: usize,
    /// The row of the database.
    pub index: usize,
    /// What the database knows of the place.
    pub place: PlaceMeta,
    /// Euclidean descriptor distance.
    pub distance: f64,
}

/// A position prior: search only the places within `radius_m` metres of `at`, inclusive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prior {
    /// The prior position.
    pub at: Position,
    /// Search radius, metres.
    pub radius_m: f64,
}

/// Scan -> NDT cells -> descriptor -> place.
///
/// The sampler always makes exactly the network's `n_cells` cells: [`Localiser::new`] checks
/// it, [`Localiser::with_base_sampler`] and [`Localiser::open`] take the count from the
/// network. The network is a [`FrozenNet`] (weights packed once for this CPU).
#[derive(Debug)]
pub struct Localiser {
    sampler: SamplerConfig,
    net: FrozenNet,
}

impl Localiser {
    /// A localiser from a network and a sampler config for it; an error if the sampler's
    /// `n_cells` is not the network's or the config is invalid.
    pub fn new(net: FrozenNet, sampler: SamplerConfig) -> Result<Self> {
        if sampler.n_cells != net.config().n_cells {
            return Err(PipelineError::CellCountMismatch {
                sampler: sampler.n_cells,
                network: net.config().n_cells,
            });
        }
        sampler.validate()?;
        Ok(Self { sampler, net })
    }

    /// A localiser whose sampler is `base` (a preset such as [`SamplerConfig::paper`] for dense
    /// submaps in metres or [`SamplerConfig::pointnetvlad`] for normalised benchmark clouds)
    /// with the network's cell count.
    pub fn with_base_sampler(net: FrozenNet, base: SamplerConfig) -> Result<Self> {
        let n_cells = net.config().n_cells;
        Self::new(net, SamplerConfig { n_cells, ..base })
    }

    /// Opens a weight file (own safetensors with its config in the metadata, or an official
    /// `.pth.tar` with `net_config`) on the CPU and pairs it with `base` (its cell count
    /// replaced by the network's).
    pub fn open_with(
        weights: impl AsRef<Path>,
        net_config: Option<NetConfig>,
        base: SamplerConfig,
    ) -> Result<Self> {
        let weights = weights.as_ref();
        let net = FrozenNet::open(weights, net_config, &candle_core::Device::Cpu)
            .map_err(|e| PipelineError::from(e).at(weights.display()))?;
        Self::with_base_sampler(net, base)
    }

    /// [`Localiser::open_with`] for own weights (config in the file).
    pub fn open(weights: impl AsRef<Path>, base: SamplerConfig) -> Result<Self> {
        Self::open_with(weights, None, base)
    }

    /// The sampler config (its `n_cells` is the network's).
    pub fn sampler(&self) -> &SamplerConfig {
        &self.sampler
    }

    /// The network.
    pub fn net(&self) -> &FrozenNet {
        &self.net
    }

    /// Cells per cloud.
    pub fn n_cells(&self) -> usize {
        self.sampler.n_cells
    }

    /// Descriptor width.
    pub fn dim(&self) -> usize {
        self.net.config().output_dim
    }

    /// The network's `n_cells` NDT cells of `cloud`; an error when they are all one Gaussian
    /// ([`ndt_sample::check_not_degenerate`]: a cloud in other units than the sampler's radius),
    /// whose descriptor would mean nothing.
    pub fn cells(&self, cloud: &Cloud) -> Result<Vec<NdtCell>> {
        let sampled = sample_cells(cloud, &self.sampler)?;
        check_not_degenerate(&sampled, &self.sampler)?;
        Ok(sampled.cells)
    }

    /// The descriptor `[dim]` of one cloud.
    pub fn describe_cloud(&self, cloud: &Cloud) -> Result<Vec<f32>> {
        self.describe_one(&self.cells(cloud)?)
    }

    /// The descriptor `[dim]` of one cloud's cells (exactly `n_cells` of them); a non-finite
    /// value (broken weights) is an error.
    pub fn describe_one(&self, cells: &[NdtCell]) -> Result<Vec<f32>> {
        let mut batch = CellBatch::new(self.n_cells());
        batch.push(cells)?;
        let descriptor = self.net.describe(&batch)?;
        if let Some((column, v)) = descriptor.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(PipelineError::Invalid(format!(
                "the network gives a non-finite descriptor ({v} in column {column}): check the weights"
            )));
        }
        Ok(descriptor)
    }

    /// Descriptors `[clouds.len(), dim]` of many clouds: cells sampled in parallel, `batch`
    /// clouds per forward (0: [`DEFAULT_BATCH`]). An error names the cloud's index.
    pub fn describe_clouds(&self, clouds: &[Cloud], batch: usize) -> Result<Descriptors> {
        self.describe_with(clouds.len(), batch, |i| self.cells(&clouds[i]), |_| {})
    }

    /// Descriptors `[clouds.len(), dim]` of clouds whose cells are already made (each exactly
    /// `n_cells`), [`DEFAULT_BATCH`] clouds per forward.
    pub fn describe_cells<C: AsRef<[NdtCell]> + Sync>(&self, clouds: &[C]) -> Result<Descriptors> {
        self.describe_with(
            clouds.len(),
            DEFAULT_BATCH,
            |i| Ok(clouds[i].as_ref().to_vec()),
            |_| {},
        )
    }

    /// Descriptors `[count, dim]` of clouds `0..count` whose cells `load(i)` makes or reads
    /// (in parallel within a batch, the next batch while the current one runs), `batch` clouds
    /// per forward (0: [`DEFAULT_BATCH`]); `progress(done)` after every batch. The first error
    /// stops the run; a wrong cell count names the cloud.
    pub fn describe_with<L, P>(
        &self,
        count: usize,
        batch: usize,
        load: L,
        progress: P,
    ) -> Result<Descriptors>
    where
        L: Fn(usize) -> Result<Vec<NdtCell>> + Sync,
        P: FnMut(usize),
    {
        let batch = if batch == 0 { DEFAULT_BATCH } else { batch };
        let rows = ndt_net::describe_many::<PipelineError, _, _>(
            &self.net,
            count,
            batch,
            |i| load(i).map_err(|e| e.at(format_args!("cloud {i}"))),
            progress,
        )?;
        Ok(Descriptors::from_vec(rows, self.dim(), "descriptors")?)
    }

    /// An error unless `db` holds descriptors of this network's width.
    pub fn check_database(&self, db: &DescriptorDb) -> Result<()> {
        if db.dim() != self.dim() {
            return Err(PipelineError::DimensionMismatch {
                network: self.dim(),
                database: db.dim(),
            });
        }
        Ok(())
    }

    /// The `k` places of `db` nearest to `descriptor` (all places, or those inside `prior`),
    /// nearest first (ties to the lower row), with the database's default backend
    /// ([`DescriptorDb::default_backend`]: exact, or its approximate index from 10^6 places).
    pub fn search(
        &self,
        db: &DescriptorDb,
        descriptor: &[f32],
        k: usize,
        prior: Option<Prior>,
    ) -> Result<Vec<Match>> {
        self.search_with(db, descriptor, k, prior, db.default_backend())
    }

    /// [`Localiser::search`] with the backend chosen by the caller (a prior always filters
    /// exactly: the places inside it are few).
    pub fn search_with(
        &self,
        db: &DescriptorDb,
        descriptor: &[f32],
        k: usize,
        prior: Option<Prior>,
        backend: Backend,
    ) -> Result<Vec<Match>> {
        self.check_database(db)?;
        if k == 0 {
            return Err(PipelineError::Invalid("k must be at least 1".into()));
        }
        let hits: Vec<Neighbour> = match prior {
            Some(p) => db.search_near(descriptor, k, p.at, p.radius_m)?,
            None => {
                let q = Descriptors::from_vec(descriptor.to_vec(), self.dim(), "query")?;
                db.search(&q, k, backend)?.pop().unwrap_or_default()
            }
        };
        Ok(hits
            .into_iter()
            .enumerate()
            .map(|(rank, h)| Match {
                rank: rank + 1,
                index: h.index,
                place: db.places()[h.index].clone(),
                distance: h.distance(),
            })
            .collect())
    }

    /// Where is `cloud`: the `k` nearest places of `db` ([`Localiser::describe_cloud`] then
    /// [`Localiser::search`] over all places).
    pub fn locate(&self, cloud: &Cloud, db: &DescriptorDb, k: usize) -> Result<Vec<Match>> {
        self.check_database(db)?;
        let descriptor = self.describe_cloud(cloud)?;
        self.search(db, &descriptor, k, None)
    }
}
