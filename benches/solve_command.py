#!/usr/bin/env python3
"""`accom solve` as a user runs it, against the NumPy/SciPy peer doing the same work
(benches/peer_solve.py), side by side in one run (issue 40, items 1 and 2):

    cargo build --release && python3 benches/solve_command.py [--rounds 7] [--admm-rounds 3]

The problem is the study's, at 1920x1080: a ChromaBlur target at +1.4 D (a 1/f texture,
mean 0.5, RMS contrast 0.2, blurred per primary by the eye's wave-optics PSF at +1.4 D
with its chromatic aberration, from `accom psf`: 6 mm pupil, 1.1 arcmin pixels,
620/530/455 nm), solved for the screen's kernels (the eye focused on the screen, its LCA
alone); psi = 0.001, circular boundary. Both sides read the target and kernels from .npy
and write the display image to .npy.

- accom: the whole process, `accom -q solve ...`, wall time.
- the peer: its work inside one Python process, from np.load to np.save (the
  interpreter's start and imports left out: the best figure the peer can have).
The two alternate, round by round (this machine is shared: the ratio of each pair is the
figure, its median is quoted). Objectives are evaluated here by one formula for both.
Also printed: the peer's I/O alone (np.load of the target, np.save of a result of the
same size) and, if the criterion figures are there (`cargo bench --bench render`), the
bare Tikhonov solve (six FFTs of 1920x1080), for the goal "within 2x of 6 FFTs + the
I/O". Needs numpy and scipy; not part of the product or its tests.
"""
import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import numpy_baseline as peer  # noqa: E402
import peer_solve  # noqa: E402
from side_by_side import objective  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
ACCOM = ROOT / "target" / "release" / "accom"
WAVELENGTHS_NM = (620, 530, 455)
# The eye's chromatic defocus at each primary relative to 530 nm (the paper's Eq. 2:
# +0.444 D at 620 nm, -0.625 D at 455 nm; positive is the eye focused beyond the image).
LCA_D = (0.444, 0.0, -0.625)


def total_objective(path, targets, kernels):
    """The objective summed over planes, by side_by_side.py's one formula for both sides."""
    d = np.load(path)
    return sum(objective(d[..., p], targets[p], peer.otf(kernels[p], targets[p].shape))
               for p in range(3))


