//! The sets of the miniature fixture equal hand-checked expectations; own files and official
//! pickles round-trip; the golden pickles parse to the right structure and their true neighbours
//! are what our search finds.

mod oxford_fixture;

use std::path::Path;

use ndt_data::oxford::{
    BadInput, BenchmarkLayout, EvalOptions, PlaceNaming, RunPlaces, RunSelection, SubmapSet,
    TrainingOptions, assign_true_neighbours, eval_sets, training_set,
};
use ndt_data::sets::{TrainingQueries, TrainingSet};
use ndt_data::sets_pickle::OfficialEvalSets;
use ndt_places::{EvalSets, Place};
use oxford_fixture::*;

fn run_places(layout: &BenchmarkLayout, runs: &[String], set: SubmapSet) -> Result<Vec<RunPlaces>> {
    runs.iter()
        .map(|run| {
            let rows = layout.read_locations(run, set, BadInput::Error, &mut Vec::new())?;
            let places = rows
                .iter()
                .map(|l| Place::new(PlaceNaming::Benchmark.file(run, set, l), l.position))
                .collect();
            Ok(RunPlaces {
                run: run.clone(),
                places,
            })
        })
        .collect()
}

struct Built {
    _dir: tempfile::TempDir,
    layout: BenchmarkLayout,
    runs: Vec<String>,
}

fn build() -> Result<Built> {
    let dir = tempfile::tempdir().map_err(io(Path::new("tempdir")))?;
    write_benchmark(dir.path())?;
    let layout = BenchmarkLayout::new(dir.path());
    let runs = layout.list_runs()?;
    Ok(Built {
        _dir: dir,
        layout,
        runs,
    })
}

#[test]
fn run_listing_is_sorted_folders_only() -> Result<()> {
    let b = build()?;
    assert_eq!(b.runs, RUNS.to_vec());
    Ok(())
}

#[test]
fn training_tuples_equal_hand_checked() -> Result<()> {
    let b = build()?;
    let places = run_places(&b.layout, &b.runs, SubmapSet::Training)?;
    let set = training_set(&places, &TrainingOptions::default());
    let expected = expected_tuples();
    assert_eq!(
        set.len(),
        expected.len(),
        "the row in the test region is removed"
    );
    let q = set.to_queries();
    for (row, (pos, neg)) in expected.iter().enumerate() {
        assert_eq!(&q.tuples[row].positives, pos, "positives of row {row}");
        assert_eq!(&q.tuples[row].negatives, neg, "negatives of row {row}");
    }
    // Rows in sorted run order, named as the official script names them.
    let ts = timestamp(1, 0, 0);
    assert_eq!(
        set.places[3].file,
        format!("oxford/{}/pointcloud_20m_10overlap/{ts}.bin", RUNS[1])
    );
    assert_eq!(set.places[4].position.northing_m, N0 + 50.5);

    // PointNetVLAD's quirk: the last sorted run is left out.
    let quirk = TrainingOptions {
        runs: RunSelection::AllButLast,
        ..TrainingOptions::default()
    };
    let runs = quirk.runs.select(b.layout.root(), &b.runs)?;
    assert_eq!(runs, RUNS[..2].to_vec());
    let set = training_set(&run_places(&b.layout, &runs, SubmapSet::Training)?, &quirk);
    assert_eq!(set.len(), 6);
    assert_eq!(
        set.to_queries().tuples[2].negatives,
        vec![5],
        "row c0 is gone"
    );
    Ok(())
}

#[test]
fn eval_sets_equal_hand_checked() -> Result<()> {
    let b = build()?;
    let places = run_places(&b.layout, &b.runs, SubmapSet::Test)?;
    let options = EvalOptions {
        runs: RunSelection::All,
        ..EvalOptions::default()
    };
    let sets = eval_sets(&places, &options);
    assert_eq!(sets.run_names, RUNS.to_vec());
    assert_eq!(
        sets.databases.iter().map(Vec::len).collect::<Vec<_>>(),
        vec![3, 2, 2]
    );
    let expected = expected_queries();
    assert_eq!(sets.queries.len(), expected.len());
    for (run, (got, want)) in sets.queries.iter().zip(&expected).enumerate() {
        assert_eq!(got.len(), want.len(), "queries of run {run}");
        for (q, (db_index, neighbours)) in got.iter().zip(want) {
            assert_eq!(
                q.place, sets.databases[run][*db_index],
                "query place of run {run}"
            );
            let want: Vec<(usize, Vec<usize>)> = neighbours.clone();
            let got: Vec<(usize, Vec<usize>)> = q
                .true_neighbours
                .iter()
                .map(|(k, v)| (*k, v.clone()))
                .collect();
            assert_eq!(got, want, "true neighbours of {}", q.place.file);
        }
    }
    Ok(())
}

