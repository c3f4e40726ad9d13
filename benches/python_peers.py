"""adsim's Python API against its Python peers, on the same data, in one run.

- QUEST on N epochs of (accelerometer, magnetometer) pairs: ``adsim.quest`` (one batched call)
  against ``ahrs.filters.QUEST`` (a per-sample Python loop inside the package) and a loop of
  scipy's ``Rotation.align_vectors`` (one Wahba problem per call).
- The IGRF-14 field at M positions: ``adsim.igrf`` against ``ppigrf.igrf``.
- Ellipsoid calibration of 10⁶ magnetometer samples: ``adsim.calibrate`` (Foster & Elkaim
  closed form, maximum-likelihood refinement, robust weights, covariance, model selection)
  against the textbook numpy fit of the same data: linear least squares for the quadric
  ``xᵀAx + bᵀx = 1`` (``numpy.linalg.lstsq``), then bias, scale factors and soft-iron matrix
  from it (no covariance, no robustness). Both must find the simulated bias.

Run (from the repo root, with adsim installed into .venv):

    .venv/bin/python benches/python_peers.py            # N = 100 000 epochs
    .venv/bin/python benches/python_peers.py --n 20000  # quicker
    .venv/bin/python benches/python_peers.py --calib-n 1000000  # the calibration size (default)

On machines where OPENBLAS_CORETYPE / OPENBLAS_L2_SIZE are set (see the environment notes), a
current numpy is slowed by them: unset both in the benchmark command alone, e.g.
``env -u OPENBLAS_CORETYPE -u OPENBLAS_L2_SIZE .venv/bin/python benches/python_peers.py``.
Timings are wall-clock best-of-repeats; the ratios, not the absolute numbers, are the point.
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import time
from typing import Callable

import numpy as np
from scipy.spatial.transform import Rotation

import adsim


# Every ratio of the performance issue, with its target, for the summary at the end.
SUMMARY: list[tuple[str, float, str]] = []


def best_of(fn: Callable[[], object], repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def quest_problems(n: int, seed: int = 2011):
    """N attitudes at the INPE site; body vectors with the paper's noise levels."""
    rng = np.random.default_rng(seed)
    mag_ned = np.array([17414.16, -6674.96, -13536.75])
    # ahrs' QUEST uses +z as the gravity reference; use the same pair for every solver
    references = np.stack([np.array([0.0, 0.0, 1.0]), mag_ned / np.linalg.norm(mag_ned)])
    truth = Rotation.random(n, random_state=rng)
    acc = truth.inv().apply(references[0]) + 0.01 * rng.normal(size=(n, 3))
    mag = truth.inv().apply(references[1]) + 5.0 / 300.0 * rng.normal(size=(n, 3))
    return references, acc, mag


