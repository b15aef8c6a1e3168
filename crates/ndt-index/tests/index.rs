//! Search backends against a brute-force scan, the on-disk format, and bad input.

use std::path::Path;

use ndt_index::{
    Backend, DescriptorDb, Descriptors, IndexError, Neighbour, PlaceMeta, Position, Timestamp,
    brute_force, search_exact,
};
use proptest::prelude::*;
use rand::{Rng, SeedableRng};

type Result<T> = std::result::Result<T, IndexError>;

fn place(i: usize) -> PlaceMeta {
    PlaceMeta {
        run: format!("run{}", i % 3),
        file: format!("oxford/run{}/pointcloud_20m/{i}.bin", i % 3),
        timestamp: Timestamp::from_micros(1_400_000_000_000_000 + i as i64),
        position: Position::new(10.0 * i as f64, -5.0 * i as f64),
    }
}

fn db_of(data: Vec<f32>, dim: usize) -> Result<DescriptorDb> {
    let d = Descriptors::from_vec(data, dim, "db")?;
    let places = (0..d.rows()).map(place).collect();
    DescriptorDb::from_parts(d, places)
}

fn reference(db: &[f32], queries: &[f32], dim: usize, k: usize) -> Vec<Vec<Neighbour>> {
    queries
        .chunks_exact(dim)
        .map(|q| brute_force(db, dim, q, k))
        .collect()
}

/// Values on a coarse grid (many exact ties) or continuous.
fn values(n: usize, coarse: bool) -> impl Strategy<Value = Vec<f32>> {
    let v = if coarse {
        (-2i32..=2).prop_map(|x| x as f32 * 0.5).boxed()
    } else {
        (-100.0f32..100.0).boxed()
    };
    proptest::collection::vec(v, n)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    #[test]
    fn both_backends_agree_with_brute_force(
        dim in prop::sample::select(vec![1usize, 2, 3, 8, 16]),
        n in 0usize..200,
        m in 1usize..12,
        k in 1usize..30,
        coarse in any::<bool>(),
        seed in any::<u64>(),
    ) {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let draw = |rng: &mut rand_chacha::ChaCha8Rng, len: usize| -> Vec<f32> {
            (0..len).map(|_| if coarse { rng.random_range(-2i32..=2) as f32 * 0.5 } else { rng.random_range(-100.0f32..100.0) }).collect()
        };
        let data = draw(&mut rng, n * dim);
        // Some queries equal to database rows (zero distances, exact ties).
        let mut qs = draw(&mut rng, m * dim);
        if n > 0 {
            qs[..dim].copy_from_slice(&data[..dim]);
        }
        let db = db_of(data.clone(), dim).map_err(|e| TestCaseError::fail(e.to_string()))?;
        let q = Descriptors::from_vec(qs.clone(), dim, "q").map_err(|e| TestCaseError::fail(e.to_string()))?;
        let want = reference(&data, &qs, dim, k);
        let exact = db.search(&q, k, Backend::Exact).map_err(|e| TestCaseError::fail(e.to_string()))?;
        let kd = db.search(&q, k, Backend::KdTree).map_err(|e| TestCaseError::fail(e.to_string()))?;
        prop_assert_eq!(&exact, &want);
        prop_assert_eq!(&kd, &want);
    }

    #[test]
    fn radius_filter_is_a_filtered_brute_force(
        data in values(40 * 3, true),
        q in values(3, false),
        k in 1usize..10,
        radius_m in 0.0f64..200.0,
    ) {
        let db = db_of(data.clone(), 3).map_err(|e| TestCaseError::fail(e.to_string()))?;
        let got = db.search_near(&q, k, Position::new(100.0, -50.0), radius_m).map_err(|e| TestCaseError::fail(e.to_string()))?;
        let mut want: Vec<Neighbour> = brute_force(&data, 3, &q, 40)
            .into_iter()
            .filter(|nb| {
                let p = &db.places()[nb.index];
                (p.position.northing_m - 100.0).hypot(p.position.easting_m + 50.0) <= radius_m + 1e-9
            })
            .collect();
        want.truncate(k);
        prop_assert_eq!(got, want);
    }
}

