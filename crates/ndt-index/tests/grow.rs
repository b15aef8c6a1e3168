//! `grow_npy`: a base set grown to a benchmark size keeps its rows first, unit norms where the
//! base has them, its typical nearest-neighbour distance (checked by brute force over the grown
//! rows), and the same bytes for the same seed on any thread count.

use ndt_index::{
    Descriptors, GROW_CHUNK_ROWS, GrowConfig, brute_force, deciles_10_50_90, grow_npy,
    nearest_other_distances,
};
use ndt_testkit::Lcg;

type Result<T> = std::result::Result<T, Box<dyn std::error::Error>>;

/// `n` unit vectors of `dim` in clusters of 3 (places seen on several runs).
fn base(n: usize, dim: usize) -> Result<Descriptors> {
    let mut rng = Lcg::new(5);
    let mut data = Vec::with_capacity(n * dim);
    let mut centre = vec![0f32; dim];
    for i in 0..n {
        if i % 3 == 0 {
            centre.iter_mut().for_each(|c| *c = rng.signed_f32());
        }
        let row: Vec<f32> = centre.iter().map(|c| c + 0.2 * rng.signed_f32()).collect();
        let norm = row.iter().map(|x| x * x).sum::<f32>().sqrt();
        data.extend(row.iter().map(|x| x / norm));
    }
    Ok(Descriptors::from_vec(data, dim, "base")?)
}

#[test]
fn grown_sets_keep_the_base_and_its_neighbour_distances() -> Result<()> {
    let (n, dim) = (300, 32);
    let base = base(n, dim)?;
    let rows = n + 2 * GROW_CHUNK_ROWS + 17;
    let cfg = GrowConfig {
        rows,
        neighbours: 8,
        seed: 3,
    };
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("grown.npy");
    let report = grow_npy(&base, &cfg, &path, &mut |_| {})?;
    assert!(report.unit_norm);
    assert_eq!((report.rows, report.base_rows, report.dim), (rows, n, dim));
    let grown = Descriptors::read_npy(&path)?;
    assert_eq!((grown.rows(), grown.dim()), (rows, dim));
    assert_eq!(&grown.as_slice()[..n * dim], base.as_slice());
    for i in n..rows {
        let norm: f32 = grown.row(i).iter().map(|x| x * x).sum::<f32>().sqrt();
        assert!((norm - 1.0).abs() < 1e-5, "row {i}: norm {norm}");
    }
    // Nearest other row of 300 grown rows, by brute force over the whole grown set, against
    // the base set's own nearest-neighbour distances.
    let sample: Vec<f64> = (n..rows)
        .step_by((rows - n) / 300)
        .map(|i| {
            brute_force(grown.as_slice(), dim, grown.row(i), 2)
                .into_iter()
                .find(|h| h.index != i)
                .map_or(f64::NAN, |h| h.distance())
        })
        .collect();
    let [_, grown_median, _] = deciles_10_50_90(&sample);
    let [_, base_median, _] = deciles_10_50_90(&nearest_other_distances(&base));
    assert_eq!(report.base_nn_quantiles[1], base_median);
    let ratio = grown_median / base_median;
    eprintln!(
        "nearest-neighbour median: base {base_median:.4}, grown {grown_median:.4} (x{ratio:.2})"
    );
    assert!((0.5..=1.5).contains(&ratio), "x{ratio}");
    Ok(())
}

#[test]
fn growing_is_deterministic_on_any_thread_count() -> Result<()> {
    let base = base(60, 16)?;
    let cfg = GrowConfig {
        rows: 60 + 3 * GROW_CHUNK_ROWS / 2,
        neighbours: 4,
        seed: 11,
    };
    let dir = tempfile::tempdir()?;
    let run = |threads: usize, seed: u64, name: &str| -> Result<Vec<u8>> {
        let path = dir.path().join(name);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()?;
        pool.install(|| grow_npy(&base, &GrowConfig { seed, ..cfg }, &path, &mut |_| {}))?;
        Ok(std::fs::read(&path)?)
    };
    let one = run(1, 11, "a.npy")?;
    assert_eq!(one, run(3, 11, "b.npy")?);
    assert_ne!(one, run(1, 12, "c.npy")?);
    Ok(())
}

#[test]
fn bad_requests_are_errors() -> Result<()> {
    let base = base(10, 4)?;
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("x.npy");
    let cfg = GrowConfig {
        rows: 5,
        neighbours: 2,
        seed: 0,
    };
    let e = grow_npy(&base, &cfg, &path, &mut |_| {}).expect_err("fewer rows than the base");
    assert!(e.to_string().contains("fewer than the 10 base rows"), "{e}");
    let e = grow_npy(
        &base,
        &GrowConfig {
            rows: 20,
            neighbours: 0,
            ..cfg
        },
        &path,
        &mut |_| {},
    )
    .expect_err("no neighbours");
    assert!(e.to_string().contains("neighbours"), "{e}");
    assert!(!path.exists());
    Ok(())
}
