//! `cargo xtask fuzz`: the fuzzing harness of every reader (`ndt_fuzz`), on stable Rust.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result, bail};

/// Feeds seeded structure-aware mutations of valid files to every parser (or one) under a
/// memory cap and a time cap; exits non-zero if anything panicked, broke a cap or hung.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// One parser (pcd, lzf, ply, las, pointnetvlad-bin, kitti-bin, npy-cloud, cells-ndt,
    /// cells-official, npy-descriptors, pickle-eval-database, pickle-eval-query,
    /// pickle-training, safetensors, pth, places-csv, ins-csv, net-config, train-config,
    /// sampler-spec, manifest, eval-sets-json, places-json); repeat for several; default: all.
    #[arg(long = "parser", value_name = "P")]
    parsers: Vec<ndt_fuzz::Parser>,
    /// Executions per parser.
    #[arg(long, default_value_t = 10_000)]
    iters: u64,
    /// Wall-clock limit per parser, seconds (whichever of --iters and this comes first).
    #[arg(long)]
    seconds: Option<f64>,
    /// Seed of every random choice: the same seed makes the same inputs.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// An input that costs more CPU time than this (the whole process's, during its read) is
    /// a finding, seconds.
    #[arg(long, default_value_t = 1.0)]
    time_cap_s: f64,
    /// Folder of the findings (`<parser>/<hash>.bin`) and the scratch inputs.
    #[arg(long, default_value = "target")]
    target_dir: PathBuf,
    /// Print the reports as JSON on stdout (the table goes to stderr).
    #[arg(long)]
    json: bool,
    /// Read these saved inputs (findings) with the one --parser under the caps instead of
    /// fuzzing, and say what each still breaks.
    #[arg(long, value_name = "FILE")]
    replay: Vec<PathBuf>,
    /// Keep library backtraces on where `RUST_BACKTRACE` asks for them. By default they are
    /// off (`RUST_LIB_BACKTRACE=0`): candle captures and symbolises one per error, which costs
    /// each refused weight file tenths of a second and the process 150 MB, the environment's
    /// cost rather than the reader's.
    #[arg(long)]
    backtraces: bool,
}

pub fn run(args: Args) -> Result<()> {
    let backtraces = if args.backtraces {
        ndt_fuzz::library_backtraces_on()
    } else {
        // SAFETY: xtask runs one task on its main thread and has started no other thread.
        unsafe { ndt_fuzz::quiet_library_backtraces() }
    };
    let mut cfg = ndt_fuzz::FuzzConfig::new(&args.target_dir, args.iters);
    if !args.parsers.is_empty() {
        cfg.parsers = args.parsers;
    }
    cfg.seconds = args.seconds;
    cfg.seed = args.seed;
    cfg.time_cap = Duration::try_from_secs_f64(args.time_cap_s)
        .with_context(|| format!("--time-cap-s {}", args.time_cap_s))?;
    if !args.replay.is_empty() {
        let [parser] = cfg.parsers[..] else {
            bail!("--replay needs exactly one --parser");
        };
        let mut broken = 0;
        for file in &args.replay {
            match ndt_fuzz::replay(&cfg, parser, file)? {
                Some(f) => {
                    broken += 1;
                    eprintln!("{}: {} {}", file.display(), f.kind, f.detail);
                }
                None => eprintln!("{}: fine", file.display()),
            }
        }
        let _ = std::fs::remove_dir_all(&cfg.work_dir);
        if broken > 0 {
            bail!(
                "{broken} of {} inputs still break {parser}",
                args.replay.len()
            );
        }
        return Ok(());
    }
    eprintln!(
        "fuzz: seed {}, {} parser(s), {} executions each{}, caps: {:?} per input, {} MiB + {} B per input byte (hard {} MiB), library backtraces {}",
        cfg.seed,
        cfg.parsers.len(),
        cfg.iters,
        cfg.seconds.map_or(String::new(), |s| format!(" or {s} s")),
        cfg.time_cap,
        cfg.memory.floor_bytes >> 20,
        cfg.memory.per_input_byte,
        cfg.memory.hard_bytes >> 20,
        if backtraces { "on" } else { "off" },
    );
    let result = ndt_fuzz::run(&cfg, |r| {
        eprintln!(
            "{:<18} {:>10} execs {:>8.1} s {:>8.0}/s  findings {}",
            r.parser,
            r.execs,
            r.wall_s,
            r.execs_per_s,
            r.findings.len()
        );
    });
    // The scratch inputs are this process's own; a finding is saved elsewhere.
    let _ = std::fs::remove_dir_all(&cfg.work_dir);
    let reports = result?;
    eprint!("{}", ndt_fuzz::table(&reports));
    if args.json {
        println!("{}", serde_json::to_string_pretty(&reports)?);
    }
    let findings: Vec<_> = reports.iter().flat_map(|r| &r.findings).collect();
    for f in &findings {
        eprintln!(
            "finding: {} {} ({} bytes): {}",
            f.kind,
            f.input.display(),
            f.bytes,
            f.detail
        );
    }
    if !findings.is_empty() {
        bail!(
            "{} finding(s), saved under {}",
            findings.len(),
            cfg.findings_dir.display()
        );
    }
    Ok(())
}