/// Many blocks of the batched scan, near-duplicate rows and large norms: the exact result
/// must still equal the brute force (margin + f64 recomputation).
#[test]
fn exact_search_over_several_blocks_matches_brute_force() -> Result<()> {
    let dim = 32;
    let n = 3 * 1024 + 77;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let mut data: Vec<f32> = (0..n * dim)
        .map(|_| 1000.0 + rng.random_range(-1.0f32..1.0))
        .collect();
    // Rows 2000.. copy row 5 with a tiny offset: ties and near-ties across blocks.
    for r in 2000..2040 {
        for c in 0..dim {
            data[r * dim + c] = data[5 * dim + c] + if r % 2 == 0 { 0.0 } else { 1e-4 };
        }
    }
    let mut qs: Vec<f32> = (0..50 * dim)
        .map(|_| 1000.0 + rng.random_range(-1.0f32..1.0))
        .collect();
    qs[..dim].copy_from_slice(&data[5 * dim..6 * dim]);
    let got = search_exact(&data, &qs, dim, 25);
    assert_eq!(got, reference(&data, &qs, dim, 25));
    // Row 5 and the 20 exact copies come first, in index order.
    let first: Vec<usize> = got[0].iter().take(21).map(|nb| nb.index).collect();
    let mut expect = vec![5];
    expect.extend((2000..2040).step_by(2));
    assert_eq!(first, expect);
    Ok(())
}

#[test]
fn k_larger_than_the_database_returns_everything_sorted() -> Result<()> {
    let db = db_of(vec![3.0, 1.0, 2.0, 1.0], 1)?;
    let q = Descriptors::from_vec(vec![1.0], 1, "q")?;
    for backend in [Backend::Exact, Backend::KdTree] {
        let idx: Vec<usize> = db.search(&q, 10, backend)?[0]
            .iter()
            .map(|n| n.index)
            .collect();
        assert_eq!(idx, [1, 3, 2, 0], "{backend:?}");
    }
    Ok(())
}

#[test]
fn save_load_add_round_trip_memory_mapped() -> Result<()> {
    let dir = tempfile::tempdir().map_err(|source| IndexError::Io {
        path: "tmp".into(),
        source,
    })?;
    let mut db = db_of((0..40).map(|x| x as f32).collect(), 4)?;
    db.save(dir.path())?;
    let mut back = DescriptorDb::load(dir.path())?;
    assert!(back.descriptors().is_mapped());
    assert_eq!(back.descriptors().as_slice(), db.descriptors().as_slice());
    assert_eq!(back.places(), db.places());
    let extra = Descriptors::from_vec(vec![0.5; 8], 4, "extra")?;
    back.add(&extra, vec![place(10), place(11)])?;
    db.add(&extra, vec![place(10), place(11)])?;
    assert!(!back.descriptors().is_mapped());
    assert_eq!(back.len(), 12);
    back.save(dir.path())?;
    let again = DescriptorDb::load(dir.path())?;
    assert_eq!(again.descriptors().as_slice(), db.descriptors().as_slice());
    assert_eq!(again.places(), db.places());
    let names: Vec<_> = std::fs::read_dir(dir.path())
        .map_err(|source| IndexError::Io {
            path: dir.path().into(),
            source,
        })?
        .filter_map(|e| e.ok().map(|e| e.file_name().to_string_lossy().into_owned()))
        .collect();
    assert_eq!(names.len(), 2, "{names:?}");
    Ok(())
}

fn npy_bytes(descr: &str, shape: &str, payload: &[u8]) -> Vec<u8> {
    let dict = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}");
    let mut h = dict.into_bytes();
    while (10 + h.len() + 1) % 64 != 0 {
        h.push(b' ');
    }
    h.push(b'\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(h.len() as u16).to_le_bytes());
    out.extend_from_slice(&h);
    out.extend_from_slice(payload);
    out
}

fn write(path: &Path, bytes: &[u8]) -> Result<()> {
    std::fs::write(path, bytes).map_err(|source| IndexError::Io {
        path: path.into(),
        source,
    })
}