def accom_wall(args):
    started = time.perf_counter()
    subprocess.run([str(ACCOM), "-q", "solve", *args], check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - started


def peer_work(target, kernels, out, method, iters):
    started = time.perf_counter()
    peer_solve.solve(target, kernels, out, method, iters, peer.PSI)
    return time.perf_counter() - started


def criterion_mean_s(name):
    path = ROOT / "target" / "criterion" / "stimulus_1920x1080_rgb" / name / "new" / "estimates.json"
    if not path.exists():
        return None
    return json.loads(path.read_text())["mean"]["point_estimate"] * 1e-9


def side_by_side(rounds, accom_args, peer_args):
    pairs = []
    for _ in range(rounds):
        a = accom_wall(accom_args)
        p = peer_work(*peer_args)
        pairs.append((a, p))
    accom = statistics.median(a for a, _ in pairs)
    peer_s = statistics.median(p for _, p in pairs)
    ratio = statistics.median(p / a for a, p in pairs)
    return accom, peer_s, ratio, min(p / a for a, p in pairs), max(p / a for a, p in pairs)


def main():
    cli = argparse.ArgumentParser()
    cli.add_argument("--rounds", type=int, default=7)
    cli.add_argument("--admm-rounds", type=int, default=3)
    options = cli.parse_args()
    if not ACCOM.exists():
        sys.exit(f"{ACCOM} is missing: run cargo build --release first")
    work = Path(tempfile.mkdtemp(prefix="accom-solve-command-"))
    def psf(defocus_d, nm, path):
        subprocess.run([str(ACCOM), "-q", "psf", "--pupil-mm", "6", "--defocus-d", str(defocus_d),
                        "--wavelength-nm", str(nm), "--pitch-arcmin", "1.1", "--out", str(path)],
                       check=True, stdout=subprocess.DEVNULL)
        return np.load(path)

    rng = np.random.default_rng(2017)
    fy = np.fft.fftfreq(peer.H)[:, None]
    fx = np.fft.rfftfreq(peer.W)[None, :]
    amplitude = 1.0 / np.maximum(np.hypot(fx, fy), 1.0 / max(peer.H, peer.W))
    amplitude[0, 0] = 0.0
    texture = np.fft.irfft2(amplitude * np.exp(2j * np.pi * rng.random(amplitude.shape)),
                            s=(peer.H, peer.W))
    texture = np.clip(0.5 + 0.2 * texture / texture.std(), 0, 1)
    planes, kernel_paths = [], []
    for name, nm, lca_d in zip("rgb", WAVELENGTHS_NM, LCA_D):
        blur = psf(1.4 + lca_d, nm, work / f"target_kernel_{name}.npy")
        k_hat = peer.otf(blur, texture.shape).astype(np.complex128)
        planes.append(np.fft.irfft2(k_hat * np.fft.rfft2(texture), s=texture.shape))
        path = work / f"kernel_{name}.npy"
        psf(lca_d, nm, path)
        kernel_paths.append(str(path))
    target = np.stack(planes, axis=-1)
    np.save(work / "target.npy", target)
    kernels = [np.load(p) for p in kernel_paths]
    targets = [target[..., p] for p in range(3)]
    kernel_args = [a for p in kernel_paths for a in ("--kernel", p)]
    common = ["--target", str(work / "target.npy"), *kernel_args, "--psi", str(peer.PSI)]

    rows = []
    # Warm the page cache and both sides' code once before counting.
    accom_wall([*common, "--method", "tikhonov", "--out", str(work / "accom_tik.npy")])
    peer_work(str(work / "target.npy"), kernel_paths, str(work / "peer_tik.npy"), "tikhonov", 0)
    tik = side_by_side(options.rounds,
                       [*common, "--method", "tikhonov", "--out", str(work / "accom_tik.npy")],
                       (str(work / "target.npy"), kernel_paths, str(work / "peer_tik.npy"), "tikhonov", 0))
    f_accom = total_objective(work / "accom_tik.npy", targets, kernels)
    f_peer = total_objective(work / "peer_tik.npy", targets, kernels)
    rows.append(("Tikhonov, whole command incl. .npy I/O", tik, f_accom, f_peer))

    admm = side_by_side(options.admm_rounds,
                        [*common, "--method", "admm", "--iters", "100",
                         "--out", str(work / "accom_admm.npy")],
                        (str(work / "target.npy"), kernel_paths, str(work / "peer_admm.npy"), "admm", 100))
    f_accom = total_objective(work / "accom_admm.npy", targets, kernels)
    f_peer = total_objective(work / "peer_admm.npy", targets, kernels)
    rows.append(("ADMM: the peer 100 iterations, accom at most 100 (it stops on its certified gap), whole command", admm, f_accom, f_peer))

    # The peer's I/O alone, for the "6 FFTs + the I/O" budget.
    io = []
    for _ in range(options.rounds):
        started = time.perf_counter()
        t = np.load(work / "target.npy")
        np.save(work / "io.npy", t)
        io.append(time.perf_counter() - started)
    io_s = statistics.median(io)
    bare = criterion_mean_s("tikhonov")

    print(f"peer: {peer.BACKEND}, numpy {np.__version__}; files in {work}")
    print("| 1920x1080 RGB ChromaBlur target at +1.4 D | NumPy/SciPy (work in process) | `accom solve` (whole process) | peer / accom (median of pairs, min-max) | objective: peer / accom |")
    print("|---|---|---|---|---|")
    for name, (a, p, ratio, lo, hi), f_a, f_p in rows:
        print(f"| {name} | {p:.3f} s | {a:.3f} s | **{ratio:.2f}x** ({lo:.2f}-{hi:.2f}) | {f_p:.2f} / {f_a:.2f} |")
    print(f"peer I/O alone (load 50 MB, save 50 MB): {io_s:.3f} s")
    if bare is not None:
        print(f"bare Tikhonov solve (criterion, 6 FFTs of 1920x1080 and the pointwise solve): {bare:.3f} s; "
              f"2 x (that + the I/O) = {2 * (bare + io_s):.3f} s against accom's {tik[0]:.3f} s")


if __name__ == "__main__":
    main()
