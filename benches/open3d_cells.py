#!/usr/bin/env python3
"""Open3D reference for `ndt cells`: voxel downsample + radius covariances on the same submaps.

What it does per submap (PointNetVLAD-style `.bin`, float64 x, y, z), whole process timed from
the interpreter's start (imports included) to the last output written:

  1. read the points (numpy.fromfile);
  2. `voxel_down_sample(voxel_m)` (voxel centroids, as the sampler's step 1 at a fixed size;
     0.65 m gives about the sampler's 3000 seeds on the bench submaps);
  3. radius covariances (`KDTreeSearchParamRadius(radius_m)`, 0.8 m as the paper):
     `--mode seeds` (default) `estimate_covariances` of the downsampled cloud, i.e. each
     seed's covariance from the other SEEDS within the radius (Open3D's built-in, parallel over
     points with OpenMP; less work than the sampler, which uses the ORIGINAL points); or
     `--mode original`, each seed's covariance from the ORIGINAL points within the radius (what
     the sampler computes), with one KD-tree query per seed from Python;
  4. write `<stem>_o3d.bin` (N x 12 float64: the seed, then its 3 x 3 covariance row-major),
     unless `--no-write`, without fsync.

It does not do the sampler's voxel-size search (to k c seeds within a tolerance) nor its KL
pruning to exactly k cells, so it does less than `ndt cells`.

Setup (a venv of its own; Open3D's wheel also needs the system's libusb-1.0):

  python3 -m venv /tmp/ndt-o3d-venv && /tmp/ndt-o3d-venv/bin/pip install open3d numpy
  apt-get install -y libusb-1.0-0   # if `import open3d` fails on libusb-1.0.so.0

Usage:

  /tmp/ndt-o3d-venv/bin/python benches/open3d_cells.py SUBMAP_DIR -o OUT_DIR \
      [--voxel-m 0.65] [--radius-m 0.8] [--mode seeds|original] [--no-write] [--threads N]

One summary line on stdout: submaps, seeds per submap, whole-process wall time, ms per submap.
"""

import argparse
import os
import sys
import time

T_START = time.perf_counter()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("inputs", help="directory of float64 x,y,z .bin submaps")
    parser.add_argument("-o", "--output", required=True, help="output directory")
    parser.add_argument("--voxel-m", type=float, default=0.65)
    parser.add_argument("--radius-m", type=float, default=0.8)
    parser.add_argument("--mode", choices=["seeds", "original"], default="seeds")
    parser.add_argument("--no-write", action="store_true")
    parser.add_argument("--threads", type=int, default=None, help="OpenMP threads")
    args = parser.parse_args()
    if args.threads is not None:
        os.environ["OMP_NUM_THREADS"] = str(args.threads)

    import numpy as np
    import open3d as o3d

    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    files = sorted(
        f
        for f in os.listdir(args.inputs)
        if f.endswith(".bin") and not f.endswith("_ndt.bin") and not f.startswith(".")
    )
    if not files:
        print(f"error: {args.inputs}: no .bin submaps", file=sys.stderr)
        return 1
    os.makedirs(args.output, exist_ok=True)
    param = o3d.geometry.KDTreeSearchParamRadius(args.radius_m)
    seeds_total = 0
    for name in files:
        xyz = np.fromfile(os.path.join(args.inputs, name), dtype="<f8").reshape(-1, 3)
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz))
        down = pcd.voxel_down_sample(args.voxel_m)
        seeds = np.asarray(down.points)
        if args.mode == "seeds":
            down.estimate_covariances(param)
            covs = np.asarray(down.covariances).reshape(-1, 9)
        else:
            tree = o3d.geometry.KDTreeFlann(pcd)
            covs = np.zeros((len(seeds), 9))
            for i, q in enumerate(seeds):
                k, idx, _ = tree.search_radius_vector_3d(q, args.radius_m)
                if k >= 2:
                    covs[i] = np.cov(xyz[np.asarray(idx)].T).reshape(9)
        seeds_total += len(seeds)
        if not args.no_write:
            rows = np.hstack([seeds, covs]).astype("<f8")
            stem = os.path.splitext(name)[0]
            rows.tofile(os.path.join(args.output, f"{stem}_o3d.bin"))
    wall = time.perf_counter() - T_START
    n = len(files)
    print(
        f"open3d {o3d.__version__} ({args.mode}): {n} submaps, {seeds_total / n:.0f} seeds each, "
        f"whole process {wall:.3f} s, {1e3 * wall / n:.2f} ms per submap"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
