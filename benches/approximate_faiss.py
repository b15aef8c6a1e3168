"""faiss beside our approximate index on the same rows and queries (issue #17's table; not in CI).

Setup (once; the script re-runs itself in that venv when started with another python):
    python3 -m venv /tmp/ndt-faiss-venv
    /tmp/ndt-faiss-venv/bin/pip install faiss-cpu numpy
Run after `cargo xtask bench-approximate --db BIG.npy --queries Q.npy --skip-queries S --out DIR`
(which writes DIR/exact.npz, the exact top k of the same queries):
    python3 benches/approximate_faiss.py --db BIG.npy --queries Q.npy --skip-queries S \
        --truth DIR/exact.npz [--threads 2] [--nprobe 8,16,32,64] [--hnsw-ef 32,64,128]

Indexes (faiss-cpu, `--threads` OpenMP threads):
- IndexIVFFlat with our list count (2 sqrt(rows)), trained on 64 rows per list;
- IndexHNSWFlat M=32, efConstruction 40 (skipped above `--hnsw-max-rows`: its build on two
  cores takes hours at 10^7);
- IndexIVFPQ with the same lists and `--ivfpq-m` sub-quantisers of 8 bits (M bytes per row, the
  memory-light index faiss offers at 10^7; `--ivfpq-m ""` skips it). Its distances are PQ
  estimates; the recall below is scored on the rows it returns, at their exact distances.
`--no-ivfflat` skips IndexIVFFlat (e.g. a run for IVFPQ only).
Per setting: recall@1 (the first neighbour at the exact first distance), recall@k (returned rows
within the exact k-th distance), single-query p50 / p90 over `--single` queries, batch ms per
query, build seconds, and the index's memory (faiss's own serialised size). Prints markdown rows.
"""
import argparse
import sys
import time

from faiss_venv import ensure_faiss  # noqa: E402 (benches/ is on sys.path)


def main():
    ensure_faiss()
    import faiss
    import numpy as np

    ap = argparse.ArgumentParser()
    ap.add_argument("--db", required=True)
    ap.add_argument("--queries", required=True)
    ap.add_argument("--skip-queries", type=int, default=0)
    ap.add_argument("--max-queries", type=int, default=1000)
    ap.add_argument("--truth", required=True)
    ap.add_argument("--top-k", type=int, default=25)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--nprobe", default="8,16,32,64")
    ap.add_argument("--hnsw-ef", default="32,64,128")
    ap.add_argument("--hnsw-max-rows", type=int, default=1_000_000)
    ap.add_argument("--single", type=int, default=200)
    ap.add_argument("--ivfpq-m", default="32,64")
    ap.add_argument("--no-ivfflat", action="store_true")
    args = ap.parse_args()
    faiss.omp_set_num_threads(args.threads)
    k = args.top_k

    db = np.load(args.db, mmap_mode="r")
    n, dim = db.shape
    q = np.ascontiguousarray(np.load(args.queries)[args.skip_queries:args.skip_queries + args.max_queries], dtype=np.float32)
    truth = np.load(args.truth)
    t_dist = truth["distances"] ** 2  # squared
    assert t_dist.shape[0] == q.shape[0], (t_dist.shape, q.shape)

    def score(dist_sq):
        r1 = float(np.mean(dist_sq[:, 0] <= t_dist[:, 0] * (1 + 1e-5) + 1e-6))
        kth = t_dist[:, -1:] * (1 + 1e-5) + 1e-6
        rk = float(np.mean(dist_sq <= kth))
        return r1, rk

    def exact_sq(idx):
        # faiss's own distances are f32 with rounding; recompute in f64 from the rows.
        rows = np.asarray(db[np.clip(idx, 0, n - 1).ravel()], dtype=np.float64).reshape(idx.shape + (dim,))
        d = ((rows - q[:, None, :].astype(np.float64)) ** 2).sum(-1)
        d[idx < 0] = np.inf
        return d

    def timed(index, setter, settings, name, build_s, mem_mb):
        for s in settings:
            setter(s)
            t = time.perf_counter()
            _, idx = index.search(q, k)
            batch = (time.perf_counter() - t) * 1e3 / q.shape[0]
            r1, rk = score(exact_sq(idx))
            lat = []
            for i in range(min(args.single, q.shape[0])):
                t = time.perf_counter()
                index.search(q[i:i + 1], k)
                lat.append((time.perf_counter() - t) * 1e3)
            lat.sort()
            p50, p90 = lat[len(lat) // 2], lat[int(0.9 * (len(lat) - 1))]
            print(f"| faiss {name} | {s} | {r1:.4f} | {rk:.4f} | {p50:.2f} / {p90:.2f} | {batch:.3f} | {mem_mb:.0f} | {build_s:.1f} |", flush=True)

    print(f"faiss {faiss.__version__}, {n} rows x {dim}, {q.shape[0]} queries, {args.threads} threads", file=sys.stderr)
    print(f"| method | setting | recall@1 | recall@{k} | single p50 / p90 ms | batch ms/query | index MB | build s |")
    print("|---|---|---|---|---|---|---|---|")
    lists = max(1, min(n, round(2 * n ** 0.5)))
    rng = np.random.default_rng(0)
    train = np.ascontiguousarray(db[np.sort(rng.choice(n, size=min(n, 64 * lists), replace=False))], dtype=np.float32)
    nprobes = [int(x) for x in args.nprobe.split(",")]
    if not args.no_ivfflat:
        t = time.perf_counter()
        quant = faiss.IndexFlatL2(dim)
        ivf = faiss.IndexIVFFlat(quant, dim, lists)
        ivf.train(train)
        for a in range(0, n, 1 << 18):
            ivf.add(np.ascontiguousarray(db[a:a + (1 << 18)], dtype=np.float32))
        build = time.perf_counter() - t
        mem = faiss.serialize_index(ivf).nbytes / 1e6 if n <= 2_000_000 else n * dim * 4 / 1e6
        timed(ivf, lambda s: setattr(ivf, "nprobe", s), nprobes, f"IVFFlat {lists}", build, mem)
        del ivf, quant
    for m in [int(x) for x in args.ivfpq_m.split(",") if x.strip()]:
        t = time.perf_counter()
        quant = faiss.IndexFlatL2(dim)
        pq = faiss.IndexIVFPQ(quant, dim, lists, m, 8)
        pq.train(train)
        for a in range(0, n, 1 << 18):
            pq.add(np.ascontiguousarray(db[a:a + (1 << 18)], dtype=np.float32))
        build = time.perf_counter() - t
        # Codes and ids, the coarse centroids and the PQ codebooks.
        mem = (n * (m + 8) + lists * dim * 4 + m * 256 * (dim // m) * 4) / 1e6
        timed(pq, lambda s: setattr(pq, "nprobe", s), nprobes, f"IVFPQ {lists} M{m}", build, mem)
        del pq, quant
    if n <= args.hnsw_max_rows:
        t = time.perf_counter()
        h = faiss.IndexHNSWFlat(dim, 32)
        h.hnsw.efConstruction = 40
        for a in range(0, n, 1 << 18):
            h.add(np.ascontiguousarray(db[a:a + (1 << 18)], dtype=np.float32))
        build = time.perf_counter() - t
        mem = n * (dim * 4 + 32 * 2 * 4) / 1e6
        timed(h, lambda s: setattr(h.hnsw, "efSearch", s), [int(x) for x in args.hnsw_ef.split(",")], "HNSWFlat M32", build, mem)


if __name__ == "__main__":
    main()
