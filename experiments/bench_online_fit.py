"""Benchmark: per-step time of the jitted online ACD-EDMD loop vs a NumPy float64 loop.

Prints, for N_T = 3, 5, 10 and the paper's 29-term gripper dictionary:

* per-step time of the jitted ``lax.scan`` online loop (refit + one-step prediction),
* per-step time of a NumPy float64 loop doing the same fits (``pinv(G) @ A`` per window),
* vmapped throughput in window-fits per second over many trajectories, for the exact
  pseudo-inverse route (``solver="dual"``, eigh) and the Cholesky route (``ridge > 0``).

Usage::

    python experiments/bench_online_fit.py [--steps 200] [--trials 256] [--repeats 5]

Not a test: wall-clock numbers depend on the machine and its load.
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
from koopjax.estimators.numpy_reference import gripper_lift, online_predictions_numpy
from koopjax.online.loop import _online_jit
from koopjax.online.windows import pair_arrays, sliding_window


def trajectory(rng, T):
    U = rng.uniform(0.2, 0.35, (T, 2))
    X = np.zeros((T + 1, 9))
    bend = np.array([0.2, 0.3, 0.25])
    for t in range(T + 1):
        X[t] = np.concatenate([[40 * np.cos(1.5 * b), 40 * np.sin(1.5 * b), -80 + 30 * b] for b in bend])
        if t < T:
            bend = bend + 0.4 * (np.array([U[t, 0], U[t, 1], U[t, 0]]) * 2.5 - bend)
    return X + 0.05 * rng.normal(size=X.shape), U


def best_time(fn, repeats):
    fn()  # compile / warm up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--trials", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--numpy-steps", type=int, default=60)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    d = kj.gripper_dictionary().with_bounds((-100, 100), (0.2, 0.35))
    X, U = trajectory(rng, args.steps)
    X32, U32 = X.astype(np.float32), U.astype(np.float32)
    shift, scale = np.asarray(d.params["shift"]), np.asarray(d.params["scale"])
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"jax {jax.__version__} on {jax.devices()[0].platform}; float32 JAX, float64 NumPy")
    print(f"dictionary: {d.dim} terms; trajectory of {args.steps} steps; "
          f"throughput batch = {args.trials} trajectories")
    print()
    header = (f"{'N_T':>4} | {'scan pinv /step':>15} | {'scan chol /step':>15} | {'API call /step':>14} | "
              f"{'numpy /step':>11} | {'speed-up':>8} | {'vmap pinv fits/s':>16} | {'vmap chol fits/s':>16}")
    print(header)
    print("-" * len(header))
    Xb = np.stack([trajectory(np.random.default_rng(s), args.steps)[0] for s in range(args.trials)]).astype(np.float32)
    Ub = np.stack([trajectory(np.random.default_rng(s), args.steps)[1] for s in range(args.trials)]).astype(np.float32)
    for n_t in (3, 5, 10):
        per_step = {}
        for solver, ridge in (("dual", 0.0), ("cholesky", 1e-6)):
            est = kj.edmd_estimator(d, ridge=ridge, solver=solver)
            pairs = pair_arrays(jnp.asarray(X32), jnp.asarray(U32), n_t)
            p0 = est.init(sliding_window(pairs, 0, n_t, n_t))
            xj, uj, nts = jnp.asarray(X32), jnp.asarray(U32), jnp.array([n_t], jnp.int32)
            per_step[solver] = best_time(lambda: _online_jit(est.fit, est.predict, xj, uj, nts, p0, n_t, "scan")
                                         .block_until_ready(), args.repeats) / args.steps
        api_step = best_time(lambda: kj.online_predictions(d, X32, U32, n_t).block_until_ready(),
                             args.repeats) / args.steps
        Xs, Us = X[: args.numpy_steps + 1], U[: args.numpy_steps]
        t0 = time.perf_counter()
        online_predictions_numpy(gripper_lift, Xs, Us, n_t, rcond=1e-12, shift=shift, scale=scale)
        np_step = (time.perf_counter() - t0) / (args.numpy_steps - n_t)
        rates = []
        for solver, ridge in (("dual", 0.0), ("cholesky", 1e-6)):
            est = kj.edmd_estimator(d, ridge=ridge, solver=solver)
            pairs = pair_arrays(jnp.asarray(X32), jnp.asarray(U32), n_t)
            p0 = est.init(sliding_window(pairs, 0, n_t, n_t))
            run = jax.jit(jax.vmap(lambda x, u: _online_jit(est.fit, est.predict, x, u,
                                                            jnp.array([n_t], jnp.int32), p0, n_t, "vmap")))
            secs = best_time(lambda: run(Xb, Ub).block_until_ready(), max(2, args.repeats // 2))
            rates.append(args.trials * args.steps / secs)
        best = min(per_step.values())
        print(f"{n_t:>4} | {per_step['dual'] * 1e6:>12.2f} µs | {per_step['cholesky'] * 1e6:>12.2f} µs | "
              f"{api_step * 1e6:>11.2f} µs | {np_step * 1e6:>8.1f} µs | {np_step / best:>7.0f}× | "
              f"{rates[0]:>16,.0f} | {rates[1]:>16,.0f}")
    print()
    print("scan /step: the jitted lax.scan core over the whole trajectory divided by its length "
          "(refit + predict per step; pinv = exact eigh route, chol = ridge 1e-6 Cholesky route). "
          "API call /step: koopjax.online_predictions including its host-side checks. "
          "numpy /step: the same pinv(G) @ A fits in a float64 per-window loop. "
          "speed-up: numpy / best scan.")


if __name__ == "__main__":
    main()
