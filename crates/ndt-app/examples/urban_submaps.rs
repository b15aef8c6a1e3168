//! Writes `N` deterministic dense urban submaps (the `ndt_benches::urban_submap` fixture of the
//! criterion benches: about 50,000 points over 20 m of street, in metres) as PointNetVLAD-style
//! float64 `.bin` files `<DIR>/submap_<seed>.bin`, seeds 0..N, to time `ndt cells` on them:
//!
//! ```text
//! cargo run --release -p ndt-app --example urban_submaps -- /tmp/urban_submaps 100
//! target/release/ndt cells /tmp/urban_submaps --output /tmp/urban_cells
//! ```

use std::path::PathBuf;

use anyhow::{Context, Result};
use rayon::prelude::*;

fn main() -> Result<()> {
    let mut args = std::env::args().skip(1);
    let dir = PathBuf::from(args.next().context("usage: urban_submaps DIR [N=100]")?);
    let n: u64 = match args.next() {
        Some(s) => s
            .parse()
            .with_context(|| format!("N = {s:?} is not a count"))?,
        None => 100,
    };
    (0..n).into_par_iter().try_for_each(|seed| {
        let cloud = ndt_benches::urban_submap(seed);
        let path = dir.join(format!("submap_{seed:03}.bin"));
        ndt_data::cloud_io::write_pointnetvlad_bin(&path, &cloud)
            .with_context(|| format!("writing {}", path.display()))
    })?;
    println!("wrote {n} submaps to {}", dir.display());
    Ok(())
}
