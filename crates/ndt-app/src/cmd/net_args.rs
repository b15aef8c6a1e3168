//! Shared by the subcommands that run the network (`describe`, `export`, `locate`,
//! `loop-closure`): the `--weights` / `--net-config` arguments (required weights, or weights
//! that default to a committed model: [`DefaultNetArgs`]), loading the network from them, and
//! cell files as network rows.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use ndt_core::NdtCell;
use ndt_data::cell_io::read_cells_checked;
use ndt_net::{FrozenNet, parse_net_config};
use ndt_pipeline::DefaultModel;

/// `--weights FILE [--net-config paper|small|official-small|JSON]`.
#[derive(Debug, Clone, clap::Args)]
pub struct NetArgs {
    /// Network weights: own safetensors (config in the metadata) or an official `.pth.tar`.
    #[arg(long, value_name = "FILE")]
    pub weights: PathBuf,
    /// Network sizes: a preset (paper, small, official-small), inline JSON or a JSON file.
    /// Default: the config stored in the weights, else paper.
    #[arg(long, value_name = "PRESET|JSON")]
    pub net_config: Option<String>,
}

/// `[--weights FILE] [--net-config paper|small|official-small|JSON]`: without `--weights`, the
/// committed model for the command's input ([`DefaultModel::find`]).
#[derive(Debug, Clone, clap::Args)]
pub struct DefaultNetArgs {
    /// Network weights: own safetensors (config in the metadata) or an official `.pth.tar`.
    /// Default: the committed model for the input, `small_metric.safetensors` for clouds in
    /// metres, `small.safetensors` for normalised benchmark clouds (from $NDT_MODELS_DIR,
    /// beside the executable or the source tree's data/models).
    #[arg(long, value_name = "FILE")]
    pub weights: Option<PathBuf>,
    /// Network sizes: a preset (paper, small, official-small), inline JSON or a JSON file.
    /// Default: the config stored in the weights, else paper.
    #[arg(long, value_name = "PRESET|JSON")]
    pub net_config: Option<String>,
}

impl DefaultNetArgs {
    /// These arguments with the weights made explicit: `--weights`, or `default`'s file (named
    /// on stderr, so a run says which model it used).
    pub fn resolve(&self, default: DefaultModel) -> Result<NetArgs> {
        let weights = match &self.weights {
            Some(w) => w.clone(),
            None => {
                let path = default.find()?;
                eprintln!(
                    "weights: {} ({}; --weights FILE to choose another)",
                    path.display(),
                    default.describe()
                );
                path
            }
        };
        Ok(NetArgs {
            weights,
            net_config: self.net_config.clone(),
        })
    }
}

impl NetArgs {
    /// Loads the network on the CPU, frozen for inference (weights packed once for this CPU's
    /// kernels).
    pub fn load(&self) -> Result<FrozenNet> {
        let config = self
            .net_config
            .as_deref()
            .map(parse_net_config)
            .transpose()
            .context("--net-config")?;
        ndt_app::eval::load(&self.weights, config)
    }

    /// Adds the files these arguments read (`--weights`, a `--net-config` JSON file) to the
    /// inputs no output may overwrite.
    pub fn guard(&self, guard: &mut ndt_fs::InputGuard) {
        guard.add_as("--weights", &self.weights);
        if let Some(c) = self.net_config_file() {
            guard.add_as("--net-config", c);
        }
    }

    /// `--net-config` when it names an existing file (not a preset or inline JSON).
    fn net_config_file(&self) -> Option<&Path> {
        self.net_config
            .as_deref()
            .map(Path::new)
            .filter(|p| p.is_file())
    }
}

/// Reads a cell file: `.ndt` (own format), anything else as an official `[N, 12]` float64 file;
/// every covariance must be symmetric and positive semi-definite ([`read_cells_checked`]).
pub fn read_cells(path: &Path) -> Result<Vec<NdtCell>> {
    Ok(read_cells_checked(path)?)
}

/// Reads a cell file ([`read_cells`]) for a network of `n_cells` cells: an error naming `path`
/// if it holds another number.
pub fn read_cells_for(path: &Path, n_cells: usize) -> Result<Vec<NdtCell>> {
    let cells = read_cells(path)?;
    if cells.len() != n_cells {
        anyhow::bail!(
            "{}: {} cells, but the network expects {n_cells} (weights of another cell count?)",
            path.display(),
            cells.len()
        );
    }
    Ok(cells)
}
