//! Pickle bombs (`data/pickle/bombs/*.pickle`, made and checked with Python's `pickle.load` by
//! `data/pickle/make_bombs.py`): a few hundred bytes of memo-shared objects that a copying reader
//! expands to gigabytes (the 25-level one took 1.7 GB in `ndt recall`). The reader must refuse each
//! with a pickle error naming the file, and its peak heap while doing so must stay within a bound
//! linear in the file size: this binary counts every allocation (no wall-clock assert).
//!
//! One `#[test]` only, so that no other test allocates in parallel with the measurement.

use std::alloc::{GlobalAlloc, Layout, System};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use ndt_data::DataError;
use ndt_data::pickle;
use ndt_data::sets::TrainingQueries;
use ndt_data::sets_pickle::OfficialEvalSets;
use ndt_places::EvalSets;

/// The system allocator, counting the bytes live now and the peak since the last reset.
struct Counting;

static LIVE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        // SAFETY: forwarded unchanged to the system allocator.
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            let live = LIVE.fetch_add(layout.size(), Ordering::Relaxed) + layout.size();
            PEAK.fetch_max(live, Ordering::Relaxed);
        }
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.dealloc(ptr, layout) };
        LIVE.fetch_sub(layout.size(), Ordering::Relaxed);
    }
}

#[global_allocator]
static ALLOC: Counting = Counting;

fn bomb(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/pickle/bombs")
        .join(format!("{name}.pickle"))
}

const BOMBS: [&str; 8] = [
    "lists_25_p4",
    "lists_60_p4",
    "lists_30_p0",
    "lists_30_p1",
    "tuples_40_p2",
    "dicts_40_p5",
    "strings_20_p4",
    "self_list_p4",
];

/// Peak heap (bytes above what was live before) of `f`.
fn peak_of<T>(f: impl FnOnce() -> T) -> (T, usize) {
    let before = LIVE.load(Ordering::Relaxed);
    PEAK.store(before, Ordering::Relaxed);
    let out = f();
    (out, PEAK.load(Ordering::Relaxed).saturating_sub(before))
}

fn assert_refused(name: &str, err: DataError) {
    let msg = err.to_string();
    assert!(matches!(err, DataError::Pickle { .. }), "{name}: {msg}");
    assert!(
        msg.contains(&format!("{name}.pickle: pickle byte ")),
        "{msg}"
    );
    assert!(
        msg.contains("shared objects are referenced too often") || msg.contains("nesting deeper"),
        "{msg}"
    );
}

#[test]
fn pickle_bombs_are_refused_within_a_memory_bound() -> Result<(), DataError> {
    for name in BOMBS {
        let path = bomb(name);
        let len = std::fs::metadata(&path)
            .map_err(|source| DataError::Io {
                path: path.clone(),
                source,
            })?
            .len() as usize;
        // The tree budget, with room for `Vec` growth (at most twice the budget) and the file.
        let bound = 3 * pickle::expansion_limit(len) + 1024 * len;
        let (result, peak) = peak_of(|| pickle::read(&path));
        let err = result.expect_err("a bomb must be refused");
        assert_refused(name, err.into());
        assert!(peak <= bound, "{name}: peak heap {peak} bytes > {bound}");
        // The set readers (what `ndt recall` and training call) refuse it the same way.
        let (result, peak) = peak_of(|| EvalSets::read_official(&path, &path));
        assert_refused(name, result.expect_err("a bomb must be refused"));
        assert!(
            peak <= bound,
            "{name}: eval sets peak heap {peak} bytes > {bound}"
        );
        let (result, peak) = peak_of(|| TrainingQueries::read_official(&path));
        assert_refused(name, result.expect_err("a bomb must be refused"));
        assert!(
            peak <= bound,
            "{name}: training peak heap {peak} bytes > {bound}"
        );
    }
    // The bound is not vacuous: a real evaluation pickle (236 rows) stays far below the floor.
    let golden = ndt_testkit::golden::recall_dir();
    let (sets, peak) = peak_of(|| {
        EvalSets::read_official(
            &golden.join("evaluation_database.pickle"),
            &golden.join("evaluation_query.pickle"),
        )
    });
    assert_eq!(sets?.databases.len(), 4);
    assert!(
        peak < pickle::EXPANSION_FLOOR / 4,
        "golden sets: peak heap {peak}"
    );
    Ok(())
}
