//! The approximate index against the brute force: exact when every list is probed (on every
//! instruction-set level this CPU runs, batch and single query), exact distances and a
//! high recall when few are, the file round trip and its refusals.

use super::*;
use crate::brute_force;

/// `n` rows of `dim` around `blobs` random centres (so lists mean something), seeded.
fn clustered(n: usize, dim: usize, blobs: usize, seed: u64) -> Vec<f32> {
    let mut r = ndt_testkit::Lcg::from_state(seed);
    let centres: Vec<f32> = (0..blobs * dim)
        .map(|_| (r.unit_f32() - 0.5) * 8.0)
        .collect();
    let mut out = Vec::with_capacity(n * dim);
    for i in 0..n {
        let c = &centres[(i % blobs) * dim..(i % blobs + 1) * dim];
        out.extend(c.iter().map(|&x| x + (r.unit_f32() - 0.5)));
    }
    out
}

fn rows(data: Vec<f32>, dim: usize) -> Descriptors {
    Descriptors::from_vec(data, dim, "rows").expect("finite rows")
}

fn no_progress() -> impl FnMut(IvfStage) {
    |_| {}
}

/// Probing every list is an exhaustive search: identical to the brute force on every level,
/// for a batch and for single queries (the split-across-cores path), with 1 and 3 threads.
#[test]
fn probing_every_list_equals_brute_force_on_every_level() {
    let dim = 24;
    let db = rows(clustered(1000, dim, 12, 1), dim);
    let config = IvfConfig {
        lists: Some(20),
        ..IvfConfig::default()
    };
    let index = IvfIndex::build(&db, &config, &mut no_progress()).expect("build");
    assert_eq!(index.list_sizes().iter().sum::<usize>(), 1000);
    let queries = clustered(30, dim, 12, 2);
    let want: Vec<Vec<Neighbour>> = queries
        .chunks_exact(dim)
        .map(|q| brute_force(db.as_slice(), dim, q, 7))
        .collect();
    let all = IvfParams { nprobe: 20 };
    let mut ran = Vec::new();
    for level in ndt_cpu::runnable() {
        let kernel = Kernel::for_isa(level);
        for threads in [1, 3] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("pool");
            let batch = pool.install(|| index.search_with(db.as_slice(), &queries, 7, all, kernel));
            assert_eq!(batch, want, "{level:?}, {threads} threads, batch");
            for (i, q) in queries.chunks_exact(dim).enumerate() {
                let single = pool.install(|| index.search_with(db.as_slice(), q, 7, all, kernel));
                assert_eq!(
                    single[0], want[i],
                    "{level:?}, {threads} threads, query {i}"
                );
            }
        }
        ran.push(level.name());
    }
    eprintln!(
        "approximate index, levels run: {ran:?} ({})",
        ndt_cpu::describe()
    );
    assert!(ran.contains(&"portable"));
}

/// With a few lists probed: every returned neighbour is a real row at its exact distance,
/// sorted; recall@1 against the brute force is high on clustered rows; more probes never
/// lower it, and the public `search` checks the shapes.
#[test]
fn few_probes_give_exact_distances_and_high_recall() {
    let dim = 32;
    let db = rows(clustered(4000, dim, 40, 3), dim);
    let index = IvfIndex::build(&db, &IvfConfig::default(), &mut no_progress()).expect("build");
    assert_eq!(index.lists(), IvfConfig::default_lists(4000));
    let qdata = clustered(200, dim, 40, 4);
    let queries = rows(qdata.clone(), dim);
    let mut last_hits = 0;
    for nprobe in [1, 4, 16] {
        let got = index
            .search(&db, &queries, 5, IvfParams { nprobe })
            .expect("search");
        let mut hits = 0;
        for (q, g) in qdata.chunks_exact(dim).zip(&got) {
            assert_eq!(g.len(), 5);
            for w in g.windows(2) {
                assert!((w[0].squared_distance, w[0].index) <= (w[1].squared_distance, w[1].index));
            }
            for n in g {
                assert_eq!(
                    n.squared_distance,
                    crate::squared_distance(q, db.row(n.index))
                );
            }
            hits += usize::from(g[0] == brute_force(db.as_slice(), dim, q, 1)[0]);
        }
        eprintln!("nprobe {nprobe}: recall@1 {hits}/200");
        assert!(hits >= last_hits, "nprobe {nprobe}: {hits} < {last_hits}");
        last_hits = hits;
    }
    assert!(last_hits >= 196, "recall@1 at nprobe 16: {last_hits}/200");
    let other = rows(clustered(10, dim, 2, 9), dim);
    assert!(matches!(
        index.search(&other, &queries, 5, IvfParams::default()),
        Err(IndexError::StaleIndex { .. })
    ));
    let wrong_dim = rows(vec![0.0; 8], 8);
    assert!(matches!(
        index.search(&db, &wrong_dim, 5, IvfParams::default()),
        Err(IndexError::DimensionMismatch { .. })
    ));
}

