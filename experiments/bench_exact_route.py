"""Benchmark: vmapped window-fits per second of the exact (ridge = 0) online EDMD routes.

For N_T = 3, 5, 10 and the paper's 29-term gripper dictionary, over a batch of trajectories
(one window refit + one-step prediction per step, every step of every trajectory), side by
side in one run:

* ``exact``: the sliding-window kernel route with ridge 0 — element-wise pseudo-inverse of
  every window's dual Gram by pivoted Cholesky + one-sided Jacobi
  (:mod:`koopjax.estimators.small_eigh`), no LAPACK;
* ``kernel``: the same route with ridge > 0 (element-wise Cholesky);
* ``lapack``: today's exact route, ``method="vmap"`` with ``solver="dual"`` (one batched
  LAPACK ``eigh`` per window);
* ``numpy``: a NumPy float64 loop, ``pinv(G, rcond) @ A`` per window;
* ``floor``: the exact route with its solve taken out (``β = k``, no factor, no rotations):
  the window assembly, the lift and the prediction alone, an upper bound on what any solver
  on this route can reach on this machine.

It also prints the sweeps the one-sided Jacobi stopping rule ran on the benchmark's own
windows and the largest column cosine of the last sweep (in units of eps), the largest
difference between the exact route and the LAPACK route, and both routes' float32 RMS against
the NumPy float64 loop. Usage::

    python experiments/bench_exact_route.py [--steps 200] [--trials 64] [--repeats 3]

Not a test: wall-clock numbers depend on the machine and its load (printed).
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

import koopjax as kj
from koopjax.estimators.linalg import default_rcond
from koopjax.estimators.numpy_reference import gripper_lift, online_predictions_numpy
from koopjax.estimators.small_eigh import one_sided_jacobi_minor, pivoted_cholesky_minor
import koopjax.online.kernel as kernel_route
from koopjax.online.kernel import kernel_online_predictions
from koopjax.online.loop import _online_jit
from koopjax.online.windows import pair_arrays, sliding_window
from koopjax.plants.synthetic import synthetic_gripper_trajectory

from bench_online_fit import best_time  # noqa: E402  (a sibling script: run from experiments/ or the repo root)

RIDGE = 1e-4  # Tikhonov weight of the ridge kernel route (relative to the mean squared residual)


def window_grams(d, X, U, n_t, limit=2000):
    """Dual Grams ``Ψ_w Ψ_wᵀ`` of up to ``limit`` full windows, float64 NumPy ``(B, n_t, n_t)``."""
    shift, scale = np.asarray(d.params["shift"], np.float64), np.asarray(d.params["scale"], np.float64)
    n = X.shape[-1]
    lift = lambda x, u: gripper_lift((x - shift[:n]) / scale[:n], (u - shift[n:]) / scale[n:])
    grams = []
    for b in range(X.shape[0]):
        Psi = np.stack([lift(X[b, j], U[b, j]) for j in range(U.shape[1])])
        grams += [Psi[t - n_t:t] @ Psi[t - n_t:t].T for t in range(n_t, U.shape[1])]
        if len(grams) >= limit:
            break
    return np.stack(grams[:limit])


def floor_rate(d, Xb, Ub, n_t, repeats):
    """Window-fits/s of the exact route without its solve (``β = k``, rank 0): the route's floor."""
    solve = kernel_route.pinv_psd_solve_minor
    kernel_route.pinv_psd_solve_minor = lambda S, k, rcond, **_: (k, *(2 * (jnp.zeros(k.shape[1:], jnp.int32),)))
    try:
        f = jax.jit(jax.vmap(lambda x, u: kernel_online_predictions(d, x, u, n_t, capacity=n_t, ridge=0.0)))
        return Xb.shape[0] * Ub.shape[1] / best_time(lambda: f(Xb, Ub).block_until_ready(), repeats)
    finally:
        kernel_route.pinv_psd_solve_minor = solve


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--trials", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--numpy-trials", type=int, default=2)
    args = ap.parse_args()
    d = kj.gripper_dictionary().with_bounds((-100, 100), (0.2, 0.35))
    runs = [synthetic_gripper_trajectory(np.random.default_rng(s), args.steps, noise_mm=0.05)
            for s in range(args.trials)]
    X64, U64 = np.stack([r[0] for r in runs]), np.stack([r[1] for r in runs])
    Xb, Ub = jnp.asarray(X64, jnp.float32), jnp.asarray(U64, jnp.float32)
    shift, scale = np.asarray(d.params["shift"]), np.asarray(d.params["scale"])
    fits = args.trials * args.steps
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.1f}; jax {jax.__version__} on {jax.devices()[0].platform}; "
          "float32 JAX, float64 NumPy")
    print(f"dictionary: {d.dim} terms; {args.trials} trajectories x {args.steps} steps = {fits} window fits per call")
    print()
    header = (f"{'N_T':>4} | {'sweeps':>6} | {'cos/eps':>8} | {'exact fits/s':>13} | {'kernel fits/s':>13} | "
              f"{'lapack fits/s':>13} | {'numpy fits/s':>12} | {'floor fits/s':>12} | {'exact/lapack':>12} | {'exact/numpy':>11} | "
              f"{'|exact-lapack| mm':>17} | {'RMS vs f64 mm: exact / lapack':>29}")
    print(header)
    print("-" * len(header))
    for n_t in (3, 5, 10):
        grams = jnp.asarray(np.moveaxis(window_grams(d, X64, U64, n_t), 0, -1), jnp.float32)
        _, sweeps, cos = jax.jit(lambda S: one_sided_jacobi_minor(pivoted_cholesky_minor(S)))(grams)
        sweeps, off = int(sweeps), float(cos) / float(np.finfo(np.float32).eps)
        exact = jax.jit(jax.vmap(lambda x, u: kernel_online_predictions(d, x, u, n_t, capacity=n_t, ridge=0.0)))
        exact_rate = fits / best_time(lambda: exact(Xb, Ub).block_until_ready(), args.repeats)
        kernel = jax.jit(jax.vmap(lambda x, u: kernel_online_predictions(d, x, u, n_t, capacity=n_t, ridge=RIDGE)))
        kernel_rate = fits / best_time(lambda: kernel(Xb, Ub).block_until_ready(), args.repeats)
        est = kj.edmd_estimator(d, solver="dual", rcond=default_rcond(jnp.float32, d.dim))
        nts = jnp.array([n_t], jnp.int32)
        p0 = est.init(sliding_window(pair_arrays(Xb[0], Ub[0], n_t), 0, n_t, n_t))
        lapack = jax.jit(jax.vmap(lambda x, u: _online_jit(est.fit, est.predict, x, u, nts, p0, n_t, "vmap")[0]))
        lapack_rate = fits / best_time(lambda: lapack(Xb, Ub).block_until_ready(), args.repeats)
        P_exact, P_lapack = np.asarray(exact(Xb, Ub)), np.asarray(lapack(Xb, Ub))
        floor = floor_rate(d, Xb, Ub, n_t, args.repeats)
        diff = float(np.nanmax(np.abs(P_exact - P_lapack)))
        t0 = time.perf_counter()
        ref = [online_predictions_numpy(gripper_lift, X64[b], U64[b], n_t, rcond=default_rcond(np.float64, d.dim),
                                        shift=shift, scale=scale) for b in range(args.numpy_trials)]
        numpy_rate = args.numpy_trials * (args.steps - n_t) / (time.perf_counter() - t0)
        rms = lambda P: float(np.sqrt(np.nanmean((P[:args.numpy_trials] - np.stack(ref)) ** 2)))
        print(f"{n_t:>4} | {sweeps:>6} | {off:>8.1f} | {exact_rate:>13,.0f} | {kernel_rate:>13,.0f} | "
              f"{lapack_rate:>13,.0f} | {numpy_rate:>12,.0f} | {floor:>12,.0f} | {exact_rate / lapack_rate:>11.1f}x | "
              f"{exact_rate / numpy_rate:>10.0f}x | {diff:>17.2e} | {rms(P_exact):>14.2e} / {rms(P_lapack):.2e}", flush=True)
    print()
    print("exact: koopjax.online.kernel, ridge 0 (factored pseudo-inverse, rcond = 10 N eps); kernel: the same "
          f"route with ridge {RIDGE:g} (Cholesky); lapack: method='vmap', solver='dual' (eigh per window, same "
          "rcond); numpy: pinv(G, rcond) @ A per window, float64, on "
          f"{args.numpy_trials} trajectories; floor: the exact route with the solve taken out (assembly, lift and "
          "prediction only). sweeps / cos: one-sided Jacobi sweeps run by the stopping rule "
          "and the largest column cosine of the last sweep on the benchmark's windows (float32); RMS vs f64: "
          "float32 predictions against the NumPy float64 loop on its trajectories.")


if __name__ == "__main__":
    main()
