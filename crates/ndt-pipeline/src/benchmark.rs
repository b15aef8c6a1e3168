//! The benchmark at the pipeline level: descriptors of every evaluation place of a prepared
//! benchmark ([`describe_eval_sets`]), the official protocol over them, and the whole
//! evaluation with its reports ([`evaluate_prepared`]: Table I, results JSON, per-run
//! descriptors, the recall curve, retrieval maps; [`evaluate_ablations`]: Table II). What
//! `ndt eval` and `cargo xtask eval` print is the [`Evaluation`] these return.

use std::path::{Path, PathBuf};
use std::time::Instant;

use ndt_data::oxford::Prepared;
use ndt_eval::plot::{Curve, plot_recall_curves, plot_retrieval_map};
use ndt_eval::report::table_i_markdown;
use ndt_eval::{DistinctPlaces, RecallResults, RunDescriptors, evaluate, table_ii_markdown};
use ndt_index::Descriptors;
use ndt_net::Describe;
use ndt_places::EvalSets;

use crate::{PipelineError, Result};

/// Descriptors of every place of `sets` (all databases, then all queries), cells read from
/// `prepared`, `batch` clouds per forward, `progress(done, total)` after every batch; split
/// back into per-run matrices. Each distinct cloud is described once ([`DistinctPlaces`]: a
/// query that is also a database place shares its row). A cell file with another cell count
/// than the network's is an error naming the file.
pub fn describe_eval_sets(
    net: &(impl Describe + ?Sized),
    prepared: &Prepared,
    sets: &EvalSets,
    batch: usize,
    mut progress: impl FnMut(usize, usize),
) -> Result<RunDescriptors> {
    let distinct = DistinctPlaces::of(sets);
    let places = &distinct.places;
    let total = places.len();
    let rows = ndt_net::describe_many::<PipelineError, _, _>(
        net,
        total,
        batch.max(1),
        |i| {
            let place = places[i];
            let cells = prepared.load_cells(place)?;
            if cells.len() != net.config().n_cells {
                return Err(PipelineError::CellFile {
                    path: prepared.cells_path(place),
                    found: cells.len(),
                    expected: net.config().n_cells,
                });
            }
            Ok(cells)
        },
        |done| progress(done, total),
    )?;
    let rows = Descriptors::from_vec(rows, net.config().output_dim, "descriptors")?;
    Ok(RunDescriptors::from_flat(sets, &distinct.expand(&rows)?)?)
}

/// What [`evaluate_prepared`] does besides scoring.
#[derive(Debug, Clone)]
pub struct EvalOptions {
    /// Output folder (`table_i.md`, `results.json`, `recall_curve.png`, retrieval maps,
    /// `descriptors/`).
    pub out: PathBuf,
    /// Clouds per forward.
    pub batch: usize,
    /// The model's name in Table I and the plot legend.
    pub name: String,
}

/// One scored model.
#[derive(Debug, Clone)]
pub struct Evaluation {
    /// The protocol's results.
    pub results: RecallResults,
    /// Clouds described.
    pub clouds: usize,
    /// Wall time of the description, seconds.
    pub describe_s: f64,
    /// Table I (markdown) with this row beside the published ones; empty for ablations.
    pub table: String,
}

/// Describes and scores `sets`, saving the per-run matrices in `descriptors_dir`.
pub fn describe_and_score(
    net: &(impl Describe + ?Sized),
    prepared: &Prepared,
    sets: &EvalSets,
    batch: usize,
    descriptors_dir: &Path,
    progress: impl FnMut(usize, usize),
) -> Result<Evaluation> {
    let start = Instant::now();
    let descriptors = describe_eval_sets(net, prepared, sets, batch, progress)?;
    let describe_s = start.elapsed().as_secs_f64();
    let clouds = DistinctPlaces::of(sets).places.len();
    create_dir(descriptors_dir)?;
    descriptors.save_dir(descriptors_dir)?;
    Ok(Evaluation {
        results: evaluate(sets, &descriptors)?,
        clouds,
        describe_s,
        table: String::new(),
    })
}

