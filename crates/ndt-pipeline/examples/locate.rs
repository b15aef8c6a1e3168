//! Scan -> descriptor -> place with the pipeline's `Localiser`: the README's example as a
//! program.
//!
//! ```text
//! cargo run --release -p ndt-pipeline --example locate [-- WEIGHTS MAP_DIR SCAN]
//! ```
//!
//! Defaults: the committed small model, the example map and query of `data/examples/`
//! (`pointnetvlad` sampler preset: the small model takes normalised benchmark clouds).

use ndt_pipeline::{Localiser, PipelineError, SamplerConfig, load_map, read_cloud};

fn main() -> Result<(), PipelineError> {
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/../../");
    let mut args = std::env::args().skip(1);
    let mut arg = |default: &str| args.next().unwrap_or_else(|| format!("{root}{default}"));
    let (weights, map, scan) = (
        arg("data/models/small.safetensors"),
        arg("data/examples/map"),
        arg("data/examples/query.bin"),
    );
    let localiser = Localiser::open(&weights, SamplerConfig::pointnetvlad())?;
    let map = load_map(&map)?;
    let scan = read_cloud(&scan)?;
    for m in localiser.locate(&scan, &map, 3)? {
        println!(
            "{}. {} at {:.1} N, {:.1} E (distance {:.3})",
            m.rank,
            m.place.file,
            m.place.position.northing_m,
            m.place.position.easting_m,
            m.distance
        );
    }
    Ok(())
}
