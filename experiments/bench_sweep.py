"""Benchmark: throughput of the ACD-EDMD online sweep, in window-fits per second.

One *window-fit* is one online step of one (design, N_T, trial): refit EDMD on the last N_T
pairs and predict the next state. Measured side by side in the same run:

* ``koopjax`` — :func:`koopjax.evaluation.sweep.run_sweep` over designs × N_T × trials, the
  product path (one jitted, vmapped call per design group, host bookkeeping included), for
  the sliding-window **kernel** route (ridge > 0, every step at once) and the exact
  **pinv** route (ridge = 0, minimum-norm pseudo-inverse per window, the paper's eq. 2; up to
  a capacity of ``AUTO_KERNEL_MAX["jacobi"]`` the kernel route's LAPACK-free pseudo-inverse,
  above it one LAPACK ``eigh`` per window);
* ``pykoop`` — a per-window Python loop over ``pykoop.Edmd`` (fit on the lifted window,
  predict one step), the paper's 29-term dictionary lifted with NumPy;
* ``numpy`` — :func:`koopjax.estimators.numpy_reference.online_predictions_numpy`, a float64
  per-window ``pinv(G) @ A`` loop.

The per-window loops are timed on a subset of windows and expressed as window-fits/s.
Targets: ≥ 300× faster than either loop and > 10⁶ window-fits/s on a 2-core CPU.

Usage::

    PYTHONPATH=. python experiments/bench_sweep.py [--trials 64] [--steps 200] [--designs 4]

Not a test: wall-clock numbers depend on the machine and its load.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def trajectories(trials: int, steps: int, seed: int = 0):
    """``trials`` gripper-like trajectories ``X (steps+1, 9)`` mm, ``U (steps, 2)`` duties."""
    rng = np.random.default_rng(seed)
    X = np.zeros((trials, steps + 1, 9))
    U = rng.uniform(0.2, 0.35, (trials, steps, 2))
    bend = rng.uniform(0.15, 0.3, (trials, 3))
    for t in range(steps + 1):
        X[:, t] = np.concatenate([np.stack([40 * np.cos(1.5 * bend[:, i]), 40 * np.sin(1.5 * bend[:, i]),
                                            -80 + 30 * bend[:, i]], -1) for i in range(3)], -1)
        if t < steps:
            target = np.stack([U[:, t, 0], U[:, t, 1], U[:, t, 0]], -1) * 2.5
            bend = bend + 0.4 * (target - bend) + 0.05 * bend * (target - bend)
    return X + 0.05 * rng.normal(size=X.shape), U


def per_window_numpy(X, U, n_t, shift, scale, windows):
    from koopjax.estimators.numpy_reference import gripper_lift, online_predictions_numpy

    rows = min(X.shape[0] - 1, n_t + windows)
    t0 = time.perf_counter()
    online_predictions_numpy(gripper_lift, X[: rows + 1], U[:rows], n_t, shift=shift, scale=scale)
    return (rows - n_t) / (time.perf_counter() - t0)


def per_window_pykoop(X, U, n_t, shift, scale, windows):
    import pykoop

    from koopjax.estimators.numpy_reference import gripper_lift

    n = X.shape[1]
    nx = lambda x: (x - shift[:n]) / scale[:n]
    nu = lambda u: (u - shift[n:]) / scale[n:]
    lifted = np.stack([gripper_lift(nx(X[t]), nu(U[min(t, U.shape[0] - 1)])) for t in range(X.shape[0])])
    rows = min(X.shape[0] - 1, n_t + windows)
    t0 = time.perf_counter()
    for t in range(n_t, rows):
        reg = pykoop.Edmd(alpha=0.0).fit(lifted[t - n_t:t], lifted[t - n_t + 1:t + 1], n_inputs=0)
        reg.predict(lifted[t:t + 1])
    return (rows - n_t) / (time.perf_counter() - t0)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=64)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--designs", type=int, default=4, help="ridge values per route (one vmapped group)")
    ap.add_argument("--n-t", default="3,5,10")
    ap.add_argument("--loop-windows", type=int, default=150, help="windows timed in the per-window loops")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()

    import jax

    import koopjax as kj
    from koopjax.data.dataset import Dataset, Trial
    from koopjax.evaluation.designs import Design
    from koopjax.evaluation.sweep import run_sweep, stack_trials
    from koopjax.evaluation.timing import machine_description

    n_ts = tuple(int(v) for v in args.n_t.split(","))
    X, U = trajectories(args.trials, args.steps)
    names = tuple(f"{a}{i}" for i in (1, 2, 3) for a in "xyz")
    ds = Dataset([Trial(f"tr{i}", 0.5 * np.arange(args.steps + 1), X[i], np.vstack([U[i], np.full((1, 2), np.nan)]), {})
                  for i in range(args.trials)], names, ("u1", "u2"), 0.5, {}, {})
    batch = stack_trials(ds)
    bounds = (np.full(9, -100.0), np.full(9, 100.0))
    d = kj.gripper_dictionary().with_bounds(bounds, (0.2, 0.35))
    shift, scale = np.asarray(d.params["shift"]), np.asarray(d.params["scale"])

    print(f"machine: {machine_description()}; float32 JAX sweep, float64 NumPy/pykoop loops")
    print(f"sweep: {args.designs} designs x N_T {n_ts} x {args.trials} trials x {args.steps} steps; "
          f"29-term gripper dictionary")
    print()
    routes = {
        "kernel (ridge>0)": [Design("acd_edmd", "gripper", ridge=r) for r in np.geomspace(1e-4, 1e-1, args.designs)],
        # One design repeated D times: the same work as D designs of one shape that differ in
        # their arrays (bounds, centres, rcond).
        "pinv (ridge=0)": [Design("acd_edmd", "gripper")] * args.designs,
    }
    results = {}
    for label, designs in routes.items():
        fits = len(designs) * len(n_ts) * args.trials * args.steps
        kw = dict(n_t=n_ts, state_bounds=bounds)
        res = run_sweep(designs, batch, **kw)  # compile
        assert np.isfinite(res.sse).all()
        best = np.inf
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            run_sweep(designs, batch, **kw)
            best = min(best, time.perf_counter() - t0)
        results[label] = (fits, best, len(res.groups))
    rates = {}
    for k in n_ts:
        rates[("numpy", k)] = per_window_numpy(X[0], U[0], k, shift, scale, args.loop_windows)
        rates[("pykoop", k)] = per_window_pykoop(X[0], U[0], k, shift, scale, args.loop_windows)
    np_rate = np.mean([rates[("numpy", k)] for k in n_ts])
    pk_rate = np.mean([rates[("pykoop", k)] for k in n_ts])

    header = f"{'path':<28} | {'window-fits':>11} | {'seconds':>8} | {'fits/s':>12} | {'vs numpy':>9} | {'vs pykoop':>9}"
    print(header)
    print("-" * len(header))
    for label, (fits, sec, groups) in results.items():
        rate = fits / sec
        print(f"{'koopjax sweep, ' + label:<28} | {fits:>11,} | {sec:>8.3f} | {rate:>12,.0f} | "
              f"{rate / np_rate:>8.0f}× | {rate / pk_rate:>8.0f}×")
    for name, rate in (("numpy per-window loop", np_rate), ("pykoop Edmd per-window loop", pk_rate)):
        print(f"{name:<28} | {'':>11} | {'':>8} | {rate:>12,.0f} | {'':>9} | {'':>9}")
    print()
    print("per-window loops by N_T (fits/s): " + ", ".join(
        f"N_T={k}: numpy {rates[('numpy', k)]:,.0f}, pykoop {rates[('pykoop', k)]:,.0f}" for k in n_ts))
    kernel_rate = results["kernel (ridge>0)"][0] / results["kernel (ridge>0)"][1]
    pinv_rate = results["pinv (ridge=0)"][0] / results["pinv (ridge=0)"][1]
    print()
    print("targets (>= 300x both loops, > 1e6 window-fits/s):")
    for label, rate in (("kernel", kernel_rate), ("pinv", pinv_rate)):
        ok = rate >= 300 * max(np_rate, pk_rate) and rate > 1e6
        print(f"  {label:<6}: {rate:,.0f} fits/s, {rate / np_rate:.0f}x numpy, {rate / pk_rate:.0f}x pykoop -> "
              f"{'MET' if ok else 'NOT MET'}")
    print(f"devices: {jax.devices()}")


if __name__ == "__main__":
    main()
