//! `--baseline`: the non-learned baselines of `ndt_data::synth::baseline` (ring-height
//! histogram, bird's-eye occupancy) on the benchmark test sets, official protocol of `ndt_eval`.

use std::path::Path;
use std::time::Instant;

use anyhow::Context;
use ndt_data::synth;

/// Evaluates the non-learned baselines of `ndt_data::synth::baseline` on the test sets
/// (`pointcloud_20m`) of every run under `out/benchmark_datasets/oxford`, official protocol.
pub(crate) fn baseline(out: &Path) -> anyhow::Result<()> {
    use ndt_data::sets::Place;
    use rayon::prelude::*;
    let t0 = Instant::now();
    let root = out.join("benchmark_datasets");
    let oxford = root.join("oxford");
    let mut names: Vec<String> = std::fs::read_dir(&oxford)
        .with_context(|| format!("reading {}", oxford.display()))?
        .filter_map(|e| e.ok())
        .filter(|e| e.path().is_dir())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    let mut runs = Vec::new();
    for run in &names {
        let csv = oxford.join(run).join(synth::TEST_CSV);
        let text =
            std::fs::read_to_string(&csv).with_context(|| format!("reading {}", csv.display()))?;
        let mut places = Vec::new();
        for (i, line) in text.lines().enumerate().skip(1) {
            let f: Vec<&str> = line.split(',').collect();
            anyhow::ensure!(
                f.len() == 3,
                "{}:{}: expected 3 fields",
                csv.display(),
                i + 1
            );
            places.push(Place::new(
                format!("oxford/{run}/{}/{}.bin", synth::TEST_DIR, f[0]),
                ndt_data::sets::Position::new(f[1].parse()?, f[2].parse()?),
            ));
        }
        runs.push(ndt_data::oxford::RunPlaces {
            run: run.clone(),
            places,
        });
    }
    let sets = ndt_data::oxford::eval_sets(&runs, &ndt_data::oxford::EvalOptions::default());
    let files: Vec<&Place> = runs.iter().flat_map(|r| r.places.iter()).collect();
    let clouds: Vec<ndt_core::Cloud> = files
        .par_iter()
        .map(|p| {
            let path = root.join(&p.file);
            ndt_data::cloud_io::read_pointnetvlad_bin(&path)
        })
        .collect::<Result<_, _>>()?;
    let index: std::collections::BTreeMap<&str, usize> = files
        .iter()
        .enumerate()
        .map(|(i, p)| (p.file.as_str(), i))
        .collect();
    type Describe = fn(&ndt_core::Cloud) -> Vec<f32>;
    let methods: [(&str, Describe); 2] = [
        ("ring-height histogram (20x8)", |p| {
            synth::baseline::ring_height_descriptor(p.points(), 20, 8)
        }),
        ("bird's-eye occupancy (32x32)", |p| {
            synth::baseline::bev_occupancy_descriptor(p.points(), 32)
        }),
    ];
    let n_queries: usize = sets.queries.iter().map(Vec::len).sum();
    println!(
        "baseline: {} runs, {} database submaps, {} queries inside the test regions",
        sets.databases.len(),
        files.len(),
        n_queries
    );
    for (name, describe) in methods {
        let desc: Vec<Vec<f32>> = clouds.par_iter().map(describe).collect();
        let dim = desc.first().map_or(0, Vec::len);
        let matrix = |places: Vec<&Place>| -> anyhow::Result<ndt_index::Descriptors> {
            let mut flat = Vec::with_capacity(places.len() * dim);
            for p in places {
                flat.extend_from_slice(&desc[index[p.file.as_str()]]);
            }
            Ok(ndt_index::Descriptors::from_vec(flat, dim, name)?)
        };
        let database = sets
            .databases
            .iter()
            .map(|d| matrix(d.iter().collect()))
            .collect::<anyhow::Result<Vec<_>>>()?;
        let queries = sets
            .queries
            .iter()
            .map(|q| matrix(q.iter().map(|e| &e.place).collect()))
            .collect::<anyhow::Result<Vec<_>>>()?;
        let results = ndt_eval::evaluate(&sets, &ndt_eval::RunDescriptors { database, queries })?;
        println!(
            "baseline {name}: average Recall@1 {:.2}%, Recall@1% {:.2}%",
            results
                .average_recall_at_n
                .first()
                .copied()
                .unwrap_or(f64::NAN),
            results.average_recall_at_1_percent
        );
    }
    println!("baseline evaluated in {:.1} s", t0.elapsed().as_secs_f64());
    Ok(())
}
