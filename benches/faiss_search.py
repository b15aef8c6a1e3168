"""Side-by-side timing of faiss-cpu IndexFlatL2 on the data of benches/search.rs (not in CI).

Setup (once; the script re-runs itself in that venv when started with another python):
    python3 -m venv /tmp/ndt-faiss-venv
    /tmp/ndt-faiss-venv/bin/pip install faiss-cpu numpy
Run (after `cargo bench -p ndt-benches --bench search` wrote the data):
    python3 benches/faiss_search.py [--dir /tmp/ndt-search-bench] [--threads 2] [--sizes 10000,100000]

Times, over the first 10k and 100k database rows (the rows the criterion bench uses), with faiss
on `--threads` OpenMP threads (default 2, what the Rust side gets on the reference machine):
- batch: top-25 of the 1,000 queries in one call (best and median of `--repeats`, plus the
  process CPU time per call, which stays meaningful on a machine other jobs share);
- single: top-25 of one query per call, over the first 200 queries (best and median).
It also checks that faiss's neighbour sets agree with an exact float64 scan on 20 queries.
"""
import argparse
import os
import statistics
import sys
import time

from faiss_venv import ensure_faiss  # noqa: E402 (benches/ is on sys.path)
K = 25


def timed(fn, repeats):
    """(wall seconds per call, CPU seconds per call) lists over `repeats` calls."""
    walls, cpus = [], []
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        fn()
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    return walls, cpus


def main():
    ensure_faiss()
    import faiss
    import numpy as np

    ap = argparse.ArgumentParser()
    ap.add_argument("--dir", default=os.environ.get("NDT_SEARCH_BENCH_DIR", "/tmp/ndt-search-bench"))
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--sizes", default="10000,100000")
    ap.add_argument("--single", type=int, default=200, help="single queries timed")
    args = ap.parse_args()
    faiss.omp_set_num_threads(args.threads)
    db_all = np.load(os.path.join(args.dir, "database.npy"), mmap_mode="r")
    queries = np.ascontiguousarray(np.load(os.path.join(args.dir, "queries.npy")))
    print(f"faiss {faiss.__version__}, threads {faiss.omp_get_max_threads()}, queries {queries.shape}, "
          f"load {os.getloadavg()[0]:.2f}")
    for n in (int(s) for s in args.sizes.split(",")):
        db = np.ascontiguousarray(db_all[:n])
        index = faiss.IndexFlatL2(db.shape[1])
        index.add(db)
        index.search(queries, K)  # warm-up
        walls, cpus = timed(lambda: index.search(queries, K), args.repeats)
        _, idx = index.search(queries, K)
        x64 = db.astype(np.float64)
        sample = queries[:20].astype(np.float64)
        d64 = (sample**2).sum(1)[:, None] - 2.0 * sample @ x64.T + (x64**2).sum(1)[None, :]
        ref = np.argsort(d64, axis=1, kind="stable")[:, :K]
        same = np.mean([set(ref[i]) == set(idx[i]) for i in range(20)])
        print(f"batch  n={n:>7} m={len(queries)}: best {min(walls) * 1e3:8.2f} ms, median "
              f"{statistics.median(walls) * 1e3:8.2f} ms, CPU {statistics.median(cpus) * 1e3:8.1f} ms/call; "
              f"neighbour sets equal to a float64 scan for {same * 100:.0f}% of 20 queries")
        singles = []
        for r in range(3):
            for i in range(min(args.single, len(queries))):
                q = queries[i:i + 1]
                t0 = time.perf_counter()
                index.search(q, K)
                singles.append(time.perf_counter() - t0)
        print(f"single n={n:>7}: best {min(singles) * 1e3:8.3f} ms, median {statistics.median(singles) * 1e3:8.3f} ms "
              f"({len(singles)} calls), load {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
