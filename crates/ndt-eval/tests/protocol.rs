//! Protocol properties (monotone curves, perfect descriptors, the 1% threshold), bad inputs,
//! results JSON, Table I and the plots.

use ndt_eval::plot::{Curve, plot_recall_curves, plot_retrieval_map};
use ndt_eval::report::table_i_markdown;
use ndt_eval::{
    EvalError, QueryOutcome, RecallResults, RunDescriptors, evaluate, one_percent_threshold,
};
use ndt_index::Descriptors;
use ndt_places::{EvalQuery, EvalSets, Place, Position};
use proptest::prelude::*;

type Result<T> = std::result::Result<T, EvalError>;

fn place(i: usize, northing: f64) -> Place {
    Place::new(
        format!("d/r/p/{i}.bin"),
        Position::new(northing, 2.0 * northing),
    )
}

/// `runs` runs of places along a line; query `j` of every run is at the position of database
/// place `j` of every run, and its true neighbours are the database places within 1 step.
fn line_sets(runs: usize, n_db: usize, n_q: usize) -> EvalSets {
    let databases = (0..runs)
        .map(|_| (0..n_db).map(|i| place(i, i as f64 * 10.0)).collect())
        .collect();
    let queries = (0..runs)
        .map(|n| {
            (0..n_q)
                .map(|j| EvalQuery {
                    place: place(j, j as f64 * 10.0),
                    true_neighbours: (0..runs)
                        .filter(|&m| m != n)
                        .map(|m| (m, (j.saturating_sub(1)..(j + 2).min(n_db)).collect()))
                        .collect(),
                })
                .collect()
        })
        .collect();
    EvalSets {
        run_names: vec![],
        databases,
        queries,
    }
}

fn descs(rows: &[Vec<f32>], dim: usize) -> Result<Descriptors> {
    Ok(Descriptors::from_vec(rows.concat(), dim, "test")?)
}

/// Descriptors that encode the position exactly: every query's nearest is itself.
fn perfect(sets: &EvalSets) -> Result<RunDescriptors> {
    let enc = |p: &Place| {
        vec![
            p.position.northing_m as f32,
            p.position.easting_m as f32,
            1.0,
        ]
    };
    Ok(RunDescriptors {
        database: sets
            .databases
            .iter()
            .map(|d| descs(&d.iter().map(enc).collect::<Vec<_>>(), 3))
            .collect::<Result<_>>()?,
        queries: sets
            .queries
            .iter()
            .map(|q| descs(&q.iter().map(|q| enc(&q.place)).collect::<Vec<_>>(), 3))
            .collect::<Result<_>>()?,
    })
}

#[test]
fn perfect_descriptors_give_100_percent() -> Result<()> {
    let sets = line_sets(3, 30, 20);
    let r = evaluate(&sets, &perfect(&sets)?)?;
    assert_eq!(r.pairs.len(), 6);
    assert!(
        r.average_recall_at_n.iter().all(|&v| v == 100.0),
        "{:?}",
        r.average_recall_at_n
    );
    assert_eq!(r.average_recall_at_1_percent, 100.0);
    for p in &r.pairs {
        assert_eq!(p.evaluated, 20);
        assert!(p.outcomes.iter().all(|&o| o == QueryOutcome::Hit(1)));
        assert_eq!(p.top1_similarities.len(), 20);
    }
    Ok(())
}

#[test]
fn one_percent_threshold_rounds_half_to_even() {
    // Python: round(0.5) = 0 -> 1, round(1.5) = 2, round(2.5) = 2, round(3.5) = 4.
    for (len, t) in [
        (0, 1),
        (49, 1),
        (50, 1),
        (150, 2),
        (250, 2),
        (251, 3),
        (350, 4),
        (2412, 24),
        (2450, 24),
        (2550, 26),
    ] {
        assert_eq!(one_percent_threshold(len), t, "len {len}");
    }
}

