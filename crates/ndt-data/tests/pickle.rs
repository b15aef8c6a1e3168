//! The pickle reader/writer and the official benchmark pickles: Python-written fixtures
//! (`data/pickle/make_pickles.py`), our writer's fixtures checked by Python's `pickle.load`
//! (`data/pickle/ours_*.pickle`, `check_our_pickles.py`), the golden evaluation pickles
//! (`ndt_testkit::golden::recall_dir()`), round trips and malformed input.
//!
//! To look at more of our output in Python: `NDT_PICKLE_OUT=/tmp/pk cargo test -p ndt-data
//! --test pickle`, then load `/tmp/pk/{db,q,fixture}.pickle` with `pickle.load`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use ndt_data::DataError;
use ndt_data::pickle::{self, Value};
use ndt_data::sets::{TrainingQueries, TrainingTuple};
use ndt_data::sets_pickle::OfficialEvalSets;
use ndt_places::{EvalQuery, EvalSets, Place, Position};
use proptest::prelude::*;

fn data(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(rel)
}

fn s(x: &str) -> Value {
    Value::Str(x.to_string())
}

/// The object `make_pickles.py` writes.
fn python_fixture() -> Value {
    let shared = Value::List(vec![Value::Int(1), Value::Int(2)]);
    let ints = [
        0,
        255,
        256,
        65535,
        65536,
        -1,
        -(1i64 << 31),
        1i64 << 31,
        1i64 << 62,
        i64::MIN,
        i64::MAX,
    ];
    Value::Dict(vec![
        (
            Value::Int(0),
            Value::Dict(vec![
                (s("query"), s("oxford/run0/pointcloud_20m/1.bin")),
                (s("northing"), Value::Float(5735712.0625)),
                (s("easting"), Value::Float(-620084.5)),
            ]),
        ),
        (
            Value::Int(1),
            Value::List(ints.iter().map(|&i| Value::Int(i)).collect()),
        ),
        (s("text"), Value::Str("é".repeat(300))),
        (s("bytes"), Value::Bytes([0u8, 1].repeat(200))),
        (
            s("tuple"),
            Value::Tuple(vec![
                Value::None,
                Value::Bool(true),
                Value::Bool(false),
                Value::Float(1.5),
            ]),
        ),
        (s("shared"), Value::List(vec![shared.clone(), shared])),
        (Value::Int(2), Value::Float(1e300)),
    ])
}

#[test]
fn python_written_pickles_parse() -> Result<(), DataError> {
    for proto in [2, 4, 5] {
        let v = pickle::read(&data(&format!("pickle/python_p{proto}.pickle")))?;
        assert_eq!(v, python_fixture(), "protocol {proto}");
    }
    Ok(())
}

#[test]
fn writer_round_trips_the_fixture() -> Result<(), DataError> {
    let v = python_fixture();
    let back = pickle::parse(&pickle::to_bytes(&v), Path::new("mem"))?;
    assert_eq!(back, v);
    let dir = tempfile::tempdir().map_err(|source| DataError::Io {
        path: "tmp".into(),
        source,
    })?;
    let path = dir.path().join("a.pickle");
    pickle::write(&path, &v)?;
    assert_eq!(pickle::read(&path)?, v);
    Ok(())
}

#[test]
fn repeated_dict_keys_keep_the_first_position_and_the_last_value() -> Result<(), DataError> {
    // {1: "a", 2: "b"} then d[1] = "c": PROTO 4, EMPTY_DICT, MARK, 1 a 2 b 1 c, SETITEMS, STOP.
    let mut b = vec![0x80, 4, b'}', b'('];
    for (k, v) in [(1u8, b'a'), (2, b'b'), (1, b'c')] {
        b.extend_from_slice(&[b'K', k, 0x8c, 1, v]);
    }
    b.extend_from_slice(b"u.");
    let v = pickle::parse(&b, Path::new("mem"))?;
    assert_eq!(
        v,
        Value::Dict(vec![(Value::Int(1), s("c")), (Value::Int(2), s("b"))])
    );
    Ok(())
}

