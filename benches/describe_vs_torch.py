#!/usr/bin/env python3
"""`ndt describe` as a whole process against PyTorch's in-process forward (not part of CI).

Builds the paper-size network in PyTorch (`benches/torch_net.py`, official names) with random
weights, saves it as an official-style checkpoint (`{"state_dict": {"module.<name>": ...}}`),
writes 16 clouds of 2000 cells in the official `_ndt.bin` layout (12 float64 per cell), then in
the same minutes:
- PyTorch: the eval forward of the 16 clouds in batches of 8 (`--threads`, default 2), per cloud,
  best and median of `--reps` (loading and imports not counted);
- `ndt describe --weights paper.pth.tar --net-config paper DIR -o out.npy`: the whole process
  (wall time from start to exit: reading the checkpoint, packing, reading cells, forwards),
  divided by 16; and the descriptors of both, compared.

    python3 benches/describe_vs_torch.py [--ndt target/release/ndt] [--venv /tmp/ndt-torch-venv]
"""
import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import torch_net  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--venv", default="/tmp/ndt-torch-venv")
    ap.add_argument("--ndt", default=os.path.join(ROOT, "target", "release", "ndt"))
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--clouds", type=int, default=16)
    args = ap.parse_args()
    torch_net.ensure_venv(args.venv)
    import numpy as np
    import torch

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    net = torch_net.build(torch_net.PAPER).eval()
    work = tempfile.mkdtemp(prefix="ndt-describe-vs-torch-")
    ckpt = os.path.join(work, "paper.pth.tar")
    torch.save({"state_dict": {"module." + k: v for k, v in net.state_dict().items()}}, ckpt)
    cells_dir = os.path.join(work, "cells")
    os.makedirs(cells_dir)
    rng = np.random.default_rng(1)
    n = torch_net.PAPER["n"]
    clouds = []
    for i in range(args.clouds):
        means = rng.uniform(-1, 1, (n, 3))
        a = rng.uniform(-0.05, 0.05, (n, 3, 3))
        cov = (a @ a.transpose(0, 2, 1)).reshape(n, 9) + 1e-4 * np.eye(3).reshape(1, 9)
        cells = np.concatenate([means, cov], 1)
        cells.astype("<f8").tofile(os.path.join(cells_dir, f"cloud_{i:03d}_ndt.bin"))
        clouds.append(cells.astype(np.float32))
    x = torch.from_numpy(np.stack(clouds))
    times = []
    with torch.no_grad():
        net(x[:8])  # warm-up
        for _ in range(args.reps):
            t0 = time.perf_counter()
            outs = [net(x[s : s + 8])[0] for s in range(0, args.clouds, 8)]
            times.append((time.perf_counter() - t0) / args.clouds)
    torch_desc = torch.cat(outs).numpy()
    out = os.path.join(work, "out.npy")
    walls = []
    for _ in range(max(2, args.reps // 2)):
        t0 = time.perf_counter()
        subprocess.run(
            [args.ndt, "describe", "--weights", ckpt, "--net-config", "paper", cells_dir, "-o", out],
            check=True,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        walls.append((time.perf_counter() - t0) / args.clouds)
    ours = np.load(out)
    err = np.abs(ours - torch_desc).max() / np.abs(torch_desc).max()
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    print(
        f"pytorch forward, batch 8: {1e3 * min(times):.1f} ms/cloud best, "
        f"{1e3 * statistics.median(times):.1f} median"
    )
    print(
        f"ndt describe whole process, {args.clouds} clouds: {1e3 * min(walls):.1f} ms/cloud best, "
        f"{1e3 * statistics.median(walls):.1f} median; ratio (median) "
        f"{statistics.median(walls) / statistics.median(times):.2f}"
    )
    print(f"descriptors: relative difference {err:.2e}")


if __name__ == "__main__":
    main()
