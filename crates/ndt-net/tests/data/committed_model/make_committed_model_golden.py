#!/usr/bin/env python3
"""Pins the descriptors of a committed model with PyTorch (`tests/committed_model.rs`):
`data/models/small.safetensors` on the cells beside this script
(`committed_model_descriptors_are_pinned_on_every_isa`), or with the argument `small_metric`,
`data/models/small_metric.safetensors` on the metric cells in `../metric_model/`
(`metric_model_descriptors_are_pinned_on_every_isa`).

The model is the one of `benches/torch_net.py` (official module and tensor names; that script
checks it against the official golden). Our file has no BatchNorm `num_batches_tracked`
counters, which eval mode never reads, so it loads with `strict=False` and this script checks
that nothing else is missing or unexpected.

The three cell files beside this script are real sampler output (the first submap of each run
of the tiny synthetic city, cells as the demo makes them for this model), made with the `ndt`
binary:

    ndt synth --preset tiny --seed 0 --outputs benchmark --out /tmp/synth
    cd /tmp/synth/benchmark_datasets/oxford
    ndt cells --preset pointnetvlad --cells 1000 --radius-m 0.1 --format official -o /tmp/cells \
        2014-12-09-11-48-56/pointcloud_20m/1418125736438247.bin \
        2015-03-07-14-56-46/pointcloud_20m/1425740206322572.bin \
        2015-06-09-17-04-07/pointcloud_20m/1433869447495034.bin
    # renamed to cells_a_ndt.bin, cells_b_ndt.bin, cells_c_ndt.bin (in that order)

The metric model's cells are the same three submaps from the dense output, in metres, with the
paper sampler (0.8 m cells) and 1000 cells:

    ndt synth --preset tiny --seed 0 --outputs dense --out /tmp/synth_dense
    cd /tmp/synth_dense/dense/oxford
    ndt cells --cells 1000 --format official -o /tmp/mcells (the same three files)

Then, from the repository root:

    /tmp/ndt-torch-venv/bin/python crates/ndt-net/tests/data/committed_model/make_committed_model_golden.py
    /tmp/ndt-torch-venv/bin/python crates/ndt-net/tests/data/committed_model/make_committed_model_golden.py small_metric

Writes `committed_model_descriptors.safetensors` in the cells' directory: `input_raw` [3, 1000, 12]
(the cell files as float32) and `descriptor_eval` [3, 256] (eval mode, not L2-normalised).
"""
import json
import os
import struct
import sys

import numpy as np
import torch
from safetensors.torch import load_file, save_file

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.join(HERE, "..", "..", "..", "..", "..")
sys.path.insert(0, os.path.join(ROOT, "benches"))
import torch_net  # noqa: E402

WHICH = sys.argv[1] if len(sys.argv) > 1 else "small"
assert WHICH in ("small", "small_metric"), WHICH
MODEL = os.path.join(ROOT, "data", "models", f"{WHICH}.safetensors")
CELL_DIR = HERE if WHICH == "small" else os.path.join(HERE, "..", "metric_model")
CELLS = ["cells_a_ndt.bin", "cells_b_ndt.bin", "cells_c_ndt.bin"]


def model_config():
    """The NetConfig JSON in the file's metadata, mapped onto torch_net's keys."""
    with open(MODEL, "rb") as f:
        n = struct.unpack("<Q", f.read(8))[0]
        header = json.loads(f.read(n))
    c = json.loads(header["__metadata__"]["ndt_net_config"])
    assert c["input"] == "full" and c["tnet"] and not c["covariance_transform"], c
    return dict(n=c["n_cells"], d_model=c["d_model"], heads=c["heads"], ff=c["feed_forward"],
                layers=c["layers"], emb=c["emb_dims"], clusters=c["clusters"],
                out=c["output_dim"], dropout=c["dropout"], cov_scale=c["cov_scale"])


def main():
    cfg = model_config()
    net = torch_net.build(cfg)
    missing, unexpected = net.load_state_dict(load_file(MODEL), strict=False)
    assert not unexpected, unexpected
    assert all(k.endswith("num_batches_tracked") for k in missing), missing
    net.eval()
    clouds = []
    for name in CELLS:
        cells = np.fromfile(os.path.join(CELL_DIR, name), dtype="<f8").reshape(-1, 12)
        assert cells.shape == (cfg["n"], 12), (name, cells.shape)
        clouds.append(torch.from_numpy(cells.astype(np.float32)))
    x = torch.stack(clouds).contiguous()
    with torch.no_grad():
        desc, _, _ = net(x)
    save_file(
        {"input_raw": x, "descriptor_eval": desc.contiguous()},
        os.path.join(CELL_DIR, "committed_model_descriptors.safetensors"),
    )
    print(f"{WHICH}: torch {torch.__version__}: missing keys {missing}; cov_scale {cfg['cov_scale']}; "
          f"descriptor norms {desc.norm(dim=1).tolist()}")


if __name__ == "__main__":
    main()
