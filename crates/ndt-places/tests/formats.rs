//! The serde forms stay those of the files written before this crate existed: a set file of
//! that build reads, and writing it back gives the same bytes.

use ndt_places::{EvalSets, Place, Position, Timestamp};

type TestResult = Result<(), Box<dyn std::error::Error>>;

const OLD: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/data/eval_sets_old_format.json"
);

#[test]
fn an_eval_sets_file_of_the_old_format_reads_and_writes_back_identically() -> TestResult {
    let sets = EvalSets::read_json(std::path::Path::new(OLD))?;
    // Expected values read off the file by eye (make_old_format.py made it).
    assert_eq!(
        sets.run_names,
        ["2014-06-07-11-48-56", "2014-08-11-14-56-46"]
    );
    assert_eq!(sets.n_database(), 6);
    assert_eq!(sets.n_queries(), 4);
    assert_eq!(
        sets.databases[0][0],
        Place::new(
            "oxford/2014-06-07-11-48-56/pointcloud_20m/1402141736438247.bin",
            Position::new(5735668.012595, 619762.766322)
        )
    );
    let q = &sets.queries[1][1];
    assert_eq!(
        q.place.position,
        Position::new(5735670.184475, 619957.666039)
    );
    assert_eq!(q.true_neighbours.get(&0).map(Vec::len), Some(3));
    let dir = tempfile::tempdir()?;
    let again = dir.path().join("e.json");
    sets.write_json(&again)?;
    assert_eq!(
        std::fs::read_to_string(&again)?,
        std::fs::read_to_string(OLD)?
    );
    Ok(())
}

#[test]
fn set_files_check_their_format_name() -> TestResult {
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("t.json");
    std::fs::write(
        &path,
        r#"{"format":"ndt-data/training-set","version":1,"data":{"run_names":[],"databases":[],"queries":[]}}"#,
    )?;
    let err = EvalSets::read_json(&path)
        .err()
        .ok_or("read a training set")?;
    let msg = err.to_string();
    assert!(
        msg.contains("t.json") && msg.contains("ndt-data/eval-sets"),
        "{msg}"
    );
    std::fs::write(
        &path,
        r#"{"format":"ndt-data/eval-sets","version":2,"data":{"run_names":[],"databases":[],"queries":[]}}"#,
    )?;
    let msg = EvalSets::read_json(&path)
        .err()
        .ok_or("read version 2")?
        .to_string();
    assert!(msg.contains("version 2"), "{msg}");
    Ok(())
}

#[test]
fn place_reads_both_field_spellings_and_writes_the_old_one() -> TestResult {
    let old: Place = serde_json::from_str(r#"{"file":"a.bin","northing":1.5,"easting":-2.25}"#)?;
    let new: Place =
        serde_json::from_str(r#"{"file":"a.bin","northing_m":1.5,"easting_m":-2.25}"#)?;
    assert_eq!(old, new);
    assert_eq!(old.position, Position::new(1.5, -2.25));
    assert_eq!(
        serde_json::to_string(&old)?,
        r#"{"file":"a.bin","northing":1.5,"easting":-2.25}"#
    );
    let p: Position = serde_json::from_str(r#"{"northing":1.0,"easting":2.0}"#)?;
    assert_eq!(
        serde_json::to_string(&p)?,
        r#"{"northing_m":1.0,"easting_m":2.0}"#
    );
    Ok(())
}

#[test]
fn timestamps_are_bare_microsecond_integers() -> TestResult {
    let t: Timestamp = "1402141736438247".parse()?;
    assert_eq!(t.as_micros(), 1_402_141_736_438_247);
    assert_eq!(serde_json::to_string(&t)?, "1402141736438247");
    assert_eq!(
        serde_json::from_str::<Timestamp>("12")?,
        Timestamp::from_micros(12)
    );
    assert_eq!(format!("{t}.bin"), "1402141736438247.bin");
    assert!("1.5".parse::<Timestamp>().is_err());
    Ok(())
}