#[test]
fn skipped_queries_are_not_counted_and_empty_pairs_not_averaged() -> Result<()> {
    let mut sets = line_sets(2, 10, 4);
    // Query 0 of run 1 has no neighbour in run 0; run 0's queries have none in run 1.
    sets.queries[1][0].true_neighbours.insert(0, vec![]);
    for q in &mut sets.queries[0] {
        q.true_neighbours.clear();
    }
    let r = evaluate(&sets, &perfect(&sets)?)?;
    let p01 = &r.pairs[0];
    assert_eq!((p01.database_run, p01.query_run, p01.evaluated), (0, 1, 3));
    assert_eq!(p01.outcomes[0], QueryOutcome::Skipped);
    let p10 = &r.pairs[1];
    assert_eq!((p10.evaluated, p10.recall_at_1_percent), (0, None));
    assert!(p10.recall_at_n.is_empty());
    assert_eq!(r.average_recall_at_n, p01.recall_at_n);
    Ok(())
}

#[test]
fn bad_descriptor_folders_are_clear_errors() -> Result<()> {
    let sets = line_sets(2, 5, 3);
    let dir = tempfile::tempdir().map_err(|source| EvalError::Io {
        path: "tmp".into(),
        source,
    })?;
    let good = perfect(&sets)?;
    good.save_dir(dir.path())?;
    assert!(RunDescriptors::load_dir(dir.path(), &sets).is_ok());
    let d = dir.path().display();

    // Wrong row count.
    descs(&vec![vec![0.0; 3]; 4], 3)?.write_npy(&dir.path().join("database_descriptors_1.npy"))?;
    let err = RunDescriptors::load_dir(dir.path(), &sets).expect_err("rows");
    assert_eq!(
        err.to_string(),
        format!(
            "{d}/database_descriptors_1.npy: rows vs places in database run 1: 4 rows, expected 5"
        )
    );

    // Dimension mismatch between database and query.
    good.save_dir(dir.path())?;
    descs(&vec![vec![0.0; 4]; 3], 4)?.write_npy(&dir.path().join("query_descriptors_0.npy"))?;
    let err = RunDescriptors::load_dir(dir.path(), &sets).expect_err("dim");
    assert_eq!(
        err.to_string(),
        format!(
            "{d}/query_descriptors_0.npy vs {d}/database_descriptors_0.npy: dimension 4, expected 3"
        )
    );

    // NaN.
    good.save_dir(dir.path())?;
    let path = dir.path().join("query_descriptors_1.npy");
    let mut bytes = std::fs::read(&path).map_err(|source| EvalError::Io {
        path: path.clone(),
        source,
    })?;
    let n = bytes.len();
    bytes[n - 4..].copy_from_slice(&f32::NAN.to_le_bytes());
    std::fs::write(&path, &bytes).map_err(|source| EvalError::Io {
        path: path.clone(),
        source,
    })?;
    let err = RunDescriptors::load_dir(dir.path(), &sets).expect_err("nan");
    assert_eq!(
        err.to_string(),
        format!(
            "{}: row 2, column 2 is NaN (descriptors must be finite)",
            path.display()
        )
    );

    // Missing file.
    std::fs::remove_file(&path).map_err(|source| EvalError::Io {
        path: path.clone(),
        source,
    })?;
    let err = RunDescriptors::load_dir(dir.path(), &sets).expect_err("missing");
    assert!(
        err.to_string()
            .starts_with(&format!("{}: ", path.display())),
        "{err}"
    );
    Ok(())
}

