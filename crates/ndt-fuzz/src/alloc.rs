//! [`CountingAlloc`]: the global allocator of a fuzz process. It counts the live bytes of the
//! whole process and their peak, so the harness can fail an input whose reader allocated more
//! than its memory cap, and it refuses (aborts the process, naming the input) any allocation
//! beyond a hard cap, so a memory bomb is a finding instead of an out-of-memory kill.
//!
//! Only a binary can install it (`#[global_allocator] static A: CountingAlloc =
//! CountingAlloc;`: the `xtask` binary and this crate's test do); without it [`live_bytes`] and
//! [`peak_bytes`] stay 0 and [`installed`] is false, and the harness reports the memory cap as
//! not enforced. It counts only after [`enable`] (the harness calls it): until then an
//! allocation costs one relaxed load more than [`ndt_net::TensorAllocator`]'s, so the other `xtask`
//! tasks (benchmarks) run as before. Live bytes are counted from that moment (blocks freed
//! that were allocated before count negative), so only differences are meaningful.

use std::alloc::{GlobalAlloc, Layout};
use std::sync::atomic::{AtomicBool, AtomicIsize, AtomicUsize, Ordering};

// The allocator every call goes to: the workspace binaries' own.
use ndt_net::TensorAllocator as Inner;

/// The counting allocator (over [`ndt_net::TensorAllocator`], the allocator of the other binaries).
#[derive(Debug, Clone, Copy, Default)]
pub struct CountingAlloc;

static LIVE: AtomicIsize = AtomicIsize::new(0);
static PEAK: AtomicIsize = AtomicIsize::new(0);
static HARD_CAP: AtomicIsize = AtomicIsize::new(isize::MAX);
static INSTALLED: AtomicBool = AtomicBool::new(false);
static ENABLED: AtomicBool = AtomicBool::new(false);

/// Starts counting (for the rest of the process).
pub fn enable() {
    ENABLED.store(true, Ordering::SeqCst);
}

/// A message written (without allocating) before the process aborts on a hard-cap breach.
static ABORT_NOTE: std::sync::Mutex<[u8; 512]> = std::sync::Mutex::new([0; 512]);
static ABORT_NOTE_LEN: AtomicUsize = AtomicUsize::new(0);

/// Live bytes now (0 unless [`CountingAlloc`] is the global allocator).
pub fn live_bytes() -> isize {
    LIVE.load(Ordering::Relaxed)
}

/// Peak live bytes since the last [`reset_peak`].
pub fn peak_bytes() -> isize {
    PEAK.load(Ordering::Relaxed)
}

/// Starts a new peak at the current live bytes.
pub fn reset_peak() {
    PEAK.store(LIVE.load(Ordering::Relaxed), Ordering::Relaxed);
}

/// Whether [`CountingAlloc`] is the global allocator of this process (it has counted).
pub fn installed() -> bool {
    INSTALLED.load(Ordering::Relaxed)
}

/// Sets the live-byte limit (above the live bytes now) beyond which an allocation aborts the
/// process, and the note printed first (e.g. which input was being read; cut at 512 bytes);
/// `usize::MAX` lifts it.
pub fn set_hard_cap(bytes: usize, note: &str) {
    if let Ok(mut buf) = ABORT_NOTE.lock() {
        let n = note.len().min(buf.len());
        buf[..n].copy_from_slice(&note.as_bytes()[..n]);
        ABORT_NOTE_LEN.store(n, Ordering::Relaxed);
    }
    let cap = isize::try_from(bytes).map_or(isize::MAX, |b| b.saturating_add(live_bytes()));
    HARD_CAP.store(cap, Ordering::Relaxed);
}

/// Writes the abort note to stderr with `write(2)` (no allocation) and aborts.
fn breach() -> ! {
    let n = ABORT_NOTE_LEN.load(Ordering::Relaxed);
    // The lock is never held across an allocation, so it cannot be ours; try once.
    if let Ok(buf) = ABORT_NOTE.try_lock() {
        use std::io::Write;
        let mut err = std::io::stderr().lock();
        let _ = err.write_all(b"\nfuzz: allocation beyond the hard memory cap: ");
        let _ = err.write_all(&buf[..n]);
        let _ = err.write_all(b"\n");
    }
    std::process::abort()
}

impl CountingAlloc {
    #[inline]
    fn counted(&self, size: usize) {
        if !ENABLED.load(Ordering::Relaxed) {
            return;
        }
        INSTALLED.store(true, Ordering::Relaxed);
        let size = isize::try_from(size).unwrap_or(isize::MAX);
        let live = LIVE.fetch_add(size, Ordering::Relaxed).saturating_add(size);
        PEAK.fetch_max(live, Ordering::Relaxed);
        if live > HARD_CAP.load(Ordering::Relaxed) {
            // No further allocation may go through the cap check while the note is printed.
            HARD_CAP.store(isize::MAX, Ordering::Relaxed);
            breach();
        }
    }

    #[inline]
    fn freed(&self, size: usize) {
        if ENABLED.load(Ordering::Relaxed) {
            LIVE.fetch_sub(
                isize::try_from(size).unwrap_or(isize::MAX),
                Ordering::Relaxed,
            );
        }
    }
}

// SAFETY: every call goes to `Inner` with the caller's layout; the counters are atomics.
unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        self.counted(layout.size());
        // SAFETY: the caller's contract is `Inner`'s.
        unsafe { Inner.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        self.counted(layout.size());
        // SAFETY: the caller's contract is `Inner`'s.
        unsafe { Inner.alloc_zeroed(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        self.freed(layout.size());
        // SAFETY: the caller's contract is `Inner`'s.
        unsafe { Inner.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if new_size > layout.size() {
            self.counted(new_size - layout.size());
        } else {
            self.freed(layout.size() - new_size);
        }
        // SAFETY: the caller's contract is `Inner`'s.
        unsafe { Inner.realloc(ptr, layout, new_size) }
    }
}

/// The process's peak resident set (`VmHWM` of `/proc/self/status`), in bytes; `None` where
/// there is no such file.
pub fn vm_hwm_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}
