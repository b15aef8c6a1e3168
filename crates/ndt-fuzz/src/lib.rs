//! `ndt-fuzz`: a fuzzing harness for every reader of user files, on stable Rust.
//!
//! Each [`Parser`] names one public reader as the commands call it (cloud formats, LZF through
//! PCD `binary_compressed`, cell files, npy descriptors, pickles, safetensors and `.pth.tar`
//! weights, CSVs, JSON and TOML configs, manifests). [`run`] starts from valid seeds made by the
//! project's writers and feeds seeded structure-aware mutations of them ([`mutate`]) to the
//! reader under a memory cap, a time cap and `catch_unwind`; a panic, a cap breach or a hang is
//! a [`Finding`], saved under [`FuzzConfig::findings_dir`]. Same seed, same inputs.
//!
//! The memory cap needs the counting allocator in the binary:
//!
//! ```no_run
//! #[global_allocator]
//! static ALLOC: ndt_fuzz::CountingAlloc = ndt_fuzz::CountingAlloc;
//!
//! let cfg = ndt_fuzz::FuzzConfig::new(std::path::Path::new("target"), 1000);
//! let reports = ndt_fuzz::run(&cfg, |r| eprintln!("{}: {} execs", r.parser, r.execs))?;
//! print!("{}", ndt_fuzz::table(&reports));
//! assert!(reports.iter().all(|r| r.findings.is_empty()));
//! # Ok::<(), ndt_fuzz::FuzzError>(())
//! ```

mod alloc;
mod backtraces;
mod clock;
mod error;
mod harness;
pub mod mutate;
mod targets;

pub use alloc::{
    CountingAlloc, enable as enable_counting, installed as allocator_installed, live_bytes,
    peak_bytes, reset_peak, vm_hwm_bytes,
};
pub use backtraces::{library_backtraces_on, quiet_library_backtraces};
pub use error::FuzzError;
pub use harness::{
    Finding, FuzzConfig, MemoryCap, ParserReport, default_work_dir, fnv1a, replay, run, table,
};
pub use targets::{Parser, tiny_config};