/// The whole evaluation of one network on a prepared benchmark: descriptors (saved under
/// `out/descriptors/`), the official protocol, `table_i.md`, `results.json`,
/// `recall_curve.png` and the retrieval maps of the first pair and of the worst pair. Every
/// file is written atomically.
pub fn evaluate_prepared(
    net: &(impl Describe + ?Sized),
    prepared: &Prepared,
    sets: &EvalSets,
    options: &EvalOptions,
    progress: impl FnMut(usize, usize),
) -> Result<Evaluation> {
    create_dir(&options.out)?;
    let mut eval = describe_and_score(
        net,
        prepared,
        sets,
        options.batch,
        &options.out.join("descriptors"),
        progress,
    )?;
    eval.table = table_i_markdown(&[(&options.name, &eval.results)]);
    ndt_fs::write(&options.out.join("table_i.md"), eval.table.as_bytes())?;
    eval.results.write_json(&options.out.join("results.json"))?;
    plot_recall_curves(
        &[Curve {
            name: &options.name,
            recall_at_n: &eval.results.average_recall_at_n,
        }],
        &options.out.join("recall_curve.png"),
    )?;
    write_maps(sets, &eval.results, &options.out)?;
    Ok(eval)
}

/// Table II from the ablation weights in `dir` (`full`, `P`, `C`, `noT` `.safetensors`, each
/// with its config; missing ones are skipped, at least one is needed): each evaluated like
/// [`evaluate_prepared`] (descriptors under `out/ablations/<variant>/`, results in
/// `out/ablation_<variant>.json`), then `out/table_ii.md`. `open(path)` loads a network;
/// `on_variant(name, Some(path) | None)` is told which variants run and which are missing.
/// Returns the table and the rows.
pub fn evaluate_ablations<N: Describe>(
    prepared: &Prepared,
    sets: &EvalSets,
    dir: &Path,
    out: &Path,
    batch: usize,
    open: impl Fn(&Path) -> Result<N>,
    mut on_variant: impl FnMut(&str, Option<&Path>),
) -> Result<(String, Vec<(&'static str, RecallResults)>)> {
    let mut rows = Vec::new();
    for (stem, name) in ndt_net::Ablation::ALL.map(|a| (a.stem(), a.name())) {
        let path = dir.join(format!("{stem}.safetensors"));
        if !path.is_file() {
            on_variant(name, None);
            continue;
        }
        on_variant(name, Some(&path));
        let net = open(&path)?;
        let eval = describe_and_score(
            &net,
            prepared,
            sets,
            batch,
            &out.join("ablations").join(stem),
            |_, _| {},
        )?;
        eval.results
            .write_json(&out.join(format!("ablation_{stem}.json")))?;
        rows.push((name, eval.results));
    }
    if rows.is_empty() {
        return Err(PipelineError::Invalid(format!(
            "{}: no ablation weights (full, P, C, noT .safetensors)",
            dir.display()
        )));
    }
    let refs: Vec<(&str, &RecallResults)> = rows.iter().map(|(n, r)| (*n, r)).collect();
    let table = table_ii_markdown(&refs);
    ndt_fs::write(&out.join("table_ii.md"), table.as_bytes())?;
    Ok((table, rows))
}

/// Retrieval maps of the first pair and of the pair with the lowest Recall@1.
fn write_maps(sets: &EvalSets, results: &RecallResults, out: &Path) -> Result<()> {
    let scored: Vec<_> = results
        .pairs
        .iter()
        .filter(|p| !p.recall_at_n.is_empty())
        .collect();
    let mut chosen = Vec::new();
    if let Some(first) = scored.first() {
        chosen.push(*first);
    }
    if let Some(worst) = scored
        .iter()
        .min_by(|a, b| a.recall_at_n[0].total_cmp(&b.recall_at_n[0]))
        && !chosen.iter().any(|c| std::ptr::eq(*c, *worst))
    {
        chosen.push(*worst);
    }
    for pair in chosen {
        let path = out.join(format!(
            "retrieval_map_{}_{}.png",
            pair.database_run, pair.query_run
        ));
        plot_retrieval_map(sets, pair, &path)?;
    }
    Ok(())
}

fn create_dir(dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|error| PipelineError::Io {
        path: dir.to_path_buf(),
        error,
    })
}
