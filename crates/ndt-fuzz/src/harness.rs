//! The fuzz loop: per parser, seeds from the project's writers (each must read back), then
//! mutated inputs written to one file and fed to the reader, each under a memory cap (peak live
//! bytes of [`crate::CountingAlloc`] during the read, at most [`MemoryCap::limit`] of the input
//! length; beyond [`MemoryCap::hard_bytes`] the process aborts naming the input), a time cap
//! (an input that costs more than [`FuzzConfig::time_cap`] of CPU time, or of wall time where
//! the CPU clock is unavailable, is a finding: [`crate::clock`]; a watchdog aborts the process
//! after [`FuzzConfig::hang_cap`]) and `catch_unwind` (a panic is a finding). Findings are
//! saved as `<findings_dir>/<parser>/<hash>.bin` (64-bit FNV-1a of the input, hex).

use std::panic::AssertUnwindSafe;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::alloc;
use crate::clock::InputClock;
use crate::mutate;
use crate::{FuzzError, Parser};

/// The memory cap of one input: `floor_bytes + per_input_byte * input length` of peak live
/// allocation during its read, and an absolute `hard_bytes` that aborts the process.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct MemoryCap {
    /// Bytes allowed whatever the input (256 MiB by default).
    pub floor_bytes: usize,
    /// Bytes allowed per byte of input (256 by default: the pickle reader's tree budget is 64
    /// per byte, and a cloud of 12-byte points held as f64 plus its reading buffers is ~10).
    pub per_input_byte: usize,
    /// Live bytes at which the allocator aborts the process (2 GiB by default).
    pub hard_bytes: usize,
}

impl Default for MemoryCap {
    fn default() -> Self {
        MemoryCap {
            floor_bytes: 256 << 20,
            per_input_byte: 256,
            hard_bytes: 2 << 30,
        }
    }
}

impl MemoryCap {
    /// The cap of an input of `len` bytes.
    pub fn limit(&self, len: usize) -> usize {
        self.floor_bytes
            .saturating_add(self.per_input_byte.saturating_mul(len))
    }
}

/// What to fuzz and how long.
#[derive(Debug, Clone)]
pub struct FuzzConfig {
    /// The parsers, run one after the other.
    pub parsers: Vec<Parser>,
    /// Executions per parser.
    pub iters: u64,
    /// Wall-clock limit per parser, seconds (whichever of `iters` and this comes first).
    pub seconds: Option<f64>,
    /// The seed of every random choice.
    pub seed: u64,
    /// Scratch folder: seeds and the current input of each parser.
    pub work_dir: PathBuf,
    /// Where findings are saved (`<parser>/<hash>.bin`).
    pub findings_dir: PathBuf,
    /// An input that takes more CPU time (wall time where the CPU clock is unavailable) is a
    /// finding (1 s by default).
    pub time_cap: Duration,
    /// An input that takes longer aborts the process (a hang; 30 s by default).
    pub hang_cap: Duration,
    /// The memory cap.
    pub memory: MemoryCap,
}

impl FuzzConfig {
    /// Every parser, `iters` executions each, seed 0, default caps, findings under
    /// `target_dir/fuzz-findings`, scratch in [`default_work_dir`].
    pub fn new(target_dir: &Path, iters: u64) -> Self {
        FuzzConfig {
            parsers: Parser::ALL.to_vec(),
            iters,
            seconds: None,
            seed: 0,
            work_dir: default_work_dir(target_dir),
            findings_dir: target_dir.join("fuzz-findings"),
            time_cap: Duration::from_secs(1),
            hang_cap: Duration::from_secs(30),
            memory: MemoryCap::default(),
        }
    }
}

/// The scratch folder of a run: `/dev/shm/ndt-fuzz-<pid>` where `/dev/shm` exists (each input
/// is written to a file, and a disk can make that 50 times slower than the read), else
/// `target_dir/fuzz-work`. The caller removes it when done.
pub fn default_work_dir(target_dir: &Path) -> PathBuf {
    let shm = Path::new("/dev/shm");
    if shm.is_dir() {
        shm.join(format!("ndt-fuzz-{}", std::process::id()))
    } else {
        target_dir.join("fuzz-work")
    }
}

/// What one input broke.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Finding {
    /// `panic`, `memory` or `time`.
    pub kind: &'static str,
    /// The panic message, the peak and the cap, or the time.
    pub detail: String,
    /// The saved input.
    pub input: PathBuf,
    /// Its length.
    pub bytes: usize,
}

