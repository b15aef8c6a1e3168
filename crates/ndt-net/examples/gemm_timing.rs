//! Times the eval forward's packed matrix product on its own: `cargo run --release -p ndt-net
//! --example gemm_timing -- [rows] [in] [out] [reps]` (default the paper's feed-forward
//! `2000 x 256 -> 1024`). Prints the kernel level (`NDT_ISA` lowers it), the best and median
//! ms per product and GFLOP/s (`2 * rows * in * out` flops).

use std::time::Instant;

fn main() -> Result<(), ndt_net::NetError> {
    let arg = |i: usize, d: usize| -> usize {
        std::env::args()
            .nth(i)
            .and_then(|s| s.parse().ok())
            .unwrap_or(d)
    };
    let (rows, inp, out, reps) = (arg(1, 2000), arg(2, 256), arg(3, 1024), arg(4, 30));
    let w: Vec<f32> = (0..out * inp)
        .map(|i| ((i * 7919) % 1000) as f32 / 1000.0 - 0.5)
        .collect();
    let x: Vec<f32> = (0..rows * inp)
        .map(|i| ((i * 104_729) % 1000) as f32 / 1000.0 - 0.5)
        .collect();
    let lin = ndt_net::PackedLinear::new(&w, out, inp, None, false)?;
    lin.forward(&x, rows)?;
    let mut times = Vec::with_capacity(reps);
    for _ in 0..reps {
        let t = Instant::now();
        std::hint::black_box(lin.forward(&x, rows)?);
        times.push(t.elapsed().as_secs_f64());
    }
    times.sort_by(f64::total_cmp);
    let flops = 2.0 * (rows * inp * out) as f64;
    let (best, median) = (times[0], times[times.len() / 2]);
    println!(
        "{}; {:?}: {rows}x{inp}->{out}: best {:.3} ms ({:.1} GFLOP/s), median {:.3} ms ({:.1} GFLOP/s)",
        ndt_cpu::describe(),
        lin.level(),
        best * 1e3,
        flops / best / 1e9,
        median * 1e3,
        flops / median / 1e9
    );
    Ok(())
}
