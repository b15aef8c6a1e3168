use ndt_benches::urban_submap;
use ndt_net::{CellBatch, FrozenNet, NdtTransformer, NetConfig};
use ndt_sample::{SamplerConfig, sample_cells};
use std::time::Instant;

fn set_ftz(on: bool) {
    #[cfg(target_arch = "x86_64")]
    unsafe {
        let mut csr: u32 = 0;
        std::arch::asm!("stmxcsr [{}]", in(reg) &mut csr);
        if on {
            csr |= 0x8040
        } else {
            csr &= !0x8040
        }
        std::arch::asm!("ldmxcsr [{}]", in(reg) &csr);
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let cfg = NetConfig::paper();
    let net = FrozenNet::new(&NdtTransformer::new(
        cfg.clone(),
        &candle_core::Device::Cpu,
    )?)?;
    let reps: usize = std::env::args()
        .nth(1)
        .map(|s| s.parse().unwrap())
        .unwrap_or(3);
    let mut batches = Vec::new();
    for i in 0..8u64 {
        let s = sample_cells(&urban_submap(i), &SamplerConfig::paper())?;
        let mut b = CellBatch::new(cfg.n_cells);
        b.push(&s.cells)?;
        batches.push(b);
    }
    net.describe(&batches[0])?;
    let clouds: Vec<_> = (0..8u64).map(urban_submap).collect();
    for round in 0..2 {
        let mut a = Vec::new();
        let mut b2 = Vec::new();
        for r in 0..8 {
            let t0 = Instant::now();
            std::hint::black_box(net.describe(&batches[0])?);
            a.push(t0.elapsed().as_secs_f64() * 1e3);
            let s = sample_cells(&clouds[r % 8], &SamplerConfig::paper())?;
            let mut b = CellBatch::new(cfg.n_cells);
            b.push(&s.cells)?;
            let t0 = Instant::now();
            std::hint::black_box(net.describe(&b)?);
            b2.push(t0.elapsed().as_secs_f64() * 1e3);
        }
        a.sort_by(f64::total_cmp);
        b2.sort_by(f64::total_cmp);
        println!(
            "round {round}: after describe {:.0}  after sample_cells {:.0}",
            a[4], b2[4]
        );
    }
    if std::env::var("SKIP_FTZ").is_ok() {
        return Ok(());
    }
    for ftz in [false, true, false, true] {
        rayon::broadcast(|_| set_ftz(ftz));
        set_ftz(ftz);
        let mut line = format!("ftz {ftz}:");
        for b in &batches {
            let mut t = Vec::new();
            for _ in 0..reps {
                let t0 = Instant::now();
                std::hint::black_box(net.describe(b)?);
                t.push(t0.elapsed().as_secs_f64() * 1e3);
            }
            t.sort_by(f64::total_cmp);
            line += &format!(" {:.0}", t[reps / 2]);
        }
        println!("{line}");
    }
    Ok(())
}
