#!/usr/bin/env python3
"""The NumPy/SciPy peer of the whole `accom solve` command (issue 40), for timing the two
side by side as a user runs them:

    python3 benches/peer_solve.py --target t.npy --kernel r.npy --kernel g.npy \
        --kernel b.npy [--method tikhonov|admm] [--iters 100] [--psi 0.001] --out d.npy

It does what the command does, with the peer's solvers (benches/numpy_baseline.py,
float32, circular boundary): reads the H×W×C target and one kernel per plane, solves each
plane, writes the display image as float64 H×W×C and prints the objective
(Σ((k ∗ D) − I)² + ψ·TV(D), summed over planes) on stdout. Not part of the product or
its tests. On stderr: the seconds from reading the inputs to the written output.
"""
import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import numpy_baseline as peer  # noqa: E402


def objective(display, target, k_hat, psi):
    blurred = peer.irfft2(k_hat * peer.rfft2(display), s=display.shape)
    gx, gy = peer.grad(display)
    data = np.sum((blurred.astype(np.float64) - target) ** 2)
    return float(data + psi * np.sum(np.sqrt(gx * gx + gy * gy), dtype=np.float64))


def solve(target_path, kernel_paths, out_path, method="tikhonov", iters=peer.ITERS, psi=peer.PSI):
    """The whole command's work, from reading the files to the written result; returns
    the objective summed over planes."""
    target = np.load(target_path)
    planes = [target] if target.ndim == 2 else [target[..., c] for c in range(target.shape[2])]
    if len(planes) != len(kernel_paths):
        sys.exit("one kernel per plane")
    g2 = None
    displays, total = [], 0.0
    for plane, kernel_path in zip(planes, kernel_paths):
        plane = np.ascontiguousarray(plane, dtype=np.float32)
        k_hat = peer.otf(np.load(kernel_path), plane.shape)
        if g2 is None:
            g2 = peer.gradient_symbol(plane.shape)
        if method == "tikhonov":
            display = peer.tikhonov(plane, k_hat, g2, psi)
        else:
            display = peer.admm(plane, k_hat, g2, psi, peer.RHO, iters)
        total += objective(display, plane, k_hat, psi)
        displays.append(display)
    out = displays[0] if target.ndim == 2 else np.stack(displays, axis=-1)
    np.save(out_path, out.astype(np.float64))
    return total


def main():
    cli = argparse.ArgumentParser()
    cli.add_argument("--target", required=True)
    cli.add_argument("--kernel", action="append", required=True)
    cli.add_argument("--method", choices=("tikhonov", "admm"), default="tikhonov")
    cli.add_argument("--iters", type=int, default=peer.ITERS)
    cli.add_argument("--psi", type=float, default=peer.PSI)
    cli.add_argument("--out", required=True)
    args = cli.parse_args()
    started = time.perf_counter()
    total = solve(args.target, args.kernel, args.out, args.method, args.iters, args.psi)
    print(f"{total:.12e}")
    # The work alone, from reading to written: the interpreter's start and imports are
    # left out, so the peer's figure is the best it can be.
    print(f"peer work {time.perf_counter() - started:.3f} s", file=sys.stderr)


if __name__ == "__main__":
    main()
