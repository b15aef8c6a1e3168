#!/usr/bin/env python3
"""Checks an `ndt export --format pth` checkpoint with PyTorch: `torch.load(weights_only=True)`
reads it, the official-architecture model of `torch_net.py` accepts its state dict with
`load_state_dict(strict=True)`, the keys come in the official `state_dict()` order
(`official_full_state_dict_shapes.txt`), and
(with `--safetensors`) every tensor equals the source weight file's bit for bit.

    /tmp/ndt-torch-venv/bin/python benches/pth_export_check.py X.pth.tar \
        --preset small [--safetensors data/models/small.safetensors]

Presets: paper, small, official_small (the sizes of `torch_net.py`). Not part of `cargo test`
(that must not need torch); the Rust tests check keys, shapes and the read-back.
"""
import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import torch_net  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("checkpoint")
    ap.add_argument("--preset", default="small", choices=["paper", "small", "official_small"])
    ap.add_argument("--safetensors")
    args = ap.parse_args()

    import torch

    ckpt = torch.load(args.checkpoint, map_location="cpu", weights_only=True)
    assert set(ckpt) >= {"state_dict"}, f"keys {sorted(ckpt)}"
    sd = ckpt["state_dict"]
    cfg = {"paper": torch_net.PAPER, "small": torch_net.SMALL,
           "official_small": torch_net.OFFICIAL_SMALL}[args.preset]
    net = torch_net.build(dict(cfg))
    net.load_state_dict(sd, strict=True)
    print(f"{args.checkpoint}: torch.load(weights_only=True) + load_state_dict(strict=True) ok, "
          f"{len(sd)} tensors")
    # The order of the official model's state_dict() (its golden key list; `torch_net.py`
    # registers its modules in another order, which load_state_dict does not mind).
    golden = os.path.join(torch_net.DATA, "official_full_state_dict_shapes.txt")
    official = [line.split("\t")[0] for line in open(golden) if line.strip()]
    ours = list(sd.keys())
    if args.preset == "paper":
        assert ours == official, "key order differs from the official state_dict()"
    else:
        present = [k for k in official if k in sd]
        assert [k for k in ours if k in set(official)] == present, "order differs"
    print("keys in the official state_dict() order")
    if args.safetensors:
        from safetensors.torch import load_file

        src = load_file(args.safetensors)
        for k, v in sd.items():
            if k in src:
                assert v.dtype == src[k].dtype and torch.equal(v, src[k]), k
            else:
                assert k.endswith("num_batches_tracked"), f"{k} missing from {args.safetensors}"
        print(f"every tensor equals {args.safetensors} bit for bit")


if __name__ == "__main__":
    main()