fn assert_pickle_error(bytes: &[u8], offset: usize, needle: &str) {
    match pickle::parse(bytes, Path::new("bad.pickle")) {
        Err(e @ pickle::PickleError::Decode { .. }) => {
            let msg = e.to_string();
            assert!(msg.starts_with("bad.pickle: pickle byte "), "{msg}");
            assert!(msg.contains(&format!("byte {offset}:")), "{msg}");
            assert!(msg.contains(needle), "{msg}");
        }
        other => panic!("expected a pickle error, got {other:?}"),
    }
}

#[test]
fn truncated_and_unknown_input_errors_name_the_offset() -> Result<(), DataError> {
    let good = std::fs::read(ndt_testkit::golden::recall_dir().join("evaluation_query.pickle"))
        .map_err(|source| DataError::Io {
            path: "evaluation_query.pickle".into(),
            source,
        })?;
    // Cut in the middle of the first string argument (SHORT_BINUNICODE at 30, 35 bytes).
    assert_pickle_error(&good[..40], 32, "truncated");
    // Cut between opcodes.
    assert_pickle_error(&good[..good.len() - 1], good.len() - 1, "no STOP");
    assert_pickle_error(&[0x80, 4, 0xff], 2, "unsupported pickle opcode 0xff");
    assert_pickle_error(&[0x80, 4, b'h', 7, b'.'], 2, "memo key 7");
    assert_pickle_error(&[0x80, 4, b'a', b'.'], 2, "stack underflow");
    assert_pickle_error(&[0x80, 9, b'N', b'.'], 0, "protocol 9");
    // The file form names the file too.
    let dir = tempfile::tempdir().map_err(|source| DataError::Io {
        path: "tmp".into(),
        source,
    })?;
    let path = dir.path().join("cut.pickle");
    std::fs::write(&path, &good[..40]).map_err(|source| DataError::Io {
        path: path.clone(),
        source,
    })?;
    let err = EvalSets::read_official(&path, &path).expect_err("truncated file must fail");
    assert!(
        err.to_string()
            .contains("cut.pickle: pickle byte 32: truncated"),
        "{err}"
    );
    Ok(())
}

fn golden() -> Result<EvalSets, DataError> {
    EvalSets::read_official(
        &ndt_testkit::golden::recall_dir().join("evaluation_database.pickle"),
        &ndt_testkit::golden::recall_dir().join("evaluation_query.pickle"),
    )
}

#[test]
fn golden_evaluation_pickles_parse() -> Result<(), DataError> {
    let sets = golden()?;
    let db_len: Vec<usize> = sets.databases.iter().map(Vec::len).collect();
    let q_len: Vec<usize> = sets.queries.iter().map(Vec::len).collect();
    // Row counts of the golden descriptor files (database_descriptors_<run>.npy etc.).
    assert_eq!(db_len, [236, 178, 218, 192]);
    assert_eq!(q_len, [96, 65, 89, 77]);
    assert_eq!(sets.run_names, ["run0", "run1", "run2", "run3"]);
    assert_eq!(
        sets.databases[0][0].file,
        "oxford/run0/pointcloud_20m/1000.bin"
    );
    let q = &sets.queries[0][0];
    assert_eq!(q.place.file, "oxford/run0/pointcloud_20m/1077.bin");
    // numpy.float64 raw bytes b'Dgt\x83B\xe1UA' and b'FGZ\x12C\xf7"A'.
    assert_eq!(q.place.position.northing_m, 5735690.053979699);
    assert_eq!(q.place.position.easting_m, 621473.5358450196);
    assert_eq!(q.true_neighbours.get(&1), Some(&vec![54]));
    assert_eq!(q.true_neighbours.get(&2), Some(&vec![68]));
    for (n, qs) in sets.queries.iter().enumerate() {
        for q in qs {
            assert!(
                !q.true_neighbours.contains_key(&n),
                "own run key in run {n}"
            );
            for (&m, idx) in &q.true_neighbours {
                assert!(idx.iter().all(|&i| i < sets.databases[m].len()));
            }
        }
    }
    Ok(())
}

#[test]
fn golden_sets_round_trip_through_our_writer() -> Result<(), DataError> {
    let sets = golden()?;
    let dir = tempfile::tempdir().map_err(|source| DataError::Io {
        path: "tmp".into(),
        source,
    })?;
    let (db, q) = (dir.path().join("db.pickle"), dir.path().join("q.pickle"));
    sets.write_official(&db, &q)?;
    assert_eq!(EvalSets::read_official(&db, &q)?, sets);
    // Kept for a manual check that Python reads them: see the module doc.
    if let Ok(out) = std::env::var("NDT_PICKLE_OUT") {
        let out = Path::new(&out);
        sets.write_official(&out.join("db.pickle"), &out.join("q.pickle"))?;
        pickle::write(&out.join("fixture.pickle"), &python_fixture())?;
    }
    Ok(())
}

