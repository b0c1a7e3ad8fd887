"""Benchmark the contact module: warm-started re-partitioning and the ten stability margins.

Run: ``python benchmarks/contact.py``. Four contact areas (two feet, a knee and a hand, as in
kneeling), an IGE wrench following a smooth trajectory sampled at 1 kHz. Prints medians (per
call, including Python) and the ratio against a plain scipy.optimize formulation of the same
problem measured in the same run:

* re-partitioning: the default path (last active set, dual active-set method from it, HiGHS
  QP when that fails), HiGHS alone and warm-started OSQP alone, against
  ``scipy.optimize.minimize`` (SLSQP) on the identical scaled QP, started from the previous
  step's solution;
* margins: the default path (pool of LP facets, dual simplex, HiGHS for new structures)
  against ``scipy.optimize.linprog(method="highs")`` on the identical LPs.

The same with noise on the IGE wrench (``NOISE``, about what a stochastic policy's noisy
accelerations give in the environments): the active sets then change on most steps.
"""

from __future__ import annotations

import importlib
import time

import numpy as np
from scipy.optimize import minimize

from predyn.envs.contact import ContactArea, clear_cache, repartition, stability_margins
from predyn.envs.contact.constraints import area_rows, balance_rows, length_scale, scaled_rhs

GOAL_REPARTITION_US = 40.0
GOAL_MARGINS_US = 300.0
NOISE = np.array([30.0, 10.0, 40.0, 5.0, 10.0, 2.0])
"""Standard deviation of the noise on the IGE wrench of the noisy runs, N and N m."""


def kneeling_areas() -> list[ContactArea]:
    return [
        ContactArea.rectangle((0.0, 0.12, 0.0), (0.25, 0.1), mu=0.8, name="left_foot"),
        ContactArea.rectangle((0.45, -0.12, 0.0), (0.25, 0.1), mu=0.8, name="right_foot"),
        ContactArea.rectangle((0.25, -0.15, 0.0), (0.12, 0.1), mu=0.6, name="knee"),
        ContactArea.rectangle((0.55, 0.25, 0.0), (0.1, 0.08), mu=0.7, name="hand"),
    ]


def ige_trajectory(n: int) -> np.ndarray:
    t = np.arange(n) * 1e-3
    return np.column_stack(
        [
            20 * np.sin(3 * t),
            10 * np.cos(2 * t),
            -785 - 50 * np.sin(5 * t),
            30 * np.sin(4 * t),
            40 * np.cos(3 * t),
            5 * np.sin(t),
        ]
    )


def bench_repartition(
    areas, com, wrenches, shortcut: bool = True, use_highs: bool = True
) -> tuple[float, int]:
    module = importlib.import_module("predyn.envs.contact.repartition")
    module.ACTIVE_SET_SHORTCUT = shortcut
    module.USE_HIGHS = use_highs
    clear_cache()
    repartition(wrenches[0], com, areas)
    times = []
    iters = []
    for w in wrenches:
        t0 = time.perf_counter()
        res = repartition(w, com, areas)
        times.append(time.perf_counter() - t0)
        iters.append(res.iterations)
        assert res.feasible
    module.ACTIVE_SET_SHORTCUT = True
    module.USE_HIGHS = True
    return float(np.median(times)) * 1e6, int(np.median(iters))


def bench_repartition_slsqp(areas, com, wrenches) -> tuple[float, float]:
    """The same scaled QP (wrench-norm objective) with SLSQP, warm-started from the last x."""
    centers = np.array([a.center for a in areas])
    ref = centers.mean(axis=0)
    length = length_scale(centers, ref)
    bal = balance_rows(areas, ref, length)
    rows = area_rows(areas, length)
    weights = np.concatenate(
        [[1, 1, 1, *([(length / a.gyration_radius) ** 2] * 3)] for a in areas]
    ).astype(float)
    x = np.zeros(6 * len(areas))
    times = []
    errors = []
    for w in wrenches:
        t0 = time.perf_counter()
        force = max(float(np.linalg.norm(w[:3])), 1e-3)
        rhs = scaled_rhs(w, com, ref, force, length)
        res = minimize(
            lambda z: 0.5 * float(z @ (weights * z)),
            x,
            jac=lambda z: weights * z,
            constraints=[
                {"type": "eq", "fun": lambda z, r=rhs: bal @ z - r, "jac": lambda z: bal},
                {"type": "ineq", "fun": lambda z: rows @ z, "jac": lambda z: rows},
            ],
            method="SLSQP",
            options={"ftol": 1e-12, "maxiter": 200},
        )
        times.append(time.perf_counter() - t0)
        x = res.x
        ours = repartition(w, com, areas).wrenches
        local = (x * np.tile([1, 1, 1, length, length, length], len(areas))).reshape(-1, 6)
        theirs = np.array([a.to_world(v * force) for a, v in zip(areas, local, strict=True)])
        errors.append(float(np.max(np.abs(ours - theirs))))
    return float(np.median(times)) * 1e6, float(np.max(errors))


