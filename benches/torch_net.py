#!/usr/bin/env python3
"""Side-by-side PyTorch CPU timing of the NDT-Transformer network (not part of CI).

Same architecture as `crates/ndt-net` (and the official code): T-Net (STN3d without BN),
conv1+BN+ReLU, 3 post-norm TransformerEncoderLayers, skip concat, conv2+BN+ReLU, NetVLADLoupe
with context gating, written with the official module and tensor names. Before timing it loads
`crates/ndt-testkit/data/official_small.pth.tar` and checks its eval descriptors against the
golden `official_small_reference.safetensors`, so the timed model is the right one.

Usage (creates a venv with torch from PyPI the first time; large download):
    python3 benches/torch_net.py [--venv /tmp/ndt-torch-venv] [--threads 2]
Prints one line per case: ms per cloud and GFLOP/s (flops as NetConfig::forward_flops).
"""

import argparse
import os
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DATA = os.path.join(ROOT, "crates", "ndt-testkit", "data")


def ensure_venv(venv):
    """Re-executes this script inside `venv`, creating it with torch if needed."""
    py = os.path.join(venv, "bin", "python")
    if os.path.realpath(sys.prefix) == os.path.realpath(venv):
        return
    if not os.path.exists(py):
        subprocess.check_call([sys.executable, "-m", "venv", venv])
        subprocess.check_call([py, "-m", "pip", "install", "-q", "torch", "numpy", "safetensors"])
    os.execv(py, [py] + sys.argv)


def build(cfg):
    cov_scale = float(cfg.get("cov_scale", 1000.0))  # NetConfig::cov_scale (official: 1000)
    import torch
    import torch.nn as nn
    import torch.nn.functional as F

    class STN3d(nn.Module):
        def __init__(self):
            super().__init__()
            self.conv1 = nn.Conv2d(1, 64, (1, 3))
            self.conv2 = nn.Conv2d(64, 128, (1, 1))
            self.conv3 = nn.Conv2d(128, 1024, (1, 1))
            self.fc1 = nn.Linear(1024, 512)
            self.fc2 = nn.Linear(512, 256)
            self.fc3 = nn.Linear(256, 9)
            nn.init.zeros_(self.fc3.weight)
            nn.init.zeros_(self.fc3.bias)

        def forward(self, x):  # [B, 1, N, 3]
            b = x.shape[0]
            x = F.relu(self.conv1(x))
            x = F.relu(self.conv2(x))
            x = F.relu(self.conv3(x))  # [B, 1024, N, 1]
            x = torch.amax(x, dim=2).view(b, 1024)
            x = F.relu(self.fc1(x))
            x = F.relu(self.fc2(x))
            x = self.fc3(x) + torch.eye(3, dtype=x.dtype).view(1, 9)
            return x.view(b, 3, 3)

    class Encoder(nn.Module):
        def __init__(self):
            super().__init__()
            d = cfg["d_model"]
            self.point_trans = STN3d()
            self.conv1 = nn.Conv2d(12, d, 1, bias=False)
            self.bn1 = nn.BatchNorm2d(d)
            layer = nn.TransformerEncoderLayer(d, cfg["heads"], cfg["ff"], cfg["dropout"])
            self.transformer_encoder = nn.TransformerEncoder(
                layer, cfg["layers"], enable_nested_tensor=False
            )
            self.conv2 = nn.Conv2d(2 * d, cfg["emb"], 1, bias=False)
            self.bn2 = nn.BatchNorm2d(cfg["emb"])

        def forward(self, x):  # [B, N, 12] with covariances already scaled
            means, cov = x[..., :3], x[..., 3:]
            t = self.point_trans(means.unsqueeze(1))
            means = torch.bmm(means, t)
            x = torch.cat([means, cov], -1).transpose(1, 2).unsqueeze(-1)  # [B, 12, N, 1]
            f = F.relu(self.bn1(self.conv1(x))).squeeze(-1)  # [B, d, N]
            h = self.transformer_encoder(f.permute(2, 0, 1))  # [N, B, d]
            x = torch.cat([f, h.permute(1, 2, 0)], 1).unsqueeze(-1)
            return F.relu(self.bn2(self.conv2(x))), t  # [B, emb, N, 1]

    class Gating(nn.Module):
        def __init__(self, dim):
            super().__init__()
            self.gating_weights = nn.Parameter(torch.randn(dim, dim) / dim**0.5)
            self.bn1 = nn.BatchNorm1d(dim)

        def forward(self, x):
            return x * torch.sigmoid(self.bn1(x @ self.gating_weights))

    class NetVLAD(nn.Module):
        def __init__(self):
            super().__init__()
            f, k, o = cfg["emb"], cfg["clusters"], cfg["out"]
            self.f, self.k = f, k
            self.cluster_weights = nn.Parameter(torch.randn(f, k) / f**0.5)
            self.cluster_weights2 = nn.Parameter(torch.randn(1, f, k) / f**0.5)
            self.hidden1_weights = nn.Parameter(torch.randn(k * f, o) / f**0.5)
            self.bn1 = nn.BatchNorm1d(k)
            self.bn2 = nn.BatchNorm1d(o)
            self.context_gating = Gating(o)

        def forward(self, x):  # [B, emb, N, 1]
            b, n = x.shape[0], x.shape[2]
            x = x.squeeze(-1).transpose(1, 2)  # [B, N, emb]
            a = self.bn1((x @ self.cluster_weights).reshape(-1, self.k))
            a = F.softmax(a, -1).view(b, n, self.k)
            vlad = torch.bmm(x.transpose(1, 2), a) - a.sum(1, keepdim=True) * self.cluster_weights2
            vlad = F.normalize(vlad, dim=1).reshape(b, -1)
            vlad = F.normalize(vlad, dim=1) @ self.hidden1_weights
            return self.context_gating(self.bn2(vlad))

    class Net(nn.Module):
        def __init__(self):
            super().__init__()
            self.Transformer = Encoder()
            self.net_vlad = NetVLAD()

        def forward(self, cells):  # raw [B, N, 12]
            x = torch.cat([cells[..., :3], cells[..., 3:] * cov_scale], -1)
            feats, t = self.Transformer(x)
            return self.net_vlad(feats), feats, t

    return Net()


