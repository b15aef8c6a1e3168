//! Writes the bench's synthetic urban submaps (50.4k points, metres) as PointNetVLAD-style
//! `.bin` files (float64 x, y, z, little-endian), the input of the whole-process comparisons of
//! `ndt cells` with `benches/open3d_cells.py`.
//!
//! `cargo run --release -p ndt-sample --example submaps -- DIR [COUNT] [FIRST_SEED]` (default 200
//! submaps from seed 1000, seeds the tests and benches do not use).

#[path = "../../../benches/lib.rs"]
#[allow(dead_code)]
mod fixtures;

use std::io::Write;

fn main() -> std::io::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(dir) = args.first() else {
        eprintln!("usage: submaps DIR [COUNT] [FIRST_SEED]");
        std::process::exit(2);
    };
    let count: u64 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(200);
    let first: u64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(1000);
    let dir = std::path::Path::new(dir);
    std::fs::create_dir_all(dir)?;
    for seed in first..first + count {
        let cloud = fixtures::urban_submap(seed);
        let mut bytes = Vec::with_capacity(24 * cloud.len());
        for p in cloud.points() {
            for v in [p.x, p.y, p.z] {
                bytes.extend_from_slice(&v.to_le_bytes());
            }
        }
        std::fs::File::create(dir.join(format!("submap_{seed:05}.bin")))?.write_all(&bytes)?;
    }
    println!("{count} submaps in {}", dir.display());
    Ok(())
}