#[test]
fn npy_dtypes_and_bad_files() -> Result<()> {
    let dir = tempfile::tempdir().map_err(|source| IndexError::Io {
        path: "tmp".into(),
        source,
    })?;
    let p = dir.path().join("m.npy");
    let f8: Vec<u8> = [1.0f64, 2.0, 3.0, 4.0]
        .iter()
        .flat_map(|x| x.to_le_bytes())
        .collect();
    write(&p, &npy_bytes("<f8", "(2, 2)", &f8))?;
    let d = Descriptors::read_npy(&p)?;
    assert_eq!(
        (d.rows(), d.dim(), d.as_slice()),
        (2, 2, &[1.0f32, 2.0, 3.0, 4.0][..])
    );
    assert!(!d.is_mapped());
    let f4be: Vec<u8> = [1.0f32, 2.0].iter().flat_map(|x| x.to_be_bytes()).collect();
    write(&p, &npy_bytes(">f4", "(1, 2)", &f4be))?;
    assert_eq!(Descriptors::read_npy(&p)?.as_slice(), &[1.0, 2.0]);

    let nan: Vec<u8> = [1.0f32, 2.0, f32::NAN, 4.0]
        .iter()
        .flat_map(|x| x.to_le_bytes())
        .collect();
    write(&p, &npy_bytes("<f4", "(2, 2)", &nan))?;
    let err = Descriptors::read_npy(&p).expect_err("NaN");
    assert_eq!(
        err.to_string(),
        format!(
            "{}: row 1, column 0 is NaN (descriptors must be finite)",
            p.display()
        )
    );

    write(&p, &npy_bytes("<f4", "(3, 2)", &nan))?;
    let err = Descriptors::read_npy(&p).expect_err("short");
    assert!(
        err.to_string()
            .contains("shape (3, 2) needs 24 data bytes, the file has 16"),
        "{err}"
    );
    write(&p, &npy_bytes("<i4", "(2, 2)", &nan))?;
    assert!(
        Descriptors::read_npy(&p)
            .expect_err("int")
            .to_string()
            .contains("unsupported dtype \"<i4\"")
    );
    write(&p, &npy_bytes("<f4", "(2, 2, 1)", &nan))?;
    assert!(
        Descriptors::read_npy(&p)
            .expect_err("3-D")
            .to_string()
            .contains("expected a 2-D matrix")
    );
    write(&p, b"not numpy")?;
    assert!(
        Descriptors::read_npy(&p)
            .expect_err("magic")
            .to_string()
            .contains("not an npy file")
    );
    Ok(())
}

#[test]
fn mismatches_are_clear_errors() -> Result<()> {
    let db = db_of(vec![0.0; 12], 4)?;
    let q = Descriptors::from_vec(vec![0.0; 3], 3, "q")?;
    let err = db.search(&q, 1, Backend::Exact).expect_err("dim");
    assert_eq!(
        err.to_string(),
        "query vs database: dimension 3, expected 4"
    );
    let err = db
        .search_near(&[0.0; 4], 1, Position::default(), -1.0)
        .expect_err("radius");
    assert!(err.to_string().contains("radius -1 m"), "{err}");
    let err =
        DescriptorDb::from_parts(Descriptors::from_vec(vec![0.0; 8], 4, "d")?, vec![place(0)])
            .expect_err("rows");
    assert_eq!(err.to_string(), "descriptors vs places: 2 rows, expected 1");
    let err = Descriptors::from_vec(vec![1.0, f32::INFINITY], 2, "query").expect_err("inf");
    assert_eq!(
        err.to_string(),
        "query: row 0, column 1 is inf (descriptors must be finite)"
    );
    let db5 = db_of(vec![0.0; 10], 5)?;
    let q5 = Descriptors::from_vec(vec![0.0; 5], 5, "q")?;
    assert!(matches!(
        db5.search(&q5, 1, Backend::KdTree),
        Err(IndexError::UnsupportedKdTreeDim { dim: 5, .. })
    ));
    Ok(())
}

#[test]
fn truncated_or_missing_places_file_is_an_error_naming_it() -> Result<()> {
    let dir = tempfile::tempdir().map_err(|source| IndexError::Io {
        path: "tmp".into(),
        source,
    })?;
    db_of((0..8).map(|x| x as f32).collect(), 4)?.save(dir.path())?;
    let json = dir.path().join("places.json");
    let bytes = std::fs::read(&json).map_err(|source| IndexError::Io {
        path: json.clone(),
        source,
    })?;
    write(&json, &bytes[..bytes.len() / 2])?;
    let err = DescriptorDb::load(dir.path()).err().map(|e| e.to_string());
    let err = err.unwrap_or_default();
    assert!(err.contains("places.json"), "{err}");
    write(&json, b"{\"format\": 3}")?;
    let err = DescriptorDb::load(dir.path()).err().map(|e| e.to_string());
    assert!(
        err.as_deref().unwrap_or_default().contains("places.json"),
        "{err:?}"
    );
    std::fs::remove_file(&json).map_err(|source| IndexError::Io {
        path: json.clone(),
        source,
    })?;
    let err = DescriptorDb::load(dir.path()).err().map(|e| e.to_string());
    assert!(
        err.as_deref().unwrap_or_default().contains("places.json"),
        "{err:?}"
    );
    Ok(())
}

