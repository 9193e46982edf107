#!/usr/bin/env python3
"""accom against the NumPy/SciPy peer (benches/numpy_baseline.py) in one run, on one
problem, with the ratios issue 19 asks for.

    cargo build --release && python3 benches/side_by_side.py [--skip-criterion]

1. Writes the peer's problem (1920x1080 RGB noise target, disk kernels of radius 1.5,
   0.6 and 2.5 px, psi = 0.001, circular boundary) as .npy files.
2. Runs `cargo bench --bench render` (the bare solvers, criterion) unless skipped.
3. Runs `accom solve` on the problem: Tikhonov; ADMM at its defaults (stops on its
   certified gap); ADMM to a tight gap (1e-6), the optimum every other figure is measured
   against.
4. Runs `accom solve` at 10, 20, ... iterations until its result is within 1 % of the way
   from showing the target to the optimum: accom's time to 1 % (its solver's seconds).
5. Runs the peer: Tikhonov (given the kernels' spectra; accom's solver keeps each
   kernel's spectrum too, so neither pays it per call), ADMM 100 iterations, and ADMM until it
   is within 1 % of the way (its objective evaluated every 10 iterations, outside the
   timing), at rho = 1 (its own choice) and rho = 0.01 (accom's starting rho); the faster
   counts.
Objectives are all evaluated here, by one formula, so accom's and the peer's are
comparable. Prints a Markdown table. Needs numpy and scipy; not part of the product or
its tests.
"""
import argparse
import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import numpy_baseline as peer  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
ACCOM = ROOT / "target" / "release" / "accom"
RADII = (1.5, 0.6, 2.5)
WAY_GOAL = 0.01
CAP_ITERATIONS = 400


def problem():
    rng = np.random.default_rng(1)
    targets = [
        np.clip(0.5 + 0.2 * rng.standard_normal((peer.H, peer.W)), 0, 1).astype(np.float32)
        for _ in range(3)
    ]
    return targets, [peer.disk(r) for r in RADII]


def objective(display, target, k_hat):
    """Sum((k*D - I)^2) + psi * TV_iso(D), circular, D clipped to the box, in float64."""
    d = np.clip(display.astype(np.float64), 0, 1)
    blurred = np.fft.irfft2(k_hat.astype(np.complex128) * np.fft.rfft2(d), s=d.shape)
    gx, gy = peer.grad(d)
    return float(np.sum((blurred - target) ** 2) + peer.PSI * np.sum(np.sqrt(gx * gx + gy * gy)))


def run_accom(args, what):
    started = time.perf_counter()
    done = subprocess.run([str(ACCOM), "solve", *args], capture_output=True, text=True)
    wall = time.perf_counter() - started
    if done.returncode != 0:
        sys.exit(f"accom solve ({what}) failed: {done.stderr}")
    iterations = [int(m) for m in re.findall(r"admm: (\d+) iterations", done.stderr)]
    seconds = [float(m) for m in re.findall(r"(\d+\.\d+) s;", done.stderr)]
    return wall, iterations, seconds


def criterion_mean_s(name):
    path = ROOT / "target" / "criterion" / "stimulus_1920x1080_rgb" / name / "new" / "estimates.json"
    return json.loads(path.read_text())["mean"]["point_estimate"] * 1e-9


def peer_to_goal(targets, k_hats, g2, rho, optimum, showing):
    """Seconds of peer ADMM iterations (all three planes) until the summed objective is
    within WAY_GOAL of the way from showing the target to the optimum."""
    runs = [peer.admm_steps(t, k, g2, peer.PSI, rho) for t, k in zip(targets, k_hats)]
    spent = 0.0
    for iteration in range(1, CAP_ITERATIONS + 1):
        started = time.perf_counter()
        displays = [next(r) for r in runs]
        spent += time.perf_counter() - started
        if iteration % 10 == 0:
            f = sum(objective(d, t, k) for d, t, k in zip(displays, targets, k_hats))
            way = (f - optimum) / (showing - optimum)
            if way <= WAY_GOAL:
                return spent, iteration, way
    return None, CAP_ITERATIONS, way