/// The result of one parser's run.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ParserReport {
    /// The parser's name.
    pub parser: &'static str,
    /// Inputs read.
    pub execs: u64,
    /// Inputs the reader accepted.
    pub accepted: u64,
    /// Inputs refused with an error.
    pub refused: u64,
    /// Refusals whose message does not name the input file.
    pub refused_without_file_name: u64,
    /// One such message, if any.
    pub unnamed_example: Option<String>,
    /// Wall time of the loop, seconds.
    pub wall_s: f64,
    /// Executions per second.
    pub execs_per_s: f64,
    /// The costliest input, seconds of what the time cap measures (CPU time on Unix).
    pub slowest_input_s: f64,
    /// The slowest input by wall time, seconds.
    pub slowest_wall_s: f64,
    /// The largest peak of live allocation during one read, bytes (0 if not counted).
    pub peak_live_bytes: usize,
    /// The process's peak resident set after the parser (`VmHWM`), bytes.
    pub vm_hwm_bytes: Option<u64>,
    /// Whether the counting allocator is installed (else the memory cap is not enforced).
    pub memory_cap_enforced: bool,
    /// Everything found.
    pub findings: Vec<Finding>,
    /// The largest seed, bytes.
    pub largest_seed_bytes: usize,
    /// The largest input fed to the reader, bytes.
    pub largest_input_bytes: usize,
    /// The largest input admitted to the corpus, bytes (`mutate::size_limit` of the largest
    /// seed); a mutation of the corpus is at most `size_limit` of this.
    pub corpus_limit_bytes: usize,
}

/// Runs every parser of `cfg`; `progress` sees each report as it is done.
pub fn run(
    cfg: &FuzzConfig,
    mut progress: impl FnMut(&ParserReport),
) -> Result<Vec<ParserReport>, FuzzError> {
    alloc::enable();
    let watchdog = Watchdog::start(cfg.hang_cap);
    let quiet = QuietPanics::install();
    let mut reports = Vec::with_capacity(cfg.parsers.len());
    for (i, &parser) in cfg.parsers.iter().enumerate() {
        let report = run_parser(cfg, parser, i as u64, &watchdog, &quiet)?;
        progress(&report);
        reports.push(report);
    }
    watchdog.stop();
    Ok(reports)
}

fn run_parser(
    cfg: &FuzzConfig,
    parser: Parser,
    index: u64,
    watchdog: &Watchdog,
    quiet: &QuietPanics,
) -> Result<ParserReport, FuzzError> {
    let (seeds, input) = setup(cfg, parser)?;
    let file_name = parser.file_name();

    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ index.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    let mut corpus = seeds.clone();
    // Accepted inputs join the corpus only up to the size a mutation of a seed may reach: were
    // grown inputs admitted, each generation could grow 4x again (`mutate::size_limit` is taken
    // over the corpus), and 256 corpus entries of tens of megabytes would break the hard memory
    // cap by the harness's own allocation, not the reader's.
    let corpus_limit = mutate::size_limit(seeds.iter().map(Vec::len).max().unwrap_or(0));
    let mut report = ParserReport {
        parser: parser.name(),
        execs: 0,
        accepted: 0,
        refused: 0,
        refused_without_file_name: 0,
        unnamed_example: None,
        wall_s: 0.0,
        execs_per_s: 0.0,
        slowest_input_s: 0.0,
        slowest_wall_s: 0.0,
        peak_live_bytes: 0,
        vm_hwm_bytes: None,
        memory_cap_enforced: false,
        findings: Vec::new(),
        largest_seed_bytes: seeds.iter().map(Vec::len).max().unwrap_or(0),
        largest_input_bytes: 0,
        corpus_limit_bytes: corpus_limit,
    };
    let started = Instant::now();
    let budget = cfg.seconds.map(Duration::from_secs_f64);
    alloc::set_hard_cap(
        cfg.memory.hard_bytes,
        &format!(
            "parser {}, input {} (save it before the next run)",
            parser.name(),
            input.display()
        ),
    );
    for _ in 0..cfg.iters {
        if budget.is_some_and(|b| started.elapsed() >= b) {
            break;
        }
        let data = mutate::mutate(&mut rng, &corpus, parser.structure(), parser.tokens());
        write(&input, &data)?;
        let base = alloc::live_bytes();
        alloc::reset_peak();
        watchdog.begin(parser, &input);
        let clock = InputClock::start();
        let result = std::panic::catch_unwind(AssertUnwindSafe(|| parser.read(&input)));
        let took = clock.stop();
        watchdog.end();
        let peak = usize::try_from(alloc::peak_bytes() - base).unwrap_or(0);
        report.execs += 1;
        report.largest_input_bytes = report.largest_input_bytes.max(data.len());
        report.peak_live_bytes = report.peak_live_bytes.max(peak);
        report.slowest_input_s = report.slowest_input_s.max(took.capped.as_secs_f64());
        report.slowest_wall_s = report.slowest_wall_s.max(took.wall.as_secs_f64());
        let mut found = |kind: &'static str, detail: String| -> Result<(), FuzzError> {
            let saved = save_finding(&cfg.findings_dir, parser, &data)?;
            report.findings.push(Finding {
                kind,
                detail,
                input: saved,
                bytes: data.len(),
            });
            Ok(())
        };
        match result {
            Err(payload) => found("panic", quiet.message(payload.as_ref()))?,
            Ok(Ok(())) => {
                report.accepted += 1;
                // Accepted inputs join the corpus: mutations of them reach further.
                if data.len() > corpus_limit {
                    // Too large to join (see `corpus_limit`).
                } else if corpus.len() < 256 {
                    corpus.push(data.clone());
                } else {
                    let i = rand::Rng::random_range(&mut rng, seeds.len()..corpus.len());
                    corpus[i] = data.clone();
                }
            }
            Ok(Err(message)) => {
                report.refused += 1;
                if !message.contains(file_name) && !message.contains(&*input.to_string_lossy()) {
                    report.refused_without_file_name += 1;
                    report.unnamed_example.get_or_insert(message);
                }
            }
        }
        let limit = cfg.memory.limit(data.len());
        if peak > limit {
            found(
                "memory",
                format!("peak live allocation {peak} bytes > cap {limit} bytes"),
            )?;
        }
        if took.capped > cfg.time_cap {
            found("time", took.over(cfg.time_cap))?;
        }
    }
    alloc::set_hard_cap(usize::MAX, "");
    report.wall_s = started.elapsed().as_secs_f64();
    report.execs_per_s = report.execs as f64 / report.wall_s.max(1e-9);
    report.vm_hwm_bytes = alloc::vm_hwm_bytes();
    report.memory_cap_enforced = alloc::installed();
    Ok(report)
}

