//! The short fuzz run of `cargo test` (every parser, fixed seed, about 30 s in all in a debug
//! build: each parser gets the same share of the time), the replay of every committed finding
//! (`data/regressions/<parser>/*.bin`, each a crash or cap breach the fuzzer once found, fixed in
//! its reader), and the `.pth.tar` memo bomb (`data/pth_bomb/`, made and checked with Python by
//! `make_pth_bomb.py`).
//!
//! One `#[test]` only: this binary counts every allocation ([`ndt_fuzz::CountingAlloc`]), and
//! no other test may allocate in parallel with a measurement.

use std::path::{Path, PathBuf};
use std::time::Duration;

use ndt_fuzz::{CountingAlloc, FuzzConfig, Parser};

#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc;

fn data(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(rel)
}

/// Peak live bytes (above what was live before) of `f`.
fn peak_of<T>(f: impl FnOnce() -> T) -> (T, usize) {
    let before = ndt_fuzz::live_bytes();
    ndt_fuzz::reset_peak();
    let out = f();
    (
        out,
        usize::try_from(ndt_fuzz::peak_bytes() - before).unwrap_or(0),
    )
}

/// The `.pth.tar` whose `data.pkl` is 30 levels of memo-shared lists (2^31 lists for a copying
/// reader, as candle's) is refused before candle reads it, naming the file and the entry, within
/// a bound linear in its size.
fn pth_memo_bomb_is_refused() {
    let path = data("pth_bomb/memo_bomb_30.pth.tar");
    let len = std::fs::metadata(&path).map_or(0, |m| m.len() as usize);
    assert!(len > 0, "{} is missing", path.display());
    // A network to import into (a file this small cannot hold any config's parameters, so
    // `open_weights` would refuse it for that before reading the archive).
    let net = ndt_net::NdtTransformer::new(ndt_fuzz::tiny_config(), &candle_core::Device::Cpu)
        .unwrap_or_else(|e| panic!("tiny net: {e}"));
    let (result, peak) = peak_of(|| net.import_weights(&path));
    let msg = match result {
        Ok(()) => panic!("the memo bomb was loaded"),
        Err(e) => e.to_string(),
    };
    assert!(msg.contains("memo_bomb_30.pth.tar"), "{msg}");
    assert!(msg.contains("archive/data.pkl: pickle byte "), "{msg}");
    assert!(msg.contains("referenced too often"), "{msg}");
    // The pickle reader's tree budget, with room for `Vec` growth (at most twice the budget),
    // the file and the network the config builds (a few hundred KiB).
    let bound = 3 * ndt_pickle::expansion_limit(len) + 1024 * len + (8 << 20);
    assert!(peak <= bound, "peak heap {peak} bytes > {bound}");
}

/// Every committed finding reads within the caps, without a panic.
fn regressions_stay_fixed(target: &Path) {
    let dir = data("regressions");
    let mut replayed = 0;
    for parser in Parser::ALL {
        let Ok(entries) = std::fs::read_dir(dir.join(parser.name())) else {
            continue;
        };
        let mut files: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|e| e == "bin"))
            .collect();
        files.sort();
        for file in files {
            let mut cfg = FuzzConfig::new(target, 0);
            cfg.work_dir = target.join("work");
            let report = ndt_fuzz::replay(&cfg, parser, &file)
                .unwrap_or_else(|e| panic!("{}: {e}", file.display()));
            assert!(report.is_none(), "{}: {report:?}", file.display());
            replayed += 1;
        }
    }
    eprintln!("{replayed} committed findings replayed");
}

#[test]
fn short_fuzz_run_finds_nothing() {
    // SAFETY: the binary's only test; the harness thread waits for it.
    let backtraces = unsafe { ndt_fuzz::quiet_library_backtraces() };
    eprintln!(
        "library backtraces {}",
        if backtraces { "on" } else { "off" }
    );
    ndt_fuzz::enable_counting();
    drop(std::hint::black_box(vec![0u8; 16]));
    assert!(ndt_fuzz::allocator_installed());
    pth_memo_bomb_is_refused();
    let target = tempfile::tempdir().unwrap_or_else(|e| panic!("temp dir: {e}"));
    regressions_stay_fixed(target.path());
    let mut cfg = FuzzConfig::new(target.path(), u64::MAX);
    // The scratch inputs on a tmpfs where there is one, removed with the findings.
    if cfg.work_dir.starts_with("/dev/shm") {
        cfg.work_dir = cfg
            .work_dir
            .with_file_name(format!("ndt-fuzz-test-{}", std::process::id()));
    } else {
        cfg.work_dir = target.path().join("work");
    }
    let scratch = cfg.work_dir.clone();
    cfg.seed = 15;
    // About 30 s in all.
    cfg.seconds = Some(30.0 / Parser::ALL.len() as f64);
    // Debug builds are slower: a time finding here means several seconds.
    cfg.time_cap = Duration::from_secs(5);
    let reports = ndt_fuzz::run(&cfg, |_| {});
    let _ = std::fs::remove_dir_all(&scratch);
    let reports = reports.unwrap_or_else(|e| panic!("{e}"));
    eprint!("{}", ndt_fuzz::table(&reports));
    for r in &reports {
        // Weights without a stored config build the paper network (80 MB) before the tensor
        // comparison refuses them: a few inputs per second in a debug build.
        assert!(r.execs >= 5, "{}: only {} inputs", r.parser, r.execs);
        assert!(r.memory_cap_enforced, "{}", r.parser);
        assert!(r.findings.is_empty(), "{}: {:#?}", r.parser, r.findings);
        // Inputs stay bounded by the seeds: a corpus entry is at most size_limit(seed), and a
        // mutation of one at most size_limit of that (grown inputs used to compound 4x per
        // generation into tens of megabytes, and the corpus broke the hard cap).
        let corpus_limit = ndt_fuzz::mutate::size_limit(r.largest_seed_bytes);
        assert_eq!(r.corpus_limit_bytes, corpus_limit, "{}", r.parser);
        assert!(
            r.largest_input_bytes <= ndt_fuzz::mutate::size_limit(corpus_limit),
            "{}: an input of {} bytes from seeds of at most {}",
            r.parser,
            r.largest_input_bytes,
            r.largest_seed_bytes
        );
    }
}
