//! The allocator for tensor-sized allocations: [`TensorAllocator`], the global allocator every
//! binary of the workspace declares, and [`tune_allocator_for_tensors`], which each binary calls
//! first thing in `main`.
//!
//! candle allocates a fresh buffer for every op output and frees it when the op's last user
//! drops it, so a training step allocates and frees gigabytes in blocks of 1-100 MiB. The
//! system allocators hand such blocks back to the kernel and page-fault them in again on the
//! next step:
//! - glibc `mmap`s every block above its (dynamic) mmap threshold and `munmap`s it on free,
//!   and trims freed heap tops. `mallopt` keeps blocks up to 32 MiB (its maximum threshold) in
//!   the heap and stops the trimming; that took a small-preset forward + backward of 24 clouds
//!   from 2.79 s to 2.08 s. At 64 clouds many tensors (`[64 000, 256]` f32 is 65 MB) are larger
//!   than 32 MiB, and the kernel's page faults and TLB shootdowns were still a third of the
//!   step (`perf`, 2-core AMD EPYC);
//! - mimalloc, with its default purge delay of 1 s, returns freed memory to the kernel as well
//!   between two steps.
//!
//! [`TensorAllocator`] is mimalloc (feature `mimalloc`, default on), and
//! [`tune_allocator_for_tensors`] turns its purging off, so freed blocks are reused as they
//! are: the 64-cloud step page-faults 2.6 thousand times instead of 3.8 million. The glibc
//! settings are kept for whatever still calls glibc's `malloc` (C libraries) and for builds
//! without the feature, where [`TensorAllocator`] is the system allocator.
//!
//! The cost is that freed memory stays with the process (its peak resident size is kept), which
//! suits the binaries (training, evaluation, benches) that call it. Libraries never call it on
//! their own, and declaring the global allocator is the binary's choice.

/// The global allocator of the workspace's binaries: mimalloc with the `mimalloc` feature
/// (default), otherwise the system allocator. Declare it in a binary's root module, then call
/// [`tune_allocator_for_tensors`] at the start of `main`:
///
/// ```
/// #[global_allocator]
/// static GLOBAL: ndt_net::TensorAllocator = ndt_net::TensorAllocator;
///
/// fn main() {
///     assert!(ndt_net::tune_allocator_for_tensors());
///     let block = vec![0f32; 16 << 20]; // 64 MiB: above glibc's largest mmap threshold
///     assert_eq!(block.len(), 16 << 20);
/// }
/// ```
#[cfg(feature = "mimalloc")]
pub use mimalloc::MiMalloc as TensorAllocator;
/// The global allocator of the workspace's binaries: the system allocator (this build has no
/// `mimalloc` feature).
#[cfg(not(feature = "mimalloc"))]
pub use std::alloc::System as TensorAllocator;

/// Largest block glibc's `mallopt(M_MMAP_THRESHOLD)` accepts on 64-bit targets (32 MiB).
#[cfg(all(target_os = "linux", target_env = "gnu"))]
const MMAP_THRESHOLD_MAX_BYTES: libc::c_int = 32 * 1024 * 1024;

/// mimalloc's `mi_option_purge_delay` (its `mi_option_e` of the v3 sources that
/// libmimalloc-sys 0.1.49 builds; the crate names no constant for it): milliseconds before freed
/// memory goes back to the kernel, -1 for never.
#[cfg(feature = "mimalloc")]
const MI_OPTION_PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

/// Tunes the allocators for candle's allocation pattern (see the module doc): mimalloc never
/// purges freed memory, and glibc keeps blocks up to 32 MiB in a never-trimmed heap with one
/// arena. Call once at the start of `main`, before threads start. Returns whether every
/// setting was accepted (`false` where there is nothing to tune: no mimalloc and no glibc).
pub fn tune_allocator_for_tensors() -> bool {
    #[cfg(feature = "mimalloc")]
    let mimalloc = {
        // SAFETY: `mi_option_set` only changes an allocator parameter; mimalloc documents
        // options as settable at any time, and -1 is the documented "never" of this option.
        unsafe {
            libmimalloc_sys::mi_option_set(MI_OPTION_PURGE_DELAY, -1);
            libmimalloc_sys::mi_option_get(MI_OPTION_PURGE_DELAY) == -1
        }
    };
    #[cfg(not(feature = "mimalloc"))]
    let mimalloc = true;
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    let glibc = {
        // SAFETY: `mallopt` only changes allocator parameters; glibc documents it as safe to call
        // at any time, and the values are within the documented ranges.
        unsafe {
            let threshold = libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD_MAX_BYTES);
            let trim = libc::mallopt(libc::M_TRIM_THRESHOLD, libc::c_int::MAX);
            let arenas = libc::mallopt(libc::M_ARENA_MAX, 1);
            threshold == 1 && trim == 1 && arenas == 1
        }
    };
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    let glibc = cfg!(feature = "mimalloc");
    mimalloc && glibc
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    #[cfg(any(feature = "mimalloc", all(target_os = "linux", target_env = "gnu")))]
    fn every_setting_is_accepted() {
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

    /// The purge-delay index names the option it claims, read from the defaults of mimalloc's
    /// v3 options table: `purge_delay` (15) is 1000 ms, between `deprecated_eager_commit_delay`
    /// (14, default 1) and `use_numa_nodes` (16, default 0).
    #[test]
    #[cfg(feature = "mimalloc")]
    fn the_purge_delay_index_is_mimallocs() {
        // SAFETY: reading options has no side effect besides initialising them from the
        // environment.
        let [before, purge, after] = [-1, 0, 1]
            .map(|d| unsafe { libmimalloc_sys::mi_option_get(MI_OPTION_PURGE_DELAY + d) });
        // The default, or -1 when another test of this process already tuned it.
        assert!(purge == 1000 || purge == -1, "option 15 is {purge}");
        assert_eq!((before, after), (1, 0), "options 14 and 16");
    }
}