#[test]
fn own_files_and_pickles_round_trip() -> Result<()> {
    let b = build()?;
    let dir = tempfile::tempdir().map_err(io(Path::new("tempdir")))?;
    let train = training_set(
        &run_places(&b.layout, &b.runs, SubmapSet::Training)?,
        &TrainingOptions::default(),
    );
    let eval = eval_sets(
        &run_places(&b.layout, &b.runs, SubmapSet::Test)?,
        &EvalOptions {
            runs: RunSelection::All,
            ..EvalOptions::default()
        },
    );
    // Own versioned JSON.
    train.write_json(&dir.path().join("t.json"))?;
    eval.write_json(&dir.path().join("e.json"))?;
    assert_eq!(TrainingSet::read_json(&dir.path().join("t.json"))?, train);
    assert_eq!(EvalSets::read_json(&dir.path().join("e.json"))?, eval);
    assert!(
        EvalSets::read_json(&dir.path().join("t.json")).is_err(),
        "format name is checked"
    );

    // Official pickles.
    let (db, q) = (dir.path().join("db.pickle"), dir.path().join("q.pickle"));
    eval.write_official(&db, &q)?;
    let back = EvalSets::read_official(&db, &q)?;
    assert_eq!(back.databases, eval.databases);
    assert_eq!(back.queries, eval.queries);
    let tp = dir.path().join("training_queries_baseline.pickle");
    train.to_queries().write_official(&tp)?;
    let back = TrainingSet::from_queries(&TrainingQueries::read_official(&tp)?);
    // The training pickle holds no positions (the official one neither).
    assert_eq!(back.positives, train.positives);
    assert_eq!(back.near, train.near);
    let files = |s: &TrainingSet| s.places.iter().map(|p| p.file.clone()).collect::<Vec<_>>();
    assert_eq!(files(&back), files(&train));
    Ok(())
}

fn golden() -> Result<EvalSets> {
    let data = ndt_testkit::golden::recall_dir();
    EvalSets::read_official(
        &data.join("evaluation_database.pickle"),
        &data.join("evaluation_query.pickle"),
    )
}

#[test]
fn golden_pickles_parse_and_match_our_neighbour_search() -> Result<()> {
    let sets = golden()?;
    assert_eq!(
        sets.databases.iter().map(Vec::len).collect::<Vec<_>>(),
        vec![236, 178, 218, 192]
    );
    assert_eq!(
        sets.queries.iter().map(Vec::len).collect::<Vec<_>>(),
        vec![96, 65, 89, 77]
    );
    let q = &sets.queries[0][0];
    assert_eq!(q.place.file, "oxford/run0/pointcloud_20m/1077.bin");
    assert_eq!(q.place.position.northing_m, 5_735_690.053_979_699);
    let expected: Vec<(usize, Vec<usize>)> = vec![(1, vec![54]), (2, vec![68]), (3, vec![])];
    assert_eq!(
        q.true_neighbours.clone().into_iter().collect::<Vec<_>>(),
        expected
    );
    for (n, queries) in sets.queries.iter().enumerate() {
        for q in queries {
            let keys: Vec<usize> = q.true_neighbours.keys().copied().collect();
            let want: Vec<usize> = (0..4).filter(|&m| m != n).collect();
            assert_eq!(keys, want, "a key for every other run, none for its own");
        }
    }
    // Our search (d <= 25 m) regenerates the golden true neighbours.
    let mut ours = sets.clone();
    assert_eq!(ours.n_queries(), 327);
    assign_true_neighbours(&mut ours, 25.0);
    assert_eq!(ours.sorted(), sets.sorted());
    Ok(())
}
