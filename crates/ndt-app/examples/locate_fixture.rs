//! Writes the inputs for timing `ndt locate`: random-weight networks (paper and small presets,
//! safetensors with their config, ~80 MB for paper: keep them out of the repository) and a
//! database of `N` random unit 256-d descriptors at random positions in a 10 km square.
//!
//! ```text
//! cargo run --release -p ndt-app --example locate_fixture -- /tmp/locate 10000
//! cargo run --release -p ndt-app --example urban_submaps -- /tmp/locate/clouds 3
//! target/release/ndt locate --weights /tmp/locate/paper.safetensors --index /tmp/locate/db \
//!     /tmp/locate/clouds/submap_000.bin --timings
//! ```
//!
//! With a third argument `ablations`, also writes `DIR/ablations/{full,P,C,noT}.safetensors`:
//! random small-preset networks of the Table II variants, for smoke-testing
//! `cargo xtask eval --ablations`.

use std::path::PathBuf;

use anyhow::{Context, Result};
use ndt_index::{DescriptorDb, Descriptors, PlaceMeta};
use ndt_net::{InputMode, NdtTransformer, NetConfig};
use rand::{Rng, SeedableRng};

fn main() -> Result<()> {
    let mut args = std::env::args().skip(1);
    let dir = PathBuf::from(args.next().context("usage: locate_fixture DIR [N=10000]")?);
    let n: usize = match args.next() {
        Some(s) => s
            .parse()
            .with_context(|| format!("N = {s:?} is not a count"))?,
        None => 10_000,
    };
    std::fs::create_dir_all(&dir)?;
    for (name, cfg) in [("paper", NetConfig::paper()), ("small", NetConfig::small())] {
        let path = dir.join(format!("{name}.safetensors"));
        NdtTransformer::new(cfg, &candle_core::Device::Cpu)?.save(&path)?;
        println!("wrote {}", path.display());
    }
    if args.next().as_deref() == Some("ablations") {
        let ablations = dir.join("ablations");
        std::fs::create_dir_all(&ablations)?;
        let small = NetConfig::small;
        let variants = [
            ("full", small()),
            (
                "P",
                NetConfig {
                    input: InputMode::MeansOnly,
                    ..small()
                },
            ),
            (
                "C",
                NetConfig {
                    input: InputMode::CovOnly,
                    tnet: false,
                    ..small()
                },
            ),
            (
                "noT",
                NetConfig {
                    tnet: false,
                    ..small()
                },
            ),
        ];
        for (name, cfg) in variants {
            let path = ablations.join(format!("{name}.safetensors"));
            NdtTransformer::new(cfg, &candle_core::Device::Cpu)?.save(&path)?;
            println!("wrote {}", path.display());
        }
    }
    let dim = 256;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let mut data = Vec::with_capacity(n * dim);
    let mut places = Vec::with_capacity(n);
    for i in 0..n {
        let row: Vec<f32> = (0..dim).map(|_| rng.random::<f32>() - 0.5).collect();
        let norm = row.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-12);
        data.extend(row.iter().map(|v| v / norm));
        places.push(PlaceMeta {
            run: "random".into(),
            file: format!("place_{i:05}"),
            timestamp: ndt_index::Timestamp::from_micros(i as i64),
            // Northing drawn before easting, as before.
            position: ndt_index::Position::new(
                rng.random::<f64>() * 10_000.0,
                rng.random::<f64>() * 10_000.0,
            ),
        });
    }
    let db = DescriptorDb::from_parts(Descriptors::from_vec(data, dim, "random")?, places)?;
    let db_dir = dir.join("db");
    std::fs::create_dir_all(&db_dir)?;
    db.save(&db_dir)?;
    println!("wrote {} ({n} places, dim {dim})", db_dir.display());
    Ok(())
}