/// Makes the parser's seeds and companions under the work folder, checks that the reader
/// accepts every seed, and returns the seeds and the input path.
fn setup(cfg: &FuzzConfig, parser: Parser) -> Result<(Vec<Vec<u8>>, PathBuf), FuzzError> {
    let seed_dir = cfg.work_dir.join("seeds").join(parser.name());
    let seeds = parser.seeds(&seed_dir)?;
    let input_dir = cfg.work_dir.join("inputs").join(parser.name());
    std::fs::create_dir_all(&input_dir).map_err(|e| FuzzError::io(&input_dir, e))?;
    for (from, name) in parser.companions(&seed_dir) {
        let to = input_dir.join(name);
        std::fs::copy(&from, &to).map_err(|e| FuzzError::io(&from, e))?;
    }
    let input = input_dir.join(parser.file_name());
    for seed in &seeds {
        write(&input, seed)?;
        parser.read(&input).map_err(|message| FuzzError::Seed {
            parser: parser.name(),
            message: format!("the reader refuses a seed: {message}"),
        })?;
    }
    Ok((seeds, input))
}

/// Reads the saved input `file` with `parser` under the caps of `cfg` (as the fuzz loop
/// does); the finding it still causes, if any (not saved again).
pub fn replay(cfg: &FuzzConfig, parser: Parser, file: &Path) -> Result<Option<Finding>, FuzzError> {
    alloc::enable();
    let (_, input) = setup(cfg, parser)?;
    let data = std::fs::read(file).map_err(|e| FuzzError::io(file, e))?;
    write(&input, &data)?;
    let quiet = QuietPanics::install();
    alloc::set_hard_cap(
        cfg.memory.hard_bytes,
        &format!("parser {}, input {}", parser.name(), file.display()),
    );
    let base = alloc::live_bytes();
    alloc::reset_peak();
    let clock = InputClock::start();
    let result = std::panic::catch_unwind(AssertUnwindSafe(|| parser.read(&input)));
    let took = clock.stop();
    let peak = usize::try_from(alloc::peak_bytes() - base).unwrap_or(0);
    alloc::set_hard_cap(usize::MAX, "");
    let finding = |kind, detail| Finding {
        kind,
        detail,
        input: file.to_path_buf(),
        bytes: data.len(),
    };
    let limit = cfg.memory.limit(data.len());
    Ok(match result {
        Err(payload) => Some(finding("panic", quiet.message(payload.as_ref()))),
        Ok(_) if peak > limit => Some(finding(
            "memory",
            format!("peak live allocation {peak} bytes > cap {limit} bytes"),
        )),
        Ok(_) if took.capped > cfg.time_cap => Some(finding("time", took.over(cfg.time_cap))),
        Ok(_) => None,
    })
}

fn write(path: &Path, data: &[u8]) -> Result<(), FuzzError> {
    std::fs::write(path, data).map_err(|e| FuzzError::io(path, e))
}