#[test]
fn bad_shapes_are_clear_errors() -> Result<(), DataError> {
    let place = |file: &str| {
        Value::Dict(vec![
            (s("query"), s(file)),
            (s("northing"), Value::Float(1.0)),
            (s("easting"), Value::Float(2.0)),
        ])
    };
    let db = Value::List(vec![Value::Dict(vec![(
        Value::Int(0),
        place("a/r/d/0.bin"),
    )])]);
    let mut q_row = place("a/r/d/1.bin");
    if let Value::Dict(e) = &mut q_row {
        e.push((Value::Int(0), Value::List(vec![Value::Int(3)])));
    }
    let q = Value::List(vec![Value::Dict(vec![(Value::Int(0), q_row)])]);
    let err = EvalSets::from_official_values(Path::new("db.p"), &db, Path::new("q.p"), &q)
        .expect_err("index 3 is out of range");
    assert_eq!(
        err.to_string(),
        "q.p: run 0, key 0: neighbours in run 0: index 3 but database run 0 has 1 places"
    );
    let gap = Value::List(vec![Value::Dict(vec![(Value::Int(1), place("x"))])]);
    let err = EvalSets::from_official_values(Path::new("db.p"), &gap, Path::new("q.p"), &gap)
        .expect_err("keys must start at 0");
    assert!(
        err.to_string()
            .contains("db.p: run 0: row keys must be 0..1"),
        "{err}"
    );
    let no_northing = Value::List(vec![Value::Dict(vec![(
        Value::Int(0),
        Value::Dict(vec![(s("query"), s("x"))]),
    )])]);
    let err = EvalSets::from_official_values(Path::new("db.p"), &no_northing, Path::new("q.p"), &q)
        .expect_err("missing northing");
    assert_eq!(
        err.to_string(),
        "db.p: run 0, key 0: missing key \"northing\""
    );
    Ok(())
}

#[test]
fn training_queries_round_trip() -> Result<(), DataError> {
    let tuple = |i: usize| TrainingTuple {
        place: Place::new(
            format!("oxford/r/pointcloud_20m/{i}.bin"),
            Position::default(),
        ),
        positives: vec![(i + 1) % 3],
        negatives: (0..3).filter(|&j| j != i).collect(),
    };
    let tq = TrainingQueries {
        tuples: (0..3).map(tuple).collect(),
    };
    let dir = tempfile::tempdir().map_err(|source| DataError::Io {
        path: "tmp".into(),
        source,
    })?;
    let path = dir.path().join("training_queries_baseline.pickle");
    tq.write_official(&path)?;
    assert_eq!(TrainingQueries::read_official(&path)?, tq);
    // The file has the official shape: dict int -> {"query", "positives", "negatives"}.
    let v = pickle::read(&path)?;
    let row = v.get_int(2).expect("key 2");
    let keys: Vec<&str> = row
        .as_dict()
        .unwrap_or_default()
        .iter()
        .filter_map(|(k, _)| k.as_str())
        .collect();
    assert_eq!(keys, ["query", "positives", "negatives"]);
    Ok(())
}

fn arb_value() -> impl Strategy<Value = Value> {
    let leaf = prop_oneof![
        Just(Value::None),
        any::<bool>().prop_map(Value::Bool),
        any::<i64>().prop_map(Value::Int),
        any::<f64>()
            .prop_filter("NaN != NaN", |x| !x.is_nan())
            .prop_map(Value::Float),
        ".{0,300}".prop_map(Value::Str),
        proptest::collection::vec(any::<u8>(), 0..300).prop_map(Value::Bytes),
    ];
    leaf.prop_recursive(4, 64, 8, |inner| {
        prop_oneof![
            proptest::collection::vec(inner.clone(), 0..8).prop_map(Value::List),
            proptest::collection::vec(inner.clone(), 0..6).prop_map(Value::Tuple),
            proptest::collection::btree_map(any::<i64>(), inner, 0..8).prop_map(
                |m: BTreeMap<i64, Value>| Value::Dict(
                    m.into_iter().map(|(k, v)| (Value::Int(k), v)).collect()
                )
            ),
        ]
    })
}

