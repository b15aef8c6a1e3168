//! The README's library example: it runs (from the repository root, as a user would run it)
//! and the README shows exactly the code this test runs.

use ndt_pipeline::PipelineError;

const ROOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../..");
const BEGIN: &str = "// README example: begin";
const END: &str = "// README example: end";

#[test]
fn the_readme_example_finds_the_place() -> Result<(), PipelineError> {
    std::env::set_current_dir(ROOT).expect("repository root");
    // README example: begin
    use ndt_pipeline::{Localiser, SamplerConfig, load_map, read_cloud};

    // The committed small model: 1000 cells, trained on normalised benchmark clouds.
    let loc = Localiser::open(
        "data/models/small.safetensors",
        SamplerConfig::pointnetvlad(),
    )?;
    let map = load_map("data/examples/map")?; // `ndt index build` output: descriptors + places
    let scan = read_cloud("data/examples/query.bin")?; // .bin, .pcd, .ply, .las or .npy
    let descriptor = loc.describe_cloud(&scan)?; // [256]
    let matches = loc.search(&map, &descriptor, 3, None)?;
    for m in &matches {
        let (p, d) = (&m.place.position, m.distance);
        println!(
            "{}. {} at {:.1} N {:.1} E, distance {d:.3}",
            m.rank, m.place.file, p.northing_m, p.easting_m
        );
    }
    // README example: end
    // The query was taken 0.34 m from this place, in another run of the synthetic city.
    assert_eq!(
        matches[0].place.file,
        "2014-12-09-11-48-56/pointcloud_20m/1418125761278247.bin"
    );
    assert_eq!(matches.len(), 3);
    assert!(matches.windows(2).all(|w| w[0].distance <= w[1].distance));
    Ok(())
}

/// The lines between the markers in this file, without the test's indentation.
fn tested_example() -> String {
    let me = include_str!("readme.rs");
    let start = me.find(&format!("    {BEGIN}\n")).expect("begin marker") + BEGIN.len() + 5;
    let end = me.find(&format!("    {END}\n")).expect("end marker");
    me[start..end]
        .lines()
        .map(|l| l.strip_prefix("    ").unwrap_or(l))
        .collect::<Vec<_>>()
        .join("\n")
}

/// The ```rust block after the README's `<!-- pipeline-example -->` marker.
fn readme_example() -> String {
    let readme = include_str!("../../../README.md");
    let at = readme
        .find("<!-- pipeline-example -->")
        .expect("README marker <!-- pipeline-example -->");
    let block = &readme[at..];
    let start = block
        .find("```rust\n")
        .expect("a ```rust block after the marker")
        + 8;
    let end = start + block[start..].find("```").expect("end of the block");
    block[start..end].trim_end().to_string()
}

#[test]
fn the_readme_shows_the_tested_example() {
    let (readme, tested) = (readme_example(), tested_example());
    assert_eq!(
        readme, tested,
        "README.md's library example differs from tests/readme.rs"
    );
    assert!(
        tested.lines().count() <= 18,
        "the example grew past a screenful"
    );
}
