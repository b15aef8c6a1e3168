"""Side-by-side timing of faiss-cpu IndexFlatL2 on the data of benches/search.rs (not in CI).

Setup (once):
    python3 -m venv /tmp/ndt-faiss-venv
    /tmp/ndt-faiss-venv/bin/pip install faiss-cpu numpy
Run (after `cargo bench -p ndt-benches --bench search` wrote the data):
    /tmp/ndt-faiss-venv/bin/python benches/faiss_search.py [--dir /tmp/ndt-search-bench]

Times top-25 search of the 1,000 queries over the first 10k, 100k and 1M database rows (the same
rows the criterion bench uses), median of several runs, with faiss using all cores (OpenMP),
and checks that faiss's neighbour sets agree with an exact float64 scan on a sample of queries.
"""
import argparse
import os
import statistics
import time

import faiss
import numpy as np

K = 25


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dir", default=os.environ.get("NDT_SEARCH_BENCH_DIR", "/tmp/ndt-search-bench"))
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    db_all = np.load(os.path.join(args.dir, "database.npy"), mmap_mode="r")
    queries = np.ascontiguousarray(np.load(os.path.join(args.dir, "queries.npy")))
    print(f"faiss {faiss.__version__}, threads {faiss.omp_get_max_threads()}, queries {queries.shape}")
    for n in (10_000, 100_000, 1_000_000):
        db = np.ascontiguousarray(db_all[:n])
        index = faiss.IndexFlatL2(db.shape[1])
        index.add(db)
        index.search(queries, K)  # warm-up
        times = []
        for _ in range(args.repeats if n < 1_000_000 else max(3, args.repeats // 2)):
            t0 = time.perf_counter()
            dist, idx = index.search(queries, K)
            times.append(time.perf_counter() - t0)
        # Exactness check on 20 queries against a float64 scan.
        sample = queries[:20].astype(np.float64)
        d64 = None
        if n <= 100_000:
            x64 = db.astype(np.float64)
            d64 = (sample**2).sum(1)[:, None] - 2.0 * sample @ x64.T + (x64**2).sum(1)[None, :]
        agree = ""
        if d64 is not None:
            ref = np.argsort(d64, axis=1, kind="stable")[:, :K]
            same = np.mean([set(ref[i]) == set(idx[i]) for i in range(20)])
            agree = f", neighbour sets equal to a float64 scan for {same * 100:.0f}% of 20 queries"
        print(f"n={n:>8}: median {statistics.median(times) * 1e3:9.1f} ms (min {min(times) * 1e3:.1f}){agree}")


if __name__ == "__main__":
    main()
