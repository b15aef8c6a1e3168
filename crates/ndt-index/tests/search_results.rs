//! `SearchResults`: the `.npz` and JSON files of a batch search, read back here with the zip
//! crate and a hand parse of each `.npy` member (the header as numpy writes it), against
//! brute force over the same rows.

use std::io::Read;

use ndt_index::{
    Backend, DescriptorDb, Descriptors, PlaceMeta, Position, SearchResults, Timestamp, brute_force,
};
use ndt_testkit::Lcg;

type Result<T> = std::result::Result<T, Box<dyn std::error::Error>>;

fn random_rows(n: usize, dim: usize, seed: u64) -> Vec<f32> {
    let mut rng = Lcg::new(seed);
    (0..n * dim).map(|_| rng.signed_f32()).collect()
}

fn db_of(n: usize, dim: usize) -> Result<DescriptorDb> {
    let places = (0..n)
        .map(|i| PlaceMeta {
            run: format!("run{}", i % 3),
            file: format!("run{}/{i}.bin", i % 3),
            timestamp: Timestamp::from_micros(1_000 + i as i64),
            position: Position::new(10.0 * i as f64, -(i as f64)),
        })
        .collect();
    Ok(DescriptorDb::from_parts(
        Descriptors::from_vec(random_rows(n, dim, 3), dim, "db")?,
        places,
    )?)
}

/// The members of an npz file: name -> (npy header dict, data bytes).
fn npz_members(bytes: &[u8]) -> Result<Vec<(String, String, Vec<u8>)>> {
    let mut zip = zip::ZipArchive::new(std::io::Cursor::new(bytes))?;
    let mut out = Vec::new();
    for i in 0..zip.len() {
        let mut f = zip.by_index(i)?;
        assert_eq!(f.compression(), zip::CompressionMethod::Stored);
        let name = f.name()?.to_string();
        let mut b = Vec::new();
        f.read_to_end(&mut b)?;
        assert_eq!(&b[..8], b"\x93NUMPY\x01\x00", "{name}");
        let len = u16::from_le_bytes([b[8], b[9]]) as usize;
        assert_eq!((10 + len) % 64, 0, "{name}: header not padded to 64");
        let header = std::str::from_utf8(&b[10..10 + len])?;
        assert!(header.ends_with('\n'));
        out.push((name, header.trim_end().to_string(), b[10 + len..].to_vec()));
    }
    Ok(out)
}

#[test]
fn npz_holds_brute_force_neighbours_as_numpy_writes_them() -> Result<()> {
    let (n, dim, m, k) = (200, 16, 7, 5);
    let db = db_of(n, dim)?;
    let queries = random_rows(m, dim, 9);
    let q = Descriptors::from_vec(queries.clone(), dim, "queries")?;
    let results = SearchResults::new(db.search(&q, k, Backend::Exact)?, k)?;
    let members = npz_members(&results.npz_bytes()?)?;
    let names: Vec<&str> = members.iter().map(|(n, _, _)| n.as_str()).collect();
    assert_eq!(names, ["indices.npy", "distances.npy"]);
    let shape = format!("'shape': ({m}, {k}), }}");
    let (_, h_i, d_i) = &members[0];
    assert!(
        h_i.starts_with("{'descr': '<i8', 'fortran_order': False, ")
            && h_i.trim_end().ends_with(&shape),
        "{h_i}"
    );
    let (_, h_d, d_d) = &members[1];
    assert!(
        h_d.starts_with("{'descr': '<f8', 'fortran_order': False, "),
        "{h_d}"
    );
    assert!(h_d.trim_end().ends_with(&shape), "{h_d}");
    let indices: Vec<i64> = d_i
        .chunks_exact(8)
        .map(|c| i64::from_le_bytes(c.try_into().unwrap_or_default()))
        .collect();
    let distances: Vec<f64> = d_d
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().unwrap_or_default()))
        .collect();
    assert_eq!((indices.len(), distances.len()), (m * k, m * k));
    for (i, query) in queries.chunks_exact(dim).enumerate() {
        let want = brute_force(db.descriptors().as_slice(), dim, query, k);
        for (j, w) in want.iter().enumerate() {
            assert_eq!(indices[i * k + j], w.index as i64, "query {i} rank {j}");
            // Euclidean, not squared.
            let d = distances[i * k + j];
            assert!((d * d - w.squared_distance).abs() <= 1e-9 * w.squared_distance.max(1.0));
        }
    }
    Ok(())
}

#[test]
fn short_rows_are_padded_and_json_carries_the_places() -> Result<()> {
    let (n, dim, k) = (3, 4, 5);
    let db = db_of(n, dim)?;
    let q = Descriptors::from_vec(random_rows(2, dim, 4), dim, "queries")?;
    let results = SearchResults::new(db.search(&q, k, Backend::Exact)?, k)?;
    let indices = results.indices();
    let distances = results.distances();
    for row in 0..2 {
        let mut seen: Vec<i64> = indices[row * k..row * k + n].to_vec();
        seen.sort_unstable();
        assert_eq!(seen, [0, 1, 2]);
        assert_eq!(&indices[row * k + n..(row + 1) * k], &[-1, -1]);
        assert!(
            distances[row * k + n..(row + 1) * k]
                .iter()
                .all(|d| d.is_infinite())
        );
    }
    let json = results.to_json(Some(db.places()));
    assert_eq!(json["k"], 5);
    let first = &json["queries"][1]["neighbours"][0];
    let row = first["index"].as_u64().ok_or("index")? as usize;
    assert_eq!(first["rank"], 1);
    assert_eq!(first["file"], format!("run{}/{row}.bin", row % 3));
    assert_eq!(first["northing_m"], 10.0 * row as f64);
    assert_eq!(first["timestamp"], 1_000 + row as i64);
    assert_eq!(
        json["queries"][1]["neighbours"]
            .as_array()
            .ok_or("array")?
            .len(),
        n
    );
    // Files are written whole.
    let dir = tempfile::tempdir()?;
    results.write_npz(&dir.path().join("r.npz"))?;
    results.write_json(&dir.path().join("r.json"), Some(db.places()))?;
    let back: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("r.json"))?)?;
    assert_eq!(back, json);
    assert_eq!(
        std::fs::read(dir.path().join("r.npz"))?,
        results.npz_bytes()?
    );
    Ok(())
}

#[test]
fn rows_longer_than_k_are_refused() -> Result<()> {
    let db = db_of(10, 4)?;
    let q = Descriptors::from_vec(random_rows(1, 4, 5), 4, "queries")?;
    let rows = db.search(&q, 3, Backend::Exact)?;
    let err = SearchResults::new(rows, 2).expect_err("3 neighbours for k = 2");
    assert!(err.to_string().contains("more than k = 2"), "{err}");
    Ok(())
}