def bench_margins(areas, com, wrenches, backend: str) -> float:
    stability_margins(wrenches[0], com, areas, backend=backend)
    times = []
    for w in wrenches:
        t0 = time.perf_counter()
        stability_margins(w, com, areas, backend=backend)
        times.append(time.perf_counter() - t0)
    return float(np.median(times)) * 1e6


def main() -> None:
    areas = kneeling_areas()
    com = np.array([0.3, 0.0, 0.8])
    traj = ige_trajectory(3000)
    osqp_us, osqp_iters = bench_repartition(areas, com, traj, shortcut=False, use_highs=False)
    highs_us, highs_iters = bench_repartition(areas, com, traj, shortcut=False)
    ours_us, iters = bench_repartition(areas, com, traj)
    slsqp_us, slsqp_err = bench_repartition_slsqp(areas, com, traj[:200])
    print("re-partitioning, 4 areas, wrench_norm, 3000 steps of a smooth IGE trajectory")
    print(
        f"  default (active sets + HiGHS):          median {ours_us:8.1f} us/call "
        f"(median {iters} solver iterations), goal <= {GOAL_REPARTITION_US:.0f} us"
    )
    print(
        f"  HiGHS QP only (+ KKT polish):           median {highs_us:8.1f} us/call "
        f"(median {highs_iters} QP iterations)"
    )
    print(
        f"  warm-started OSQP only (+ KKT polish):  median {osqp_us:8.1f} us/call "
        f"(median {osqp_iters} ADMM iterations)"
    )
    print(
        f"  scipy SLSQP same QP: median {slsqp_us:8.1f} us/call "
        f"(max |dw| vs ours {slsqp_err:.2e} N)"
    )
    print(
        f"  ratio SLSQP / default: {slsqp_us / ours_us:6.1f}x, "
        f"SLSQP / OSQP only: {slsqp_us / osqp_us:6.1f}x"
    )
    com_us, _ = bench_repartition_com(areas, com, traj)
    print(f"  com_aligned, fixed CoM: median {com_us:8.1f} us/call")
    fast_us = bench_margins(areas, com, traj[:300], "highs")
    slow_us = bench_margins(areas, com, traj[:30], "linprog")
    print("ten stability margins, 4 areas")
    print(f"  default: median {fast_us:8.1f} us/step, goal <= {GOAL_MARGINS_US:.0f} us")
    print(f"  scipy linprog (HiGHS) same LPs: median {slow_us:8.1f} us/step")
    print(f"  ratio linprog / default: {slow_us / fast_us:6.1f}x")
    noisy = traj + np.random.default_rng(0).normal(size=traj.shape) * NOISE
    noisy_us, noisy_iters = bench_repartition(areas, com, noisy)
    noisy_highs_us, _ = bench_repartition(areas, com, noisy, shortcut=False)
    print("noisy IGE trajectory (the active sets change on most steps)")
    print(f"  re-partition default: median {noisy_us:8.1f} us/call")
    print(f"  re-partition HiGHS QP only (+ KKT polish): median {noisy_highs_us:8.1f} us/call")
    noisy_fast_us = bench_margins(areas, com, noisy[:1000], "highs")
    noisy_slow_us = bench_margins(areas, com, noisy[:30], "linprog")
    print(f"  margins default: median {noisy_fast_us:8.1f} us/step")
    print(f"  margins scipy linprog: median {noisy_slow_us:8.1f} us/step")


def bench_repartition_com(areas, com, wrenches) -> tuple[float, int]:
    clear_cache()
    times = []
    for w in wrenches:
        t0 = time.perf_counter()
        res = repartition(w, com, areas, "com_aligned", com=com)
        times.append(time.perf_counter() - t0)
        assert res.feasible
    return float(np.median(times)) * 1e6, 0


if __name__ == "__main__":
    main()