/// Saved, reopened (memory-mapped) and searched: the same neighbours as the built index; the
/// same seed writes the same bytes; a database with other rows is refused as stale.
#[test]
fn file_round_trip_is_identical_and_deterministic() {
    let dim = 16;
    let db = rows(clustered(777, dim, 9, 5), dim);
    let config = IvfConfig {
        seed: 3,
        ..IvfConfig::default()
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let (a, b) = (dir.path().join("a.ivf"), dir.path().join("b.ivf"));
    let built = IvfIndex::build(&db, &config, &mut no_progress()).expect("build");
    built.save(&a).expect("save");
    IvfIndex::build(&db, &config, &mut no_progress())
        .expect("build")
        .save(&b)
        .expect("save");
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
    let opened = IvfIndex::open(&a, &db).expect("open");
    assert_eq!(opened.list_sizes(), built.list_sizes());
    assert_eq!(opened.config(), built.config());
    let queries = rows(clustered(40, dim, 9, 6), dim);
    for nprobe in [1, 3, 100] {
        let p = IvfParams { nprobe };
        assert_eq!(
            opened.search(&db, &queries, 4, p).unwrap(),
            built.search(&db, &queries, 4, p).unwrap()
        );
    }
    let mut changed = db.as_slice().to_vec();
    changed[776 * dim] += 1.0;
    let err = IvfIndex::open(&a, &rows(changed, dim))
        .unwrap_err()
        .to_string();
    assert!(err.contains("a.ivf") && err.contains("stale"), "{err}");
    let mut longer = db.as_slice().to_vec();
    longer.extend_from_slice(&db.as_slice()[..dim]);
    let err = IvfIndex::open(&a, &rows(longer, dim))
        .unwrap_err()
        .to_string();
    assert!(err.contains("778 rows"), "{err}");
}

/// Damaged files are errors naming the file, never a panic: truncation anywhere, a wrong
/// magic, a header that does not parse, ids that are not a permutation, offsets that do not
/// end at the row count, a non-finite centroid.
#[test]
fn damaged_files_are_refused_with_the_file_named() {
    let dim = 8;
    let db = rows(clustered(300, dim, 5, 7), dim);
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("x.ivf");
    let index = IvfIndex::build(&db, &IvfConfig::default(), &mut no_progress()).expect("build");
    index.save(&path).expect("save");
    let good = std::fs::read(&path).unwrap();
    let h = u64::from_le_bytes(good[8..16].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&good[16..16 + h]).unwrap();
    let sec = |name: &str| header["sections"][name][0].as_u64().unwrap() as usize;
    let check = |bytes: &[u8], needle: &str| {
        std::fs::write(&path, bytes).unwrap();
        let err = IvfIndex::open(&path, &db).unwrap_err().to_string();
        assert!(
            err.contains("x.ivf") && err.contains(needle),
            "{needle}: {err}"
        );
    };
    for cut in [0, 7, 15, 16 + h / 2, sec("ids") + 5, good.len() - 1] {
        let needle = if cut < 16 {
            "magic"
        } else if cut < 16 + h {
            "header"
        } else {
            "section"
        };
        check(&good[..cut], needle);
    }
    let mut bad = good.clone();
    bad[0] = b'X';
    check(&bad, "magic");
    let mut bad = good.clone();
    bad[16] = b'[';
    check(&bad, "header");
    let mut bad = good.clone();
    let ids = sec("ids");
    bad[ids..ids + 4].copy_from_slice(&good[ids + 4..ids + 8]);
    check(&bad, "permutation");
    let mut bad = good.clone();
    let offsets = sec("offsets");
    let lists = index.lists();
    bad[offsets + 8 * lists..offsets + 8 * lists + 8].copy_from_slice(&299u64.to_le_bytes());
    check(&bad, "offsets");
    let mut bad = good.clone();
    let c = sec("centroids");
    bad[c..c + 4].copy_from_slice(&f32::NAN.to_le_bytes());
    check(&bad, "non-finite");
    std::fs::write(&path, &good).unwrap();
    assert!(IvfIndex::open(&path, &db).is_ok());
}

/// Bad build arguments are errors, not panics.
#[test]
fn bad_build_arguments_are_errors() {
    let db = rows(clustered(10, 4, 2, 8), 4);
    for config in [
        IvfConfig {
            lists: Some(0),
            ..IvfConfig::default()
        },
        IvfConfig {
            lists: Some(11),
            ..IvfConfig::default()
        },
        IvfConfig {
            iterations: 0,
            ..IvfConfig::default()
        },
    ] {
        assert!(
            IvfIndex::build(&db, &config, &mut no_progress()).is_err(),
            "{config:?}"
        );
    }
    assert!(
        IvfIndex::build(
            &Descriptors::empty(4),
            &IvfConfig::default(),
            &mut no_progress()
        )
        .is_err()
    );
}