def main():
    cli = argparse.ArgumentParser()
    cli.add_argument("--skip-criterion", action="store_true")
    options = cli.parse_args()
    if not ACCOM.exists():
        sys.exit(f"{ACCOM} is missing: run cargo build --release first")
    targets, kernels = problem()
    k_hats = [peer.otf(k, (peer.H, peer.W)) for k in kernels]
    g2 = peer.gradient_symbol((peer.H, peer.W))
    work = Path(tempfile.mkdtemp(prefix="accom-side-by-side-"))
    np.save(work / "target.npy", np.stack(targets, axis=-1).astype(np.float64))
    kernel_args = []
    for name, k in zip("rgb", kernels):
        np.save(work / f"kernel_{name}.npy", k)
        kernel_args += ["--kernel", str(work / f"kernel_{name}.npy")]
    common = ["--target", str(work / "target.npy"), *kernel_args, "--psi", str(peer.PSI)]

    if not options.skip_criterion:
        subprocess.run(["cargo", "bench", "--bench", "render"], cwd=ROOT, check=True,
                       stdout=subprocess.DEVNULL)
        bench_tikhonov = criterion_mean_s("tikhonov")
        bench_admm = criterion_mean_s("admm_100_iterations")

    tik_wall, _, _ = run_accom([*common, "--method", "tikhonov", "--out", str(work / "tik.npy")], "tikhonov")
    default_wall, default_its, default_s = run_accom([*common, "--out", str(work / "default.npy")], "defaults")
    run_accom([*common, "--tolerance", "1e-6", "--iters", "20000", "--out", str(work / "optimum.npy")], "optimum")
    optimum_d = np.load(work / "optimum.npy")
    planes = range(3)
    optimum = sum(objective(optimum_d[..., p], targets[p], k_hats[p]) for p in planes)
    showing = sum(objective(targets[p], targets[p], k_hats[p]) for p in planes)
    def way_of(path):
        d = np.load(path)
        return (sum(objective(d[..., p], targets[p], k_hats[p]) for p in planes)
                - optimum) / (showing - optimum)

    default_way = way_of(work / "default.npy")
    # accom's uncertified time to 1 %, as the peer's is measured: the fewest iterations
    # (in steps of 10) whose result is within 1 % of the way, and the solver's seconds.
    accom_goal = None
    for iterations in range(10, CAP_ITERATIONS + 1, 10):
        _, _, seconds = run_accom([*common, "--iters", str(iterations), "--out", str(work / "sweep.npy")], "sweep")
        way = way_of(work / "sweep.npy")
        if way <= WAY_GOAL:
            accom_goal = (max(seconds), iterations, way)
            break

    started = time.perf_counter()
    for t, k in zip(targets, k_hats):
        peer.tikhonov(t, k, g2, peer.PSI)
    peer_tik = time.perf_counter() - started
    started = time.perf_counter()
    for t, k in zip(targets, k_hats):
        peer.admm(t, k, g2, peer.PSI, peer.RHO, peer.ITERS)
    peer_admm = time.perf_counter() - started
    goals = {rho: peer_to_goal(targets, k_hats, g2, rho, optimum, showing) for rho in (1.0, 0.01)}
    reached = {rho: g for rho, g in goals.items() if g[0] is not None}

    print(f"peer: {peer.BACKEND}, numpy {np.__version__}; problem files in {work}")
    print("| what, 1920x1080 RGB | NumPy/SciPy | accom | accom faster by |")
    print("|---|---|---|---|")
    if not options.skip_criterion:
        print(f"| Tikhonov, bare solver (criterion mean); both reuse the kernels' spectra | {peer_tik:.3f} s | {bench_tikhonov:.3f} s | {peer_tik / bench_tikhonov:.2f}x |")
    print(f"| Tikhonov, `accom solve` wall (reads and writes 50 MB of .npy) | {peer_tik:.3f} s | {tik_wall:.3f} s | {peer_tik / tik_wall:.2f}x |")
    if not options.skip_criterion:
        print(f"| ADMM 100 iterations (criterion mean) | {peer_admm:.2f} s | {bench_admm:.2f} s | {peer_admm / bench_admm:.2f}x |")
    for rho, (spent, its, way) in goals.items():
        text = f"{spent:.2f} s ({its} it)" if spent is not None else f"not in {its} it (way {way:.3f})"
        print(f"| ADMM to 1 % of the way to the optimum, peer at rho {rho:g} | {text} | | |")
    if accom_goal is not None:
        seconds, its, way = accom_goal
        text = f"{seconds:.2f} s ({its} it, way {way:.4f})"
        ratio = f"{min(g[0] for g in reached.values()) / seconds:.2f}x" if reached else "peer did not reach it"
        print(f"| ADMM to 1 %: accom at its defaults, the fewest iterations that get there (solver seconds) | | {text} | {ratio} (against the faster peer) |")
    else:
        print(f"| ADMM to 1 %: accom at its defaults | | not in {CAP_ITERATIONS} it | |")
    solver_s = max(default_s) if default_s else default_wall
    print(f"| ADMM at the defaults until the certified stop (or the 100-iteration cap): {max(default_its)} it, way {default_way:.4f}; solver / CLI wall | | {solver_s:.2f} s / {default_wall:.2f} s | |")

if __name__ == "__main__":
    main()
