"""Benchmark: one adaptive fit per call (jitted, one window) and vmapped fits per second.

For the paper's 29-term gripper dictionary in float32, a window of capacity 10 holding
``N_T = 5`` pairs, and the settings chosen by ``experiments/adaptive_study.py``, prints side by
side in one process: the plain Alg. 1 refit (``edmd_estimator``, dual pseudo-inverse), the
prior-anchored fit, the gated fit and one Kalman step — per call (``fit`` then ``predict``,
the work of one control step's model update) and the throughput of one ``vmap`` over many
windows. Compare ratios: absolute times move with the machine's load.

Usage::

    python experiments/bench_adaptive.py [--windows 4096] [--repeats 200]

Not a test: wall-clock numbers depend on the machine and its load.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

import koopjax as kj
from koopjax.plants.synthetic import synthetic_gripper_trajectory

BOUNDS = ((-100.0, 100.0), (0.2, 0.35))


def _per_call(fn, args, repeats):
    out = fn(*args)
    jax.block_until_ready(out)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--windows", type=int, default=4096)
    ap.add_argument("--repeats", type=int, default=200)
    a = ap.parse_args()
    rng = np.random.default_rng(0)
    d = kj.gripper_dictionary().with_bounds(*BOUNDS)
    Xo, Uo = synthetic_gripper_trajectory(rng, 200, noise_mm=0.2)
    prior = kj.fit_prior(d, Xo[:-1], Uo, Xo[1:])
    X, U = (np.asarray(v, np.float32) for v in synthetic_gripper_trajectory(rng, 40, noise_mm=0.2))
    w = np.zeros(10, np.float32)
    w[5:] = 1.0
    window = kj.make_window(X[:10], U[:10], X[1:11], weights=w)
    x, u = jnp.asarray(X[11]), jnp.asarray(U[11])
    ests = {"plain Alg. 1 (dual pinv)": kj.edmd_estimator(d, solver="dual"),
            "prior-anchored λ=0.5": kj.adaptive_estimator(d, prior, "prior", ridge=0.5),
            "gated τ=0.01 λ=0.3": kj.adaptive_estimator(d, prior, "gated", threshold=0.01, ridge=0.3),
            "Kalman q=0.1 λ=3": kj.adaptive_estimator(d, prior, "kalman", ridge=3.0, process_noise=0.1)}
    B = a.windows
    stackw = jax.tree_util.tree_map(lambda v: jnp.broadcast_to(v, (B,) + v.shape), window)
    print(f"device: {jax.devices()[0].device_kind}; float32; N = {d.dim}, capacity 10, N_T = 5; "
          f"{B} windows per vmapped call")
    base = None
    for name, est in ests.items():
        params = est.init(window)
        step = jax.jit(lambda p, win, x, u, est=est: (lambda q: (q, est.predict(q, x, u)))(est.fit(p, win)))
        t1 = _per_call(step, (params, window, x, u), a.repeats)
        many = jax.jit(jax.vmap(est.fit, in_axes=(None, 0)))
        tb = _per_call(many, (params, stackw), max(3, a.repeats // 20))
        base = base or t1
        print(f"  {name:28s} fit+predict {t1 * 1e6:8.1f} µs/call ({t1 / base:4.2f}× plain)   "
              f"vmapped {B / tb:10.0f} fits/s")


if __name__ == "__main__":
    main()