proptest! {
    #[test]
    fn any_plain_value_round_trips(v in arb_value()) {
        let back = pickle::parse(&pickle::to_bytes(&v), Path::new("mem"));
        prop_assert_eq!(back.ok(), Some(v));
    }

    #[test]
    fn every_strict_prefix_is_an_error(cut in 0usize..1000) {
        let bytes = pickle::to_bytes(&python_fixture());
        let cut = cut % bytes.len();
        prop_assert!(pickle::parse(&bytes[..cut], Path::new("mem")).is_err());
    }
}

#[test]
fn eval_query_neighbours_survive_as_sorted_runs() -> Result<(), DataError> {
    let p = |f: &str| Place::new(f, Position::new(1.5, -2.5));
    let sets = EvalSets {
        run_names: vec![],
        databases: vec![vec![p("d0")], vec![p("d1"), p("d2")]],
        queries: vec![
            vec![EvalQuery {
                place: p("q0"),
                true_neighbours: BTreeMap::from([(1, vec![1, 0])]),
            }],
            vec![EvalQuery {
                place: p("q1"),
                true_neighbours: BTreeMap::from([(0, vec![])]),
            }],
        ],
    };
    let db = pickle::parse(&sets.official_database_bytes(), Path::new("db"))?;
    let q = pickle::parse(&sets.official_query_bytes(), Path::new("q"))?;
    assert_eq!(
        EvalSets::from_official_values(Path::new("db"), &db, Path::new("q"), &q)?,
        sets
    );
    Ok(())
}

/// The evaluation sets behind `data/pickle/ours_evaluation_{database,query}.pickle`: two runs,
/// UTM-sized positions with fractions, a query with neighbours in two orders, one with an
/// empty neighbour list. `check_our_pickles.py` holds the same values as Python literals.
fn ours_eval_sets() -> EvalSets {
    let p = |run: &str, stamp: u64, northing: f64, easting: f64| Place {
        file: format!("oxford/{run}/pointcloud_20m/{stamp}.bin"),
        position: ndt_places::Position::new(northing, easting),
    };
    let a0 = p("run_a", 1400000000000001, 5735712.0625, 620084.5);
    let a1 = p("run_a", 1400000000000002, 5735720.1, 620090.25);
    let b0 = p("run_b", 1400000000000003, 5735712.5, 620084.75);
    let b1 = p("run_b", 1400000000000004, 5735800.0, 620184.125);
    EvalSets {
        run_names: vec!["run_a".into(), "run_b".into()],
        databases: vec![vec![a0.clone(), a1.clone()], vec![b0.clone(), b1]],
        queries: vec![
            vec![
                EvalQuery {
                    place: a0,
                    true_neighbours: BTreeMap::from([(1, vec![0])]),
                },
                EvalQuery {
                    place: a1,
                    true_neighbours: BTreeMap::from([(1, vec![])]),
                },
            ],
            vec![EvalQuery {
                place: b0,
                true_neighbours: BTreeMap::from([(0, vec![1, 0])]),
            }],
        ],
    }
}

/// The training queries behind `data/pickle/ours_training_queries.pickle` (the official
/// training pickle holds no positions, so they are 0).
fn ours_training_queries() -> TrainingQueries {
    let tuple = |i: usize| TrainingTuple {
        place: Place {
            file: format!("oxford/run_a/pointcloud_20m/{}.bin", 1400000000000001 + i),
            position: ndt_places::Position::new(0.0, 0.0),
        },
        positives: vec![(i + 1) % 3],
        negatives: (0..3).filter(|&j| j != i).collect(),
    };
    TrainingQueries {
        tuples: (0..3).map(tuple).collect(),
    }
}

/// Our writer's output for each committed fixture: (file name, bytes).
fn ours_pickles() -> Vec<(&'static str, Vec<u8>)> {
    let sets = ours_eval_sets();
    vec![
        ("ours_value.pickle", pickle::to_bytes(&python_fixture())),
        (
            "ours_evaluation_database.pickle",
            sets.official_database_bytes(),
        ),
        ("ours_evaluation_query.pickle", sets.official_query_bytes()),
        (
            "ours_training_queries.pickle",
            ours_training_queries().official_bytes(),
        ),
    ]
}