/// 64-bit FNV-1a: names a finding by its content, stable across runs and Rust versions.
pub fn fnv1a(data: &[u8]) -> u64 {
    data.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

fn save_finding(dir: &Path, parser: Parser, data: &[u8]) -> Result<PathBuf, FuzzError> {
    let dir = dir.join(parser.name());
    std::fs::create_dir_all(&dir).map_err(|e| FuzzError::io(&dir, e))?;
    let path = dir.join(format!("{:016x}.bin", fnv1a(data)));
    write(&path, data)?;
    Ok(path)
}

/// Aborts the process when one input runs longer than the hang cap, naming it.
struct Watchdog {
    /// Nanoseconds since `epoch` when the current input began; 0 when idle.
    started_ns: Arc<AtomicU64>,
    note: Arc<Mutex<String>>,
    stop: Arc<AtomicBool>,
    epoch: Instant,
}

impl Watchdog {
    fn start(cap: Duration) -> Self {
        let started_ns = Arc::new(AtomicU64::new(0));
        let note = Arc::new(Mutex::new(String::new()));
        let stop = Arc::new(AtomicBool::new(false));
        let epoch = Instant::now();
        let (s, n, st) = (started_ns.clone(), note.clone(), stop.clone());
        std::thread::spawn(move || {
            while !st.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_millis(100));
                let begun = s.load(Ordering::Relaxed);
                if begun == 0 {
                    continue;
                }
                let now = epoch.elapsed().as_nanos() as u64;
                if now.saturating_sub(begun) > cap.as_nanos() as u64 {
                    let note = n.lock().map(|g| g.clone()).unwrap_or_default();
                    eprintln!("\nfuzz: an input ran longer than {cap:?} (a hang): {note}");
                    std::process::abort();
                }
            }
        });
        Watchdog {
            started_ns,
            note,
            stop,
            epoch,
        }
    }

    fn begin(&self, parser: Parser, input: &Path) {
        if let Ok(mut n) = self.note.lock()
            && n.is_empty()
        {
            *n = format!("parser {parser}, input {}", input.display());
        }
        let now = (self.epoch.elapsed().as_nanos() as u64).max(1);
        self.started_ns.store(now, Ordering::Relaxed);
    }

    fn end(&self) {
        self.started_ns.store(0, Ordering::Relaxed);
        if let Ok(mut n) = self.note.lock() {
            n.clear();
        }
    }

    fn stop(self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

/// A panic hook that keeps the last panic's location instead of printing it; the previous
/// hook comes back on drop.
struct QuietPanics {
    last: Arc<Mutex<String>>,
}

impl QuietPanics {
    fn install() -> Self {
        let last = Arc::new(Mutex::new(String::new()));
        let l = last.clone();
        std::panic::set_hook(Box::new(move |info| {
            if let Ok(mut g) = l.lock() {
                *g = info
                    .location()
                    .map(|loc| format!("{}:{}", loc.file(), loc.line()))
                    .unwrap_or_default();
            }
        }));
        QuietPanics { last }
    }

    /// The panic's message and location.
    fn message(&self, payload: &(dyn std::any::Any + Send)) -> String {
        let msg = payload
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| payload.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "(non-string panic payload)".into());
        let at = self.last.lock().map(|g| g.clone()).unwrap_or_default();
        format!("{msg} at {at}")
    }
}

impl Drop for QuietPanics {
    fn drop(&mut self) {
        let _ = std::panic::take_hook();
    }
}

/// The reports as a text table: parser, executions, wall, execs/s, peak live, VmHWM, costliest
/// input (CPU ms), slowest input (wall ms), accepted,
/// findings.
pub fn table(reports: &[ParserReport]) -> String {
    let mib = |b: f64| b / f64::from(1 << 20);
    let mut out = format!(
        "{:<18} {:>10} {:>9} {:>9} {:>10} {:>10} {:>9} {:>9} {:>9} {:>8}\n",
        "parser",
        "execs",
        "wall_s",
        "execs/s",
        "peak_MiB",
        "VmHWM_MiB",
        "slow_ms",
        "wall_ms",
        "accepted",
        "findings"
    );
    for r in reports {
        out.push_str(&format!(
            "{:<18} {:>10} {:>9.1} {:>9.0} {:>10.1} {:>10.1} {:>9.1} {:>9.1} {:>9} {:>8}\n",
            r.parser,
            r.execs,
            r.wall_s,
            r.execs_per_s,
            mib(r.peak_live_bytes as f64),
            r.vm_hwm_bytes.map_or(f64::NAN, |b| mib(b as f64)),
            r.slowest_input_s * 1e3,
            r.slowest_wall_s * 1e3,
            r.accepted,
            r.findings.len()
        ));
    }
    out
}
