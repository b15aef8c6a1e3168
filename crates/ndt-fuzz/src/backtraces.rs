//! Library backtraces in a fuzz process. With `RUST_BACKTRACE=1` in the environment (common on
//! developer machines and CI), `std::backtrace::Backtrace::capture` captures, and candle builds
//! one into every error it returns and prints the ones it skips past: each symbolises the fuzz
//! binary's debug information. Measured on the `pth` parser (release `xtask`, AMD EPYC): a
//! refused input replays in 0.24 s at 169 MB peak RSS with them and 0.01 s at 9 MB without;
//! 70 s of fuzzing peaks at 172 MiB `VmHWM` (84 MiB of it counted: the symboliser's caches) with
//! them and 17 MiB without. That cost is the environment's, not the reader's, so the harness
//! runs with library backtraces off unless asked.

/// Whether library backtraces are captured in this process (`RUST_LIB_BACKTRACE`, else
/// `RUST_BACKTRACE`, as `std` reads them once per process).
pub fn library_backtraces_on() -> bool {
    std::backtrace::Backtrace::capture().status() == std::backtrace::BacktraceStatus::Captured
}

/// Sets `RUST_LIB_BACKTRACE=0` (library backtraces off; panic backtraces still follow
/// `RUST_BACKTRACE`) unless `RUST_LIB_BACKTRACE` is already set, and returns whether library
/// backtraces are on afterwards. `std` reads the variables at the first capture, so this
/// works only before the process has captured any backtrace.
///
/// # Safety
///
/// It sets an environment variable: call it while no other thread of the process may read or
/// write the environment (at the start of `main`, or in a test binary's only test).
pub unsafe fn quiet_library_backtraces() -> bool {
    if std::env::var_os("RUST_LIB_BACKTRACE").is_none() {
        // SAFETY: the caller guarantees that no other thread touches the environment.
        unsafe { std::env::set_var("RUST_LIB_BACKTRACE", "0") };
    }
    library_backtraces_on()
}
