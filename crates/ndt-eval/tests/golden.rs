//! The golden test: `ndt_testkit::golden::recall_dir()` (a copy of `shared/golden/recall/`:
//! official-shape pickles, per-run descriptors and the official function's output) must be
//! reproduced for every pair and the averages to 1e-9.

use std::path::PathBuf;

use ndt_data::sets_pickle::OfficialEvalSets;
use ndt_eval::{EvalError, RunDescriptors, evaluate};
use ndt_places::EvalSets;

fn golden_dir() -> PathBuf {
    ndt_testkit::golden::recall_dir()
}

fn close(a: f64, b: f64, what: &str) {
    assert!((a - b).abs() <= 1e-9, "{what}: {a} vs expected {b}");
}

#[test]
fn golden_recall_is_reproduced() -> Result<(), Box<dyn std::error::Error>> {
    let dir = golden_dir();
    let sets = EvalSets::read_official(
        &dir.join("evaluation_database.pickle"),
        &dir.join("evaluation_query.pickle"),
    )?;
    let descriptors = RunDescriptors::load_dir(&dir, &sets)?;
    let got = evaluate(&sets, &descriptors)?;
    let text = std::fs::read_to_string(dir.join("expected_recall.json")).map_err(|source| {
        EvalError::Io {
            path: dir.join("expected_recall.json"),
            source,
        }
    })?;
    let want: serde_json::Value = serde_json::from_str(&text).map_err(|e| EvalError::Json {
        path: dir.join("expected_recall.json"),
        message: e.to_string(),
    })?;
    let arr = |v: &serde_json::Value| -> Vec<f64> {
        v.as_array()
            .expect("array")
            .iter()
            .map(|x| x.as_f64().expect("number"))
            .collect()
    };
    let pairs = want["pairs"].as_object().expect("pairs");
    assert_eq!(pairs.len(), got.pairs.len());
    for p in &got.pairs {
        let key = format!("{},{}", p.database_run, p.query_run);
        let w = &pairs[&key];
        let curve = arr(&w["recall_at_n"]);
        assert_eq!(curve.len(), p.recall_at_n.len(), "{key}");
        for (j, (&a, &b)) in p.recall_at_n.iter().zip(&curve).enumerate() {
            close(a, b, &format!("pair {key} Recall@{}", j + 1));
        }
        close(
            p.recall_at_1_percent.expect("evaluated"),
            w["recall_at_1_percent"].as_f64().expect("number"),
            &format!("pair {key} Recall@1%"),
        );
    }
    for (j, (&a, &b)) in got
        .average_recall_at_n
        .iter()
        .zip(&arr(&want["average_recall_at_n"]))
        .enumerate()
    {
        close(a, b, &format!("average Recall@{}", j + 1));
    }
    close(
        got.average_recall_at_1_percent,
        want["average_recall_at_1_percent"]
            .as_f64()
            .expect("number"),
        "average Recall@1%",
    );
    close(
        got.average_top1_similarity as f64,
        want["average_top1_similarity"].as_f64().expect("number"),
        "average top-1 similarity",
    );
    Ok(())
}
