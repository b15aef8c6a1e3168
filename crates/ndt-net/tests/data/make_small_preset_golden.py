#!/usr/bin/env python3
"""Makes the PyTorch golden of the `small` preset (16 clusters, head width 32): the case where
every stage of the packed CPU eval path runs without padding (`tests/golden.rs`,
`small_preset_matches_pytorch_on_every_isa`).

Uses the PyTorch model of `benches/torch_net.py` (official module and tensor names; that script
checks it against the official golden before timing), random weights with every BatchNorm
statistic, bias and the T-Net's fc3 perturbed (so no stage is an identity), in eval mode.

    /tmp/ndt-torch-venv/bin/python crates/ndt-net/tests/data/make_small_preset_golden.py

Writes beside this script:
- `small_preset_weights.safetensors`: the state dict (official names, num_batches_tracked);
- `small_preset_reference.safetensors`: `input_raw` [3, 1000, 12], `tnet_transform`
  [3, 3, 3], `features` [3, 256, 1000], `descriptor_eval` [3, 256].
"""
import os
import sys

import torch
from safetensors.torch import save_file

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "..", "..", "..", "benches"))
import torch_net  # noqa: E402

SMALL = dict(torch_net.SMALL)


def main():
    torch.manual_seed(20261217)
    net = torch_net.build(SMALL)
    with torch.no_grad():
        for name, t in net.state_dict().items():
            if name.endswith("running_var"):
                t.copy_(torch.rand_like(t) + 0.5)
            elif name.endswith("running_mean"):
                t.copy_((torch.rand_like(t) - 0.5) * 0.4)
            elif name.endswith("num_batches_tracked"):
                t.fill_(7)
            elif t.dim() == 1 or "fc3" in name:
                t.add_((torch.rand_like(t) - 0.5) * 0.2)
    net.eval()
    g = torch.Generator().manual_seed(5)
    n = SMALL["n"]
    means = torch.rand(3, n, 3, generator=g) * 2 - 1
    a = (torch.rand(3, n, 3, 3, generator=g) - 0.5) * 0.05
    cov = (a @ a.transpose(-1, -2)).reshape(3, n, 9) + 1e-4 * torch.eye(3).reshape(1, 1, 9)
    x = torch.cat([means, cov], -1).contiguous()
    with torch.no_grad():
        desc, feats, t = net(x)
    sd = {k: v.contiguous() for k, v in net.state_dict().items()}
    save_file(sd, os.path.join(HERE, "small_preset_weights.safetensors"))
    save_file(
        {
            "input_raw": x,
            "tnet_transform": t.contiguous(),
            "features": feats.squeeze(-1).contiguous(),
            "descriptor_eval": desc.contiguous(),
        },
        os.path.join(HERE, "small_preset_reference.safetensors"),
    )
    print(f"torch {torch.__version__}: descriptor norm {desc.norm(dim=1).tolist()}")


if __name__ == "__main__":
    main()
