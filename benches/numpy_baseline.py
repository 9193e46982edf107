#!/usr/bin/env python3
"""Peer baseline for issue 2's speed goals: a straightforward NumPy/SciPy FFT
implementation of the same two solvers on a 1920x1080 RGB textured plane, float32.

Not part of the product or its tests. Run with `python3 benches/numpy_baseline.py`
(needs numpy and scipy: `pip install numpy scipy`), in the same session as
`cargo bench --bench render`, and compare the figures.

- Tikhonov, gradient prior: D = conj(K) I / (|K|^2 + lambda |G|^2), clipped.
- ADMM-TV (isotropic), box split, circular boundary, scaled form, 100 iterations, the
  same splitting and updates as src/render/admm.rs.
"""
import time

import numpy as np

try:
    from scipy import fft as sfft

    def rfft2(a):
        return sfft.rfft2(a, workers=-1)

    def irfft2(a, s):
        return sfft.irfft2(a, s=s, workers=-1)

    BACKEND = "scipy.fft (workers=-1)"
except ImportError:  # pragma: no cover
    rfft2 = np.fft.rfft2

    def irfft2(a, s):
        return np.fft.irfft2(a, s=s)

    BACKEND = "numpy.fft"

H, W = 1080, 1920
PSI, RHO, ITERS = 1e-3, 1.0, 100


def disk(radius):
    n = int(np.ceil(radius))
    y, x = np.mgrid[-n : n + 1, -n : n + 1]
    k = (x * x + y * y <= radius * radius).astype(np.float64)
    return k / k.sum()


def otf(kernel, shape):
    big = np.zeros(shape, np.float32)
    c = kernel.shape[0] // 2
    for (r, col), v in np.ndenumerate(kernel):
        big[(r - c) % shape[0], (col - c) % shape[1]] += v
    return rfft2(big).astype(np.complex64)


def grad(x):
    return np.roll(x, -1, axis=1) - x, np.roll(x, -1, axis=0) - x


def grad_t(px, py):
    return (np.roll(px, 1, axis=1) - px) + (np.roll(py, 1, axis=0) - py)


def gradient_symbol(shape):
    ky = 2 - 2 * np.cos(2 * np.pi * np.fft.fftfreq(shape[0]))
    kx = 2 - 2 * np.cos(2 * np.pi * np.fft.rfftfreq(shape[1]))
    return (ky[:, None] + kx[None, :]).astype(np.float32)


def tikhonov(target, k, g2, lam):
    d = irfft2(np.conj(k) * rfft2(target) / (np.abs(k) ** 2 + lam * g2), s=target.shape)
    return np.clip(d, 0, 1).astype(np.float32)


def admm_steps(target, k, g2, psi, rho):
    """ADMM's iterates: yields x after each iteration (the display is x clipped)."""
    x = np.clip(target, 0, 1)
    z1x, z1y = grad(x)
    z2 = x.copy()
    u1x = np.zeros_like(x)
    u1y = np.zeros_like(x)
    u2 = np.zeros_like(x)
    data = 2 * np.conj(k) * rfft2(target)
    denom = 2 * np.abs(k) ** 2 + rho * g2 + rho
    t = psi / rho
    while True:
        v = grad_t(z1x - u1x, z1y - u1y) + z2 - u2
        x = irfft2((data + rho * rfft2(v)) / denom, s=target.shape).astype(np.float32)
        gx, gy = grad(x)
        px, py = gx + u1x, gy + u1y
        m = np.sqrt(px * px + py * py)
        shrink = np.where(m > t, 1 - t / np.maximum(m, 1e-30), 0).astype(np.float32)
        z1x, z1y = shrink * px, shrink * py
        u1x += gx - z1x
        u1y += gy - z1y
        z2 = np.clip(x + u2, 0, 1)
        u2 += x - z2
        yield x


def admm(target, k, g2, psi, rho, iters):
    steps = admm_steps(target, k, g2, psi, rho)
    for _ in range(iters - 1):
        next(steps)
    return np.clip(next(steps), 0, 1)


def main():
    rng = np.random.default_rng(1)
    target = [np.clip(0.5 + 0.2 * rng.standard_normal((H, W)), 0, 1).astype(np.float32) for _ in range(3)]
    kernels = [otf(disk(r), (H, W)) for r in (1.5, 0.6, 2.5)]
    g2 = gradient_symbol((H, W))
    t = time.perf_counter()
    for tg, k in zip(target, kernels):
        tikhonov(tg, k, g2, PSI)
    tik = time.perf_counter() - t
    t = time.perf_counter()
    for tg, k in zip(target, kernels):
        admm(tg, k, g2, PSI, RHO, ITERS)
    adm = time.perf_counter() - t
    print(f"backend: {BACKEND}, numpy {np.__version__}")
    print(f"numpy tikhonov 1920x1080 RGB: {tik:.3f} s")
    print(f"numpy admm {ITERS} iterations 1920x1080 RGB: {adm:.2f} s")


if __name__ == "__main__":
    main()