def flops(cfg):
    n, d, ff, emb = cfg["n"], cfg["d_model"], cfg["ff"], cfg["emb"]
    k, o = cfg["clusters"], cfg["out"]
    tnet = n * (3 * 64 + 64 * 128 + 128 * 1024) + 1024 * 512 + 512 * 256 + 256 * 9
    layer = n * (4 * d * d + 2 * d * ff) + 2 * n * n * d
    total = tnet + n * 12 * d + cfg["layers"] * layer + n * 2 * d * emb
    total += 2 * n * emb * k + emb * k * o + o * o
    return 2.0 * total


PAPER = dict(n=2000, d_model=256, heads=4, ff=1024, layers=3, emb=1024, clusters=64, out=256,
             dropout=0.1)
SMALL = dict(n=1000, d_model=64, heads=2, ff=256, layers=2, emb=256, clusters=16, out=256,
             dropout=0.1)
OFFICIAL_SMALL = dict(n=64, d_model=256, heads=4, ff=1024, layers=2, emb=128, clusters=8, out=32,
                      dropout=0.1)


def check_golden():
    import torch
    from safetensors.torch import load_file

    net = build(OFFICIAL_SMALL)
    sd = torch.load(os.path.join(DATA, "official_small.pth.tar"), map_location="cpu",
                    weights_only=False)["state_dict"]
    sd = {k.removeprefix("module."): v for k, v in sd.items()}
    net.load_state_dict(sd)
    net.eval()
    ref = load_file(os.path.join(DATA, "official_small_reference.safetensors"))
    with torch.no_grad():
        desc, _, _ = net(ref["input_raw"])
    err = (desc - ref["descriptor_eval"]).abs().max() / ref["descriptor_eval"].abs().max()
    print(f"golden check: eval descriptor relative error {err:.2e}")
    if err > 1e-4:
        sys.exit("the torch model does not reproduce the official descriptors")


def time_case(name, cfg, batch, train, reps):
    import torch

    torch.manual_seed(0)
    net = build(cfg)
    x = torch.rand(batch, cfg["n"], 12) * 2 - 1
    x[..., 3:] *= 1e-3

    def step():
        if train:
            desc, _, _ = net(x)
            (desc**2).sum().backward()
        else:
            with torch.inference_mode():
                net(x)

    net.train(train)
    step()  # warm-up
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        step()
        ts.append(time.perf_counter() - t0)
    t = sorted(ts)[len(ts) // 2]
    best = min(ts)
    f = flops(cfg) * batch * (3 if train else 1)
    print(f"{name:<28} batch {batch:>3}: {1e3 * t:9.1f} ms/iter {1e3 * t / batch:8.1f} ms/cloud"
          f" {f / t / 1e9:7.1f} GFLOP/s (median of {reps}); best {1e3 * best / batch:.1f}"
          f" ms/cloud {f / best / 1e9:.1f} GFLOP/s")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--venv", default="/tmp/ndt-torch-venv")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--reps", type=int, default=5)
    args = ap.parse_args()
    ensure_venv(args.venv)
    import torch

    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    check_golden()
    a, w = torch.randn(2000, 256), torch.randn(1024, 256)
    t0 = time.perf_counter()
    for _ in range(20):
        a @ w.t()
    t = (time.perf_counter() - t0) / 20
    print(f"matmul 2000x256x1024: {2 * 2000 * 256 * 1024 / t / 1e9:.1f} GFLOP/s")
    time_case("paper eval forward", PAPER, 1, False, args.reps)
    time_case("paper eval forward", PAPER, 8, False, max(2, args.reps // 2))
    time_case("small eval forward", SMALL, 44, False, args.reps)
    time_case("small forward+backward", SMALL, 44, True, args.reps)


if __name__ == "__main__":
    main()