/// The kept screening copy follows every change: rows added one partial group at a time, then
/// a save and a memory-mapped load, each searched against the brute force (one query and a
/// batch).
#[test]
fn kept_norms_and_codes_follow_add_and_load() -> Result<()> {
    let dim = 19;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(21);
    let mut all: Vec<f32> = Vec::new();
    let mut db = DescriptorDb::new(dim);
    let qs: Vec<f32> = (0..5 * dim)
        .map(|_| rng.random_range(-1.0f32..1.0))
        .collect();
    let q = Descriptors::from_vec(qs.clone(), dim, "q")?;
    let q1 = Descriptors::from_vec(qs[..dim].to_vec(), dim, "q1")?;
    for step in [1usize, 15, 16, 17, 300] {
        let rows: Vec<f32> = (0..step * dim)
            .map(|_| rng.random_range(-1.0f32..1.0))
            .collect();
        let start = all.len() / dim;
        all.extend_from_slice(&rows);
        db.add(
            &Descriptors::from_vec(rows, dim, "rows")?,
            (start..start + step).map(place).collect(),
        )?;
        assert_eq!(db.quantised().rows(), db.len());
        assert_eq!(
            db.search(&q, 7, Backend::Exact)?,
            reference(&all, &qs, dim, 7)
        );
        assert_eq!(
            db.search(&q1, 7, Backend::Exact)?,
            reference(&all, &qs[..dim], dim, 7)
        );
    }
    let norm0: f64 = all[..dim].iter().map(|&x| x as f64 * x as f64).sum();
    let kept = db.quantised().norm2(0).map(f64::from).unwrap_or(f64::NAN);
    assert!((kept - norm0).abs() <= 1e-6 * norm0, "{kept} vs {norm0}");
    let dir = tempfile::tempdir().map_err(|source| IndexError::Io {
        path: "tmp".into(),
        source,
    })?;
    db.save(dir.path())?;
    let back = DescriptorDb::load(dir.path())?;
    assert!(back.descriptors().is_mapped());
    assert_eq!(
        back.search(&q, 30, Backend::Exact)?,
        reference(&all, &qs, dim, 30)
    );
    // ExactIndex over the same rows, and its shape errors.
    let index = ndt_index::ExactIndex::new(&all, dim)?;
    assert_eq!(index.search(&qs, 3)?, reference(&all, &qs, dim, 3));
    assert!(index.search(&qs[..dim - 1], 3).is_err());
    assert!(ndt_index::ExactIndex::new(&all[..dim + 1], dim).is_err());
    assert!(ndt_index::ExactIndex::new(&[f32::NAN; 4], 2).is_err());
    Ok(())
}

/// `places.json` as the build before `ndt-places` wrote it (serde_json pretty, flat rows): it
/// loads into typed positions and timestamps, and saving gives the same bytes back.
#[test]
fn places_file_of_the_old_format_loads_and_saves_identically() -> Result<()> {
    const OLD: &str = r#"{
  "format": "ndt-descriptor-db",
  "version": 1,
  "dim": 2,
  "places": [
    {
      "run": "run0",
      "file": "oxford/run0/pointcloud_20m/1400000000000000.bin",
      "timestamp": 1400000000000000,
      "northing_m": 5735712.768124,
      "easting_m": 620084.5
    },
    {
      "run": "",
      "file": "",
      "timestamp": 0,
      "northing_m": -1.25,
      "easting_m": 0.0
    }
  ]
}"#;
    let dir = tempfile::tempdir().map_err(|source| IndexError::Io {
        path: "tmp".into(),
        source,
    })?;
    Descriptors::from_vec(vec![0.0, 1.0, 2.0, 3.0], 2, "rows")?
        .write_npy(&dir.path().join("descriptors.npy"))?;
    let json = dir.path().join("places.json");
    write(&json, OLD.as_bytes())?;
    let db = DescriptorDb::load(dir.path())?;
    let p = &db.places()[0];
    assert_eq!(p.timestamp, Timestamp::from_micros(1_400_000_000_000_000));
    assert_eq!(p.position, Position::new(5_735_712.768_124, 620_084.5));
    assert_eq!(db.places()[1].timestamp, Timestamp::UNKNOWN);
    assert_eq!(db.places()[1].position, Position::new(-1.25, 0.0));
    let again = dir.path().join("again");
    db.save(&again)?;
    let saved =
        std::fs::read_to_string(again.join("places.json")).map_err(|source| IndexError::Io {
            path: again.clone(),
            source,
        })?;
    assert_eq!(saved, OLD);
    Ok(())
}
