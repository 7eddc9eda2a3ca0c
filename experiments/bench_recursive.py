"""Benchmark: recursive least squares, square-root against covariance form, float32.

On a synthetic gripper trajectory (29-term dictionary), side by side in one run: the largest
prediction error of each float32 route against a NumPy float64 oracle (a ridge solve of every
window, ``(ΨᵀΨ + δ I) W = ΨᵀY``), and each route's time per step under ``jit``:

* ``sqrt``: ``recursive_online_predictions(..., form="sqrt")`` (Givens updates, LINPACK downdates);
* ``covariance``: the same with ``form="covariance"`` (the textbook ``P`` recursion);
* ``batch``: ``online_predictions(..., ridge=δ / N_T, solver="primal")``, a refit per window.

Usage::

    python experiments/bench_recursive.py [--steps 200] [--repeats 5]

Not a test: the times depend on the machine and its load (printed).
"""

from __future__ import annotations

import argparse
import os
import platform
import time
import warnings

import jax
import jax.numpy as jnp
import numpy as np

import koopjax as kj
from koopjax.estimators.numpy_reference import gripper_lift
from koopjax.plants.synthetic import synthetic_gripper_trajectory


def oracle(d, X, U, n_t, delta):
    """Float64 NumPy ridge fit of every full window; ``(T + 1, n)`` predictions."""
    shift, scale = np.asarray(d.params["shift"], np.float64), np.asarray(d.params["scale"], np.float64)
    n = X.shape[1]
    Psi = np.stack([gripper_lift((X[t] - shift[:n]) / scale[:n], (U[t] - shift[n:]) / scale[n:])
                    for t in range(len(U))])
    Y = (X[1:] - shift[:n]) / scale[:n]
    P = np.full(X.shape, np.nan)
    for t in range(n_t, len(U)):
        A, B = Psi[t - n_t:t], Y[t - n_t:t]
        P[t + 1] = Psi[t] @ np.linalg.solve(A.T @ A + delta * np.eye(A.shape[1]), A.T @ B) * scale[:n] + shift[:n]
    return P


def per_step(fn, steps, repeats):
    fn().block_until_ready()
    best = min(_timed(fn) for _ in range(repeats))
    return best / steps * 1e6


def _timed(fn):
    t0 = time.perf_counter()
    fn().block_until_ready()
    return time.perf_counter() - t0


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    d = kj.gripper_dictionary().with_bounds((-100, 100), (0.2, 0.35))
    X, U = synthetic_gripper_trajectory(np.random.default_rng(0), args.steps, noise_mm=0.05)
    X32, U32 = jnp.asarray(X, jnp.float32), jnp.asarray(U, jnp.float32)
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, load average "
          f"{os.getloadavg()[0]:.1f}; jax {jax.__version__} on {jax.devices()[0].platform}; {d.dim} features, "
          f"{args.steps} steps, float32 against a float64 NumPy oracle")
    header = (f"{'N_T':>4} | {'delta':>6} | {'max err mm: sqrt':>16} | {'covariance':>10} | {'batch':>8} | "
              f"{'us/step: sqrt':>13} | {'covariance':>10} | {'batch':>8}")
    print(header)
    print("-" * len(header))
    # the covariance form in float32 is measured on purpose: its warning says what this table shows
    warnings.filterwarnings("ignore", message=".*form='covariance' with a sliding window in float32")
    for n_t, delta in ((5, 1e-3), (10, 1e-6), (10, 1e-3), (40, 1e-6)):
        ref = oracle(d, X, U, n_t, delta)
        routes = {
            "sqrt": jax.jit(lambda x, u: kj.recursive_online_predictions(d, x, u, n_t, delta=delta)),
            "covariance": jax.jit(lambda x, u: kj.recursive_online_predictions(d, x, u, n_t, delta=delta,
                                                                                form="covariance")),
        }
        err = {k: float(np.nanmax(np.abs(np.asarray(f(X32, U32)) - ref))) for k, f in routes.items()}
        err["batch"] = float(np.nanmax(np.abs(np.asarray(
            kj.online_predictions(d, X32, U32, n_t, ridge=delta / n_t, solver="primal")) - ref)))
        us = {k: per_step(lambda f=f: f(X32, U32), args.steps, args.repeats) for k, f in routes.items()}
        us["batch"] = per_step(lambda: kj.online_predictions(d, X32, U32, n_t, ridge=delta / n_t, solver="primal"),
                               args.steps, args.repeats)
        print(f"{n_t:>4} | {delta:>6.0e} | {err['sqrt']:>16.3g} | {err['covariance']:>10.3g} | {err['batch']:>8.3g} | "
              f"{us['sqrt']:>13.1f} | {us['covariance']:>10.1f} | {us['batch']:>8.1f}", flush=True)
    print()
    print("batch: online_predictions with ridge = delta / N_T (the same fit), one Python call per trajectory.")


if __name__ == "__main__":
    main()