#[test]
fn json_table_and_plots() -> Result<()> {
    let sets = line_sets(3, 12, 6);
    let r = evaluate(&sets, &perfect(&sets)?)?;
    let dir = tempfile::tempdir().map_err(|source| EvalError::Io {
        path: "tmp".into(),
        source,
    })?;
    let json = dir.path().join("out/recall.json");
    r.write_json(&json)?;
    assert_eq!(RecallResults::read_json(&json)?, r);

    let table = table_i_markdown(&[("ours", &r)]);
    assert!(
        table.contains("| PointNetVLAD (paper) | 62.76 | 81.01 |"),
        "{table}"
    );
    assert!(table.contains("| LPD-Net (paper) | 86.28 | 94.92 |"));
    assert!(table.contains("| NDT-Transformer (paper) | 93.80 | 97.65 |"));
    assert!(table.ends_with("| ours | 100.00 | 100.00 |\n"), "{table}");

    let half: Vec<f64> = (1..=25).map(|i| 40.0 + i as f64).collect();
    let curves = [
        Curve {
            name: "ours",
            recall_at_n: &r.average_recall_at_n,
        },
        Curve {
            name: "other",
            recall_at_n: &half,
        },
    ];
    for name in ["curves.png", "curves.svg", "map.png", "map.svg"] {
        let path = dir.path().join(name);
        if name.starts_with("curves") {
            plot_recall_curves(&curves, &path)?;
        } else {
            plot_retrieval_map(&sets, &r.pairs[0], &path)?;
        }
        let bytes = std::fs::read(&path).map_err(|source| EvalError::Io {
            path: path.clone(),
            source,
        })?;
        if name.ends_with(".png") {
            assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{name}");
        } else {
            assert!(String::from_utf8_lossy(&bytes).contains("<svg"), "{name}");
        }
    }
    let leftovers = std::fs::read_dir(dir.path())
        .map_err(|source| EvalError::Io {
            path: dir.path().into(),
            source,
        })?
        .count();
    assert_eq!(leftovers, 5, "4 plots + out/");
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 32, ..ProptestConfig::default() })]

    /// Random descriptors: every pair's curve is non-decreasing, within [0, 100], ends at most
    /// at 100; Recall@1% lies between Recall@1 and Recall@25 (threshold <= 25).
    #[test]
    fn recall_curves_are_non_decreasing(
        runs in 2usize..4,
        n_db in 1usize..40,
        n_q in 1usize..15,
        values in proptest::collection::vec(-1.0f32..1.0, 4 * 4 * 60),
    ) {
        let sets = line_sets(runs, n_db, n_q);
        let mut it = values.iter().copied().cycle();
        let mut mat = |rows: usize| Descriptors::from_vec((0..rows * 4).map(|_| it.next().unwrap_or(0.0)).collect(), 4, "r");
        let d = RunDescriptors {
            database: (0..runs).map(|_| mat(n_db)).collect::<std::result::Result<_, _>>().map_err(|e| TestCaseError::fail(e.to_string()))?,
            queries: (0..runs).map(|_| mat(n_q)).collect::<std::result::Result<_, _>>().map_err(|e| TestCaseError::fail(e.to_string()))?,
        };
        let r = evaluate(&sets, &d).map_err(|e| TestCaseError::fail(e.to_string()))?;
        for p in &r.pairs {
            prop_assert!(p.recall_at_n.windows(2).all(|w| w[0] <= w[1]), "{:?}", p.recall_at_n);
            prop_assert!(p.recall_at_n.iter().all(|&v| (0.0..=100.0).contains(&v)));
            let r1p = p.recall_at_1_percent.unwrap_or(f64::NAN);
            prop_assert!(p.recall_at_n[0] <= r1p && r1p <= p.recall_at_n[24]);
        }
        prop_assert!(r.average_recall_at_n.windows(2).all(|w| w[0] <= w[1]));
    }
}

#[test]
fn pairs_come_in_evaluation_order() {
    // The pair list is in evaluation order (m outer, n inner).
    let sets = line_sets(3, 4, 2);
    let r = evaluate(&sets, &perfect(&sets).expect("descriptors")).expect("evaluate");
    let order: Vec<(usize, usize)> = r
        .pairs
        .iter()
        .map(|p| (p.database_run, p.query_run))
        .collect();
    assert_eq!(order, [(0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1)]);
}
