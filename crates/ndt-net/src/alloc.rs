//! Process-wide malloc tuning for tensor-sized allocations (glibc only).
//!
//! candle allocates a fresh buffer for every op output. With glibc's defaults every buffer above
//! the (dynamic) mmap threshold is `mmap`ed and `munmap`ed again, and freed heap tops are trimmed,
//! so each training step page-faults its whole working set back in: about a third of a
//! small-preset training step (24 clouds, ~2.8 s) was kernel page-fault and TLB-shootdown time.
//! [`tune_allocator_for_tensors`] keeps such blocks in the heap instead: allocations up to
//! 32 MiB (glibc's maximum threshold) come from the heap, the heap is never trimmed, and one
//! arena serves every thread (candle's worker threads otherwise grow arenas of their own that
//! are capped at 64 MiB and fall back to `mmap`). Measured on the 2-core development machine:
//! a small-preset forward + backward of 24 clouds went from 2.79 s to 2.08 s.
//!
//! The cost is that freed memory stays with the process (its peak resident size is kept), which
//! suits the binaries (training, evaluation, benches) that call it. Libraries never call it on
//! their own.

/// Largest block glibc's `mallopt(M_MMAP_THRESHOLD)` accepts on 64-bit targets (32 MiB).
#[cfg(all(target_os = "linux", target_env = "gnu"))]
const MMAP_THRESHOLD_MAX_BYTES: libc::c_int = 32 * 1024 * 1024;

/// Tunes glibc malloc for candle's allocation pattern (see the module doc); call once at the
/// start of `main`, before threads start. Returns whether every setting was accepted (always
/// `false` on targets other than Linux with glibc, where it does nothing).
pub fn tune_allocator_for_tensors() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: `mallopt` only changes allocator parameters; glibc documents it as safe to call
        // at any time, and the values are within the documented ranges.
        unsafe {
            let threshold = libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD_MAX_BYTES);
            let trim = libc::mallopt(libc::M_TRIM_THRESHOLD, libc::c_int::MAX);
            let arenas = libc::mallopt(libc::M_ARENA_MAX, 1);
            threshold == 1 && trim == 1 && arenas == 1
        }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    fn glibc_accepts_every_setting() {
        assert!(tune_allocator_for_tensors());
        // Allocations still work afterwards, large and small.
        let big = vec![1.0f32; 8 * 1024 * 1024];
        let small = std::hint::black_box(vec![2u8; 10].into_boxed_slice());
        assert_eq!(
            big.iter().map(|v| *v as f64).sum::<f64>(),
            8.0 * 1024.0 * 1024.0
        );
        assert_eq!(small.len(), 10);
    }
}