def bench_quest(n: int) -> None:
    from ahrs.filters import QUEST

    references, acc, mag = quest_problems(n)
    weights = np.array([0.375, 0.625])  # accelerometer, magnetometer (the paper's)
    body = np.stack([acc, mag], axis=1)

    cores = os.cpu_count() or 1
    t_adsim = best_of(lambda: adsim.quest(body, references, weights=weights, threads=cores), repeats=5)
    t_adsim_1 = best_of(lambda: adsim.quest(body, references, weights=weights, threads=1), repeats=5)
    result = adsim.quest(body, references, weights=weights)

    n_ahrs = n
    t_ahrs = best_of(
        lambda: QUEST(acc=acc[:n_ahrs], mag=mag[:n_ahrs], weights=weights, magnetic_dip=references[1]),
        repeats=1,
    )
    q_ahrs = QUEST(acc=acc[:200], mag=mag[:200], weights=weights, magnetic_dip=references[1]).Q

    acc_u = acc / np.linalg.norm(acc, axis=1, keepdims=True)
    mag_u = mag / np.linalg.norm(mag, axis=1, keepdims=True)

    def scipy_loop() -> list[Rotation]:
        return [
            Rotation.align_vectors(references, np.stack([acc_u[i], mag_u[i]]), weights=weights)[0]
            for i in range(n)
        ]

    t_scipy = best_of(scipy_loop, repeats=1)

    # the three agree on the solution (ahrs returns the same four numbers as adsim's q: the
    # quaternion of Shuster's attitude matrix A, reordered scalar-first)
    r_adsim = Rotation.from_quat(result.q[:200][:, [1, 2, 3, 0]])
    r_ahrs = Rotation.from_quat(q_ahrs[:, [1, 2, 3, 0]])
    r_scipy = Rotation.concatenate(scipy_loop_subset(references, acc_u[:200], mag_u[:200], weights))
    d_ahrs = np.degrees((r_adsim.inv() * r_ahrs).magnitude().max())
    d_scipy = np.degrees((r_adsim.inv() * r_scipy).magnitude().max())

    def row(label: str, t: float, ratio: str = "") -> None:
        print(f"  {label:<40} {t * 1e3:10.2f} ms {t / n * 1e6:9.3f} us/epoch  {ratio}")

    def ratios(t: float) -> str:
        return f"ratio {t / t_adsim_1:7.1f}x (1 thread), {t / t_adsim:7.1f}x ({cores} threads)"

    print(f"QUEST, {n} epochs (2 observations each)")
    row("adsim.quest, with covariance, 1 thread", t_adsim_1)
    row(f"adsim.quest, with covariance, {cores} threads", t_adsim)
    row("ahrs QUEST", t_ahrs, ratios(t_ahrs))
    row("scipy align_vectors loop", t_scipy, ratios(t_scipy))
    print(f"  max difference to adsim on 200 epochs: ahrs {d_ahrs:.2e} deg, scipy {d_scipy:.2e} deg")
    SUMMARY.append(("QUEST vs ahrs, 1 thread", t_ahrs / t_adsim_1, ">= 500x"))
    SUMMARY.append((f"QUEST vs ahrs, {cores} threads", t_ahrs / t_adsim, ">= 500x"))
    SUMMARY.append(("QUEST vs scipy align_vectors loop, 1 thread", t_scipy / t_adsim_1, ">= 500x"))
    SUMMARY.append((f"QUEST vs scipy align_vectors loop, {cores} threads", t_scipy / t_adsim, ">= 500x"))


def scipy_loop_subset(references, acc_u, mag_u, weights) -> list[Rotation]:
    return [
        Rotation.align_vectors(references, np.stack([acc_u[i], mag_u[i]]), weights=weights)[0]
        for i in range(len(acc_u))
    ]


def bench_igrf(m: int) -> None:
    import ppigrf

    rng = np.random.default_rng(14)
    lat = rng.uniform(-89.0, 89.0, m)
    lon = rng.uniform(-180.0, 180.0, m)
    height_km = rng.uniform(0.0, 2.0, m)
    when = dt.datetime(2011, 6, 1)

    t_adsim = best_of(lambda: adsim.igrf(lat, lon, height_km * 1000.0, when), repeats=3)
    t_ppigrf = best_of(lambda: ppigrf.igrf(lon, lat, height_km, when), repeats=3)
    field = adsim.igrf(lat, lon, height_km * 1000.0, when)
    be, bn, bu = ppigrf.igrf(lon, lat, height_km, when)
    diff = np.max(np.abs(field - np.stack([bn.ravel(), be.ravel(), -bu.ravel()], axis=1)))
    print(f"IGRF-14, {m} positions at one time")
    print(f"  adsim.igrf   {t_adsim * 1e3:10.2f} ms  {t_adsim / m * 1e6:8.3f} us/point")
    print(f"  ppigrf.igrf  {t_ppigrf * 1e3:10.2f} ms  {t_ppigrf / m * 1e6:8.3f} us/point"
          f"  ratio {t_ppigrf / t_adsim:8.1f}x   (max |difference| {diff:.3f} nT)")
    SUMMARY.append(("IGRF vs ppigrf", t_ppigrf / t_adsim, "(no target)"))