/// `data/pickle/ours_*.pickle` were written by our writer and checked by Python's
/// `pickle.load` (`check_our_pickles.py`, against values written there by hand). The writer
/// must still produce exactly those bytes, and our reader must read them back.
/// `NDT_PICKLE_BLESS=1` rewrites them (then run the Python check again).
#[test]
fn our_writer_gives_the_python_checked_fixtures() -> Result<(), DataError> {
    let bless = std::env::var_os("NDT_PICKLE_BLESS").is_some();
    for (name, bytes) in ours_pickles() {
        let path = data(&format!("pickle/{name}"));
        if bless {
            std::fs::write(&path, &bytes).map_err(|source| DataError::Io {
                path: path.clone(),
                source,
            })?;
        }
        let committed = std::fs::read(&path).map_err(|source| DataError::Io {
            path: path.clone(),
            source,
        })?;
        assert!(
            committed == bytes,
            "{}: our writer no longer gives the Python-checked bytes",
            path.display()
        );
    }
    assert_eq!(
        pickle::read(&data("pickle/ours_value.pickle"))?,
        python_fixture()
    );
    assert_eq!(
        EvalSets::read_official(
            &data("pickle/ours_evaluation_database.pickle"),
            &data("pickle/ours_evaluation_query.pickle"),
        )?,
        ours_eval_sets()
    );
    assert_eq!(
        TrainingQueries::read_official(&data("pickle/ours_training_queries.pickle"))?,
        ours_training_queries()
    );
    Ok(())
}

/// `data/pickle/protocols/*_pP.pickle`, written and reloaded by Python for every protocol 0-5
/// (`make_protocol_pickles.py`): the value fixture and the three official set layouts.
#[test]
fn every_protocol_0_to_5_reads_the_python_written_fixtures() -> Result<(), DataError> {
    for proto in 0..=5 {
        let file = |name: &str| data(&format!("pickle/protocols/{name}_p{proto}.pickle"));
        assert_eq!(
            pickle::read(&file("value"))?,
            python_fixture(),
            "protocol {proto}"
        );
        assert_eq!(
            EvalSets::read_official(&file("evaluation_database"), &file("evaluation_query"))?,
            ours_eval_sets(),
            "protocol {proto}"
        );
        assert_eq!(
            TrainingQueries::read_official(&file("training_queries"))?,
            ours_training_queries(),
            "protocol {proto}"
        );
    }
    Ok(())
}

#[test]
fn protocol_0_unicode_escapes_decode_and_bad_ones_are_pickle_errors() -> Result<(), DataError> {
    // Python 3.11: pickle.dumps("a\\\u00e9\u20ac\U0001f600\n", protocol=0), é as one byte.
    let b = b"Va\\u005c\xe9\\u20ac\\U0001f600\\u000a\np0\n.";
    assert_eq!(
        pickle::parse(b, Path::new("mem"))?,
        s("a\\\u{e9}\u{20ac}\u{1f600}\n")
    );
    assert_pickle_error(b"V\\u00zz\n.", 1, "bad \\u or \\U escape");
    Ok(())
}

/// `ndt recall` tells pickles from JSON by their first bytes: every protocol 0-5 is a pickle
/// (protocols 0 and 1 have no `PROTO` byte), JSON is not, whitespace and a BOM before it or not.
#[test]
fn looks_like_pickle_knows_every_protocol_from_json() -> Result<(), DataError> {
    for proto in 0..=5 {
        for name in ["value", "evaluation_database", "evaluation_query"] {
            let path = data(&format!("pickle/protocols/{name}_p{proto}.pickle"));
            let bytes = std::fs::read(&path).map_err(|source| DataError::Io {
                path: path.clone(),
                source,
            })?;
            assert!(pickle::looks_like_pickle(&bytes), "{}", path.display());
        }
    }
    for json in [
        &b"{\"format\": 1}"[..],
        b"  \n[1]",
        b"\xEF\xBB\xBF{}",
        b"\t {",
    ] {
        assert!(!pickle::looks_like_pickle(json), "{json:?}");
    }
    assert!(
        pickle::looks_like_pickle(b""),
        "an empty file goes to the pickle reader"
    );
    Ok(())
}
