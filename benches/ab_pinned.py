#!/usr/bin/env python3
"""Pinned A/B timing of two builds on a noisy shared machine (not part of CI).

Why: on the 2-vCPU development VMs the same binary's time moves by 20-50 % from minute to
minute (the host's load; no steal time shows), so two builds timed one after the other cannot
be told apart at the 2-5 % level. Run at the same time, one per core, both see the same host
minute: this script starts A on CPU `--cpus[0]` and B on `--cpus[1]` together, each with one
rayon thread, waits for both, then swaps the cores for the next run. The ratio B/A of each pair
is what to read; A against a copy of itself spread 0.988-1.014 on the AMD EPYC (AVX2) VM while
sequential runs of one binary spread 200-320 ms. It measures one-thread speed (kernel and
cache effects), not how a change scales to two threads: alternate those runs instead.

Usage (from the repository root, after building both binaries):
    python3 benches/ab_pinned.py --pairs 4 \\
        --a /tmp/forward_timing_before --b target/release/examples/forward_timing \\
        --regex 'best ([0-9.]+) ms' -- paper 1 5
Each side runs `BINARY ARGS...`; the first match of `--regex` (group 1) in its output is the
number compared (default: the `best ... ms` of forward_timing / attention_timing). Standard
library only.
"""
import argparse
import os
import re
import statistics
import subprocess
import sys


def run_pair(a_cmd, b_cmd, cpu_a, cpu_b, regex):
    """Runs both commands at once, pinned; returns (value_a, value_b)."""
    env = dict(os.environ, RAYON_NUM_THREADS="1")

    def start(cmd, cpu):
        return subprocess.Popen(
            cmd,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            env=env,
            text=True,
            preexec_fn=lambda: os.sched_setaffinity(0, {cpu}),
        )

    pa, pb = start(a_cmd, cpu_a), start(b_cmd, cpu_b)
    out_a, _ = pa.communicate()
    out_b, _ = pb.communicate()
    values = []
    for name, proc, out in (("A", pa, out_a), ("B", pb, out_b)):
        if proc.returncode != 0:
            sys.exit(f"{name} failed (exit {proc.returncode}):\n{out[-2000:]}")
        m = re.search(regex, out)
        if not m:
            sys.exit(f"{name}: no match for {regex!r} in its output:\n{out[-2000:]}")
        values.append(float(m.group(1)))
    return values[0], values[1]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--a", required=True, help="binary A (the baseline)")
    ap.add_argument("--b", required=True, help="binary B (the change)")
    ap.add_argument("--pairs", type=int, default=4, help="pairs of runs (each pair is run twice, cores swapped)")
    ap.add_argument("--cpus", default="0,1", help="the two CPUs to pin to")
    ap.add_argument("--regex", default=r"best ([0-9.]+) ms", help="number to compare (group 1)")
    ap.add_argument("args", nargs="*", help="arguments of both binaries (after --)")
    args = ap.parse_args()
    cpus = [int(c) for c in args.cpus.split(",")]
    if len(cpus) != 2 or cpus[0] == cpus[1]:
        sys.exit("--cpus takes two different CPUs, e.g. 0,1")
    available = os.sched_getaffinity(0)
    if not set(cpus) <= available:
        sys.exit(f"--cpus {args.cpus}: this process may run on {sorted(available)} only")
    a_cmd, b_cmd = [args.a] + args.args, [args.b] + args.args
    ratios = []
    for i in range(args.pairs):
        for swap in (False, True):
            ca, cb = (cpus[1], cpus[0]) if swap else (cpus[0], cpus[1])
            va, vb = run_pair(a_cmd, b_cmd, ca, cb, args.regex)
            ratios.append(vb / va)
            print(f"pair {i + 1}{'b' if swap else 'a'}: A {va:.2f} (cpu {ca})  B {vb:.2f} (cpu {cb})  B/A {vb / va:.3f}")
    print(f"B/A over {len(ratios)} runs: median {statistics.median(ratios):.3f}, "
          f"mean {statistics.fmean(ratios):.3f}, range {min(ratios):.3f}-{max(ratios):.3f}")


if __name__ == "__main__":
    main()