def calibration_problem(n: int, seed: int = 1981):
    """N raw magnetometer samples of a 23 000 nT field over all attitudes, through a known bias,
    scale factors and misalignment, with 7 nT noise per axis (the HMR2300's)."""
    rng = np.random.default_rng(seed)
    h_nt = 23_000.0
    directions = rng.normal(size=(n, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    soft = np.array([[1.03, 0.004, -0.006], [0.0, 0.98, 0.003], [0.0, 0.0, 1.01]])
    bias = np.array([-2600.0, 260.0, -3350.0])
    samples = directions * h_nt @ soft.T + bias + 7.0 * rng.normal(size=(n, 3))
    return samples, h_nt, bias


def numpy_ellipsoid_fit(x: np.ndarray) -> np.ndarray:
    """Least-squares quadric through the samples: a xx + b yy + c zz + 2d xy + 2e xz + 2f yz +
    2g x + 2h y + 2i z = 1, then the centre (the bias) -A⁻¹ v. Returns the bias."""
    d = np.column_stack([
        x[:, 0] ** 2, x[:, 1] ** 2, x[:, 2] ** 2,
        2 * x[:, 0] * x[:, 1], 2 * x[:, 0] * x[:, 2], 2 * x[:, 1] * x[:, 2],
        2 * x[:, 0], 2 * x[:, 1], 2 * x[:, 2],
    ])
    p, *_ = np.linalg.lstsq(d, np.ones(len(x)), rcond=None)
    a = np.array([[p[0], p[3], p[4]], [p[3], p[1], p[5]], [p[4], p[5], p[2]]])
    centre = -np.linalg.solve(a, p[6:9])
    # soft-iron matrix (up to the field's magnitude): the symmetric square root of A / k
    k = 1.0 + centre @ a @ centre
    w, v = np.linalg.eigh(a / k)
    _soft_inverse = v @ np.diag(np.sqrt(w)) @ v.T
    return centre


def bench_calibrate(n: int) -> None:
    samples, h_nt, bias = calibration_problem(n)
    t_adsim = best_of(lambda: adsim.calibrate(samples, h_nt, model="full"), repeats=3)
    t_numpy = best_of(lambda: numpy_ellipsoid_fit(samples), repeats=3)
    cal = adsim.calibrate(samples, h_nt, model="full")
    e_adsim = np.abs(np.asarray(cal.bias) - bias).max()
    e_numpy = np.abs(numpy_ellipsoid_fit(samples) - bias).max()
    print(f"Calibration, {n} magnetometer samples (full model)")
    print(f"  adsim.calibrate (with ML, covariance)  {t_adsim * 1e3:10.2f} ms"
          f"  {t_adsim / n * 1e9:8.1f} ns/sample  (bias error {e_adsim:.2f} nT)")
    print(f"  numpy lstsq ellipsoid fit              {t_numpy * 1e3:10.2f} ms"
          f"  {t_numpy / n * 1e9:8.1f} ns/sample  (bias error {e_numpy:.2f} nT)"
          f"  ratio {t_numpy / t_adsim:6.1f}x")
    SUMMARY.append((f"calibrate {n} samples vs numpy lstsq fit", t_numpy / t_adsim, "(ours: ML + covariance)"))
    SUMMARY.append((f"calibrate {n} samples, ms", t_adsim * 1e3, "<= 200 ms"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=100_000, help="QUEST epochs (default 100000)")
    parser.add_argument("--m", type=int, default=20_000, help="IGRF positions (default 20000)")
    parser.add_argument("--calib-n", type=int, default=1_000_000,
                        help="calibration samples (default 1000000)")
    args = parser.parse_args()
    blas = {k: os.environ[k] for k in ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE") if k in os.environ}
    print(f"adsim {adsim.__version__} ({adsim.build_profile}), numpy {np.__version__}, "
          f"OpenBLAS env: {blas or 'unset'}")
    bench_quest(args.n)
    bench_igrf(args.m)
    bench_calibrate(args.calib_n)
    print("Summary (ratio = peer time / adsim time)")
    for label, value, target in SUMMARY:
        print(f"  {label:<52} {value:10.1f}   target {target}")


if __name__ == "__main__":
    main()
