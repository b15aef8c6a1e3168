//! The approximate index inside a database: built, saved beside the matrix, reopened; probing
//! every list equals the brute force; adding rows drops it and the next save removes the stale
//! file; a copied-in index from another database is refused (the exact search still works).

use ndt_index::{
    APPROXIMATE_DEFAULT_MIN_ROWS, Backend, DescriptorDb, Descriptors, IVF_FILE, IndexError,
    IvfConfig, IvfParams, PlaceMeta, Position, Timestamp, brute_force,
};
use rand::{Rng, SeedableRng};

type Result<T> = std::result::Result<T, Box<dyn std::error::Error>>;

fn place(i: usize) -> PlaceMeta {
    PlaceMeta {
        run: "r".into(),
        file: format!("{i}.bin"),
        timestamp: Timestamp::UNKNOWN,
        position: Position::new(i as f64, 0.0),
    }
}

fn random_db(n: usize, dim: usize, seed: u64) -> Result<DescriptorDb> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let data: Vec<f32> = (0..n * dim)
        .map(|_| rng.random_range(-1.0f32..1.0))
        .collect();
    Ok(DescriptorDb::from_parts(
        Descriptors::from_vec(data, dim, "db")?,
        (0..n).map(place).collect(),
    )?)
}

#[test]
fn approximate_index_lives_beside_the_database_and_never_goes_stale() -> Result<()> {
    let (n, dim) = (600, 12);
    let mut db = random_db(n, dim, 1)?;
    let q = random_db(9, dim, 2)?;
    let queries = q.descriptors();
    assert!(matches!(
        db.search(queries, 3, Backend::Approximate(IvfParams::default())),
        Err(IndexError::NoApproximateIndex(_))
    ));
    let lists = db
        .build_approximate(&IvfConfig::default(), &mut |_| {})?
        .lists();
    assert_eq!(
        db.default_backend(),
        Backend::Exact,
        "600 < {APPROXIMATE_DEFAULT_MIN_ROWS}"
    );
    let every = Backend::Approximate(IvfParams { nprobe: lists });
    let want: Vec<_> = queries
        .as_slice()
        .chunks_exact(dim)
        .map(|x| brute_force(db.descriptors().as_slice(), dim, x, 3))
        .collect();
    assert_eq!(db.search(queries, 3, every)?, want);

    let dir = tempfile::tempdir()?;
    let path = dir.path().join("db");
    db.save(&path)?;
    assert!(path.join(IVF_FILE).is_file());
    let loaded = DescriptorDb::load(&path)?;
    assert_eq!(loaded.approximate().map(|a| a.lists()), Some(lists));
    assert_eq!(loaded.search(queries, 3, every)?, want);
    let few = Backend::Approximate(IvfParams { nprobe: 2 });
    assert_eq!(loaded.search(queries, 3, few)?, db.search(queries, 3, few)?);

    // Rows added: the index is dropped, and saving removes the stale file.
    let mut grown = DescriptorDb::load(&path)?;
    grown.add(q.descriptors(), (0..9).map(place).collect())?;
    assert!(grown.approximate().is_none());
    grown.save(&path)?;
    assert!(!path.join(IVF_FILE).exists());
    assert!(DescriptorDb::load(&path)?.approximate().is_none());

    // Another database's index copied in: loads, says why, exact still answers.
    let other = dir.path().join("other");
    db.save(&other)?;
    let stale = dir.path().join("stale");
    random_db(n, dim, 3)?.save(&stale)?;
    std::fs::copy(other.join(IVF_FILE), stale.join(IVF_FILE))?;
    let s = DescriptorDb::load(&stale)?;
    let why = s.approximate_error().ok_or("no error for a stale index")?;
    assert!(why.contains("stale") && why.contains(IVF_FILE), "{why}");
    let err = s.search(queries, 3, every).unwrap_err().to_string();
    assert!(err.contains("stale"), "{err}");
    assert_eq!(s.search(queries, 3, Backend::Exact)?.len(), 9);
    assert_eq!(s.default_backend(), Backend::Exact);
    Ok(())
}
