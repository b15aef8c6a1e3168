//! The README's "Your own lidar" chain, run as written: its `ndt cells`, `ndt describe`,
//! `ndt index build` and `ndt locate` lines, taken from README.md, with `W` the committed
//! `data/models/small.safetensors`, on four generated scans in a temporary directory. The other
//! commands of the READMEs are checked against the parser (`src/main.rs`, `readme_commands`).

mod common;

use std::path::Path;
use std::process::Command;

use ndt_core::Cloud;
use ndt_data::cloud_io::{Encoding, write_pcd};

use common::Result;

const README: &str = include_str!("../../../README.md");
const MODEL: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../data/models/small.safetensors"
);

/// A 60 m street scene in metres, different for each `seed`: ground, two building fronts with
/// seed-dependent recesses, and poles at seed-dependent places; `n` points from an LCG.
fn street(n: usize, seed: u64) -> Result<Cloud> {
    let mut next = common::lcg(seed);
    let recess = 2.0 + 3.0 * (seed % 4) as f64;
    let poles: Vec<f64> = (0..6)
        .map(|i| -27.0 + 9.0 * i as f64 + seed as f64)
        .collect();
    let mut xyz = Vec::with_capacity(3 * n);
    for i in 0..n {
        let (x, h, noise) = (next() * 60.0 - 30.0, next() * 8.0, (next() - 0.5) * 0.04);
        let p = match i % 5 {
            0 | 1 => [x, next() * 24.0 - 12.0, noise],
            2 => {
                let y = if (x / 10.0).floor() as i64 % 2 == 0 {
                    12.0
                } else {
                    12.0 + recess
                };
                [x, y + noise, h]
            }
            3 => [x, -12.0 + noise, h * (0.6 + 0.05 * seed as f64)],
            _ => {
                let pole = poles[(next() * poles.len() as f64) as usize % poles.len()];
                let a = next() * std::f64::consts::TAU;
                [pole + 0.2 * a.cos(), -8.0 + 0.2 * a.sin(), h * 0.6]
            }
        };
        xyz.extend_from_slice(&p);
    }
    Ok(Cloud::from_xyz(&xyz)?)
}

/// The `ndt` commands of the README's "Your own lidar" block, in order.
fn own_lidar_commands() -> Result<Vec<Vec<String>>> {
    let start = README
        .find("## Your own lidar")
        .ok_or("README.md: no \"Your own lidar\" section")?;
    let section = &README[start..];
    let section = &section[..section[3..].find("\n## ").map_or(section.len(), |i| i + 3)];
    let commands = ndt_app::doc_commands::commands(section, &["ndt"])?;
    Ok(commands.into_iter().map(|c| c.argv).collect())
}

fn run_line(argv: &[String], dir: &Path) -> Result<String> {
    let args: Vec<&str> = argv[1..]
        .iter()
        .map(|w| if w == "W" { MODEL } else { w.as_str() })
        .collect();
    let out = Command::new(env!("CARGO_BIN_EXE_ndt"))
        .args(&args)
        .current_dir(dir)
        .output()?;
    if !out.status.success() {
        return Err(format!(
            "`{}` failed: {}",
            argv.join(" "),
            String::from_utf8_lossy(&out.stderr)
        )
        .into());
    }
    Ok(String::from_utf8(out.stdout)?)
}

#[test]
fn the_own_lidar_chain_runs_as_written_with_the_committed_model() -> Result<()> {
    let chain: Vec<Vec<String>> = own_lidar_commands()?
        .into_iter()
        .filter(|argv| {
            matches!(
                argv.get(1).map(String::as_str),
                Some("cells" | "describe" | "index" | "locate")
            )
        })
        .collect();
    let names: Vec<&str> = chain.iter().map(|a| a[1].as_str()).collect();
    assert_eq!(
        names,
        ["cells", "describe", "index", "locate", "index"],
        "{chain:?}"
    );

    // What the README's lines read: scans/, places.csv and query.pcd (a copy of scan 1).
    let dir = tempfile::tempdir()?;
    let scans = dir.path().join("scans");
    std::fs::create_dir(&scans)?;
    let mut places = String::from("file,run,timestamp,northing,easting\n");
    for i in 0..4u64 {
        let name = format!("scan_{i:03}.pcd");
        write_pcd(&scans.join(&name), &street(24_000, i)?, Encoding::Binary)?;
        let t = 1_415_984_726_474_530 + i * 1_000_000;
        places.push_str(&format!(
            "{name},day1,{t},{},620139.5\n",
            5_735_678.0 + 40.0 * i as f64
        ));
    }
    std::fs::write(dir.path().join("places.csv"), places)?;
    std::fs::copy(scans.join("scan_001.pcd"), dir.path().join("query.pcd"))?;

    let mut stdout = String::new();
    for argv in &chain {
        if argv[1..3] == ["index", "search"] {
            // q.npy: the descriptors of scans 2 and 0, as `ndt describe` wrote them.
            let db = ndt_index::Descriptors::read_npy(&dir.path().join("db.npy"))?;
            let q: Vec<f32> = [db.row(2), db.row(0)].concat();
            ndt_index::Descriptors::from_vec(q, db.dim(), "q")?
                .write_npy(&dir.path().join("q.npy"))?;
            run_line(argv, dir.path())?;
        } else {
            stdout = run_line(argv, dir.path())?;
        }
    }
    // `ndt index search`: each query row finds itself first; 4 places, so -1 after rank 4.
    let npz = std::fs::read(dir.path().join("r.npz"))?;
    let mut zip = zip::ZipArchive::new(std::io::Cursor::new(npz))?;
    let mut indices = Vec::new();
    std::io::Read::read_to_end(&mut zip.by_name("indices.npy")?, &mut indices)?;
    let data = &indices[indices.len() - 2 * 25 * 8..];
    let index = |q: usize, rank: usize| {
        let at = (q * 25 + rank) * 8;
        i64::from_le_bytes(data[at..at + 8].try_into().unwrap_or_default())
    };
    assert_eq!((index(0, 0), index(1, 0)), (2, 0));
    assert_eq!((index(0, 4), index(1, 24)), (-1, -1));
    // The committed model's cell count, in every file `ndt cells` wrote.
    for i in 0..4 {
        let cells = dir.path().join(format!("cells/scan_{i:03}_ndt.bin"));
        assert_eq!(ndt_data::cell_io::read_official_cells(&cells)?.len(), 1000);
    }
    // `ndt locate`: one JSON line; the query is scan 1, so scan 1's place comes first, at a
    // distance of (almost) zero: the same cells, described in a batch of 4 and of 1.
    let lines: Vec<&str> = stdout.lines().collect();
    assert_eq!(lines.len(), 1, "{stdout}");
    let line: serde_json::Value = serde_json::from_str(lines[0])?;
    let matches = line["matches"].as_array().ok_or("no matches")?;
    assert_eq!(matches.len(), 4, "--top-k 5 over 4 places: {line}");
    let first = &matches[0];
    assert_eq!(first["file"], "scan_001.pcd", "{line}");
    assert_eq!(first["northing_m"], 5_735_718.0);
    assert_eq!(first["timestamp"], 1_415_984_727_474_530u64);
    let d0 = first["distance"].as_f64().ok_or("distance")?;
    let d1 = matches[1]["distance"].as_f64().ok_or("distance")?;
    assert!(d0 < 1e-3 && d0 < d1, "{line}");
    assert!(
        line["timings_ms"]["total"].as_f64().is_some(),
        "--timings: {line}"
    );
    Ok(())
}
