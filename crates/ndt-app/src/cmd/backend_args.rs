//! The search-backend options shared by `ndt index search` and `ndt locate`: `--exact`,
//! `--approximate` and `--nprobe N` (see [`ndt_index::DescriptorDb::default_backend`] for what
//! is used when none is given), and the build options of the approximate index used by
//! `ndt index build --approximate`.

use anyhow::{Result, bail};
use ndt_index::{Backend, DescriptorDb, IvfConfig, IvfParams, IvfStage};

/// Which search answers: exact, approximate, or the database's default.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct BackendArgs {
    /// Exact search even when the database has an approximate index.
    #[arg(long, conflicts_with_all = ["approximate", "nprobe"])]
    pub exact: bool,
    /// Search the database's approximate index (`ndt index build --approximate`): exact
    /// distances, but only within the lists each query probes. Default without --exact /
    /// --approximate: approximate when the database has an index and at least 10^6 places,
    /// exact otherwise.
    #[arg(long)]
    pub approximate: bool,
    /// Lists probed per query by the approximate search (implies --approximate; default 32).
    /// More lists: higher recall, slower.
    #[arg(long, value_name = "N")]
    pub nprobe: Option<usize>,
}

impl BackendArgs {
    /// The backend for `db`, or an error when an approximate search is asked of a database
    /// without a usable approximate index. Prints a note when the database's saved index is
    /// not used because it is damaged or stale.
    pub fn backend(&self, db: &DescriptorDb) -> Result<Backend> {
        if self.nprobe == Some(0) {
            bail!("--nprobe must be at least 1");
        }
        if self.exact {
            return Ok(Backend::Exact);
        }
        if self.approximate || self.nprobe.is_some() {
            db.require_approximate()
                .map_err(|e| anyhow::anyhow!("{}", ndt_app::one_line(&e.to_string())))?;
            let nprobe = self.nprobe.unwrap_or(IvfParams::default().nprobe);
            return Ok(Backend::Approximate(IvfParams { nprobe }));
        }
        if let Some(why) = db.approximate_error() {
            eprintln!(
                "note: approximate index not used: {}",
                ndt_app::one_line(why)
            );
        }
        Ok(db.default_backend())
    }
}

/// The approximate index options of `ndt index build`.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ApproximateBuildArgs {
    /// Also build the approximate index (an inverted file of k-means lists) into the database
    /// directory (`approximate.ivf`), for databases of 10^6 places and more.
    #[arg(long)]
    pub approximate: bool,
    /// Lists of the approximate index (default: 2 sqrt(places)).
    #[arg(long, value_name = "N", requires = "approximate")]
    pub lists: Option<usize>,
    /// Seed of the approximate index's k-means.
    #[arg(long, value_name = "S", default_value_t = 0, requires = "approximate")]
    pub approximate_seed: u64,
}

impl ApproximateBuildArgs {
    /// Builds the approximate index into `db` when asked, with a progress line on stderr.
    pub fn build_into(&self, db: &mut DescriptorDb) -> Result<()> {
        if !self.approximate {
            return Ok(());
        }
        let config = IvfConfig {
            lists: self.lists,
            seed: self.approximate_seed,
            ..IvfConfig::default()
        };
        let t = std::time::Instant::now();
        // One bar per stage: k-means iterations, then rows into lists.
        let mut bar: Option<(&str, indicatif::ProgressBar)> = None;
        let mut show = |unit: &'static str, done: usize, of: usize| {
            if bar.as_ref().is_none_or(|(u, _)| *u != unit) {
                if let Some((_, b)) = bar.take() {
                    b.finish_and_clear();
                }
                bar = Some((unit, ndt_app::progress::bar(of as u64, unit)));
            }
            if let Some((_, b)) = &bar {
                b.set_position(done as u64);
            }
        };
        let index = db.build_approximate(&config, &mut |stage| match stage {
            IvfStage::Train { done, of } => show("k-means iterations", done, of),
            IvfStage::Assign { done, of } => show("places into lists", done, of),
            IvfStage::Quantise => show("lists quantised", 0, 1),
        })?;
        if let Some((_, b)) = bar {
            b.finish_and_clear();
        }
        eprintln!(
            "approximate index: {} lists over {} places, {:.1} MB, built in {:.1} s",
            index.lists(),
            index.len(),
            index.bytes() as f64 / 1e6,
            t.elapsed().as_secs_f64()
        );
        Ok(())
    }
}
