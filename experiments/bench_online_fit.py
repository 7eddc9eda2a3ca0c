"""Benchmark: per-step time of the jitted online ACD-EDMD loop vs a NumPy float64 loop.

Prints, for N_T = 3, 5, 10 and the paper's 29-term gripper dictionary:

* per-step time of the jitted ``lax.scan`` online loop (refit + one-step prediction),
* per-step time of a NumPy float64 loop doing the same fits (``pinv(G) @ A`` per window),
* the same for the sliding-window kernel route (``method="kernel"``, ridge > 0),
* vmapped throughput in window-fits per second over many trajectories, for the exact
  pseudo-inverse route (``solver="dual"``, eigh per window) and the kernel route;

and first, the per-call cost of the public API (issue 14 §2): a whole
``koopjax.online_predictions`` call on one trajectory of 60 and of 200 steps, exact route
(ridge = 0: ``method="scan"``, ``"vmap"`` and the default ``"auto"``, which is the kernel route's
LAPACK-free pseudo-inverse here), host-side checks included, against the NumPy
float64 per-window ``pinv`` loop on the same trajectory, side by side; and one batched call on
``B`` equal-length trials ``(B, T + 1, n)`` per trial.

Usage::

    python experiments/bench_online_fit.py [--steps 200] [--trials 256] [--repeats 5] [--calls-only]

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
from koopjax.plants.synthetic import synthetic_gripper_trajectory
from koopjax.estimators.numpy_reference import gripper_lift, online_predictions_numpy
from koopjax.online.kernel import kernel_online_predictions
from koopjax.online.loop import _online_jit
from koopjax.online.windows import pair_arrays, sliding_window


RIDGE = 1e-4  # Tikhonov weight of the kernel route (relative to the mean squared residual)


def trajectory(rng, T):
    return synthetic_gripper_trajectory(rng, T, noise_mm=0.05)


def best_time(fn, repeats):
    fn()  # compile / warm up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def per_call_table(d, n_t: int, repeats: int, batch: int):
    """Whole-call API time vs the NumPy float64 loop on 60- and 200-step trajectories."""
    shift, scale = np.asarray(d.params["shift"]), np.asarray(d.params["scale"])
    print(f"Per call, exact route (ridge = 0), N_T = {n_t}: koopjax.online_predictions (float32, checks "
          f"included) vs NumPy float64 pinv loop; best of {repeats}")
    head = (f"{'T':>4} | {'numpy call':>10} | {'scan call':>9} | {'vmap call':>9} | {'auto call':>9} | "
            f"{'numpy/scan':>10} | {'numpy/vmap':>10} | {'numpy/auto':>10} | {'batch/trial':>11} | {'numpy/batch':>11}")
    print(head)
    print("-" * len(head))
    for T in (60, 200):
        X, U = trajectory(np.random.default_rng(T), T)
        X32, U32 = X.astype(np.float32), U.astype(np.float32)
        t_np = best_time(lambda: online_predictions_numpy(gripper_lift, X, U, n_t, rcond=1e-12, shift=shift,
                                                          scale=scale), max(1, repeats // 2))
        call = lambda x, u, **kw: kj.online_predictions(d, x, u, n_t, **kw).block_until_ready()  # noqa: E731
        t_scan = best_time(lambda: call(X32, U32, method="scan"), repeats)
        t_vmap = best_time(lambda: call(X32, U32, method="vmap"), repeats)
        t_auto = best_time(lambda: call(X32, U32), repeats)
        Xb = np.stack([trajectory(np.random.default_rng(T + s), T)[0] for s in range(batch)]).astype(np.float32)
        Ub = np.stack([trajectory(np.random.default_rng(T + s), T)[1] for s in range(batch)]).astype(np.float32)
        t_batch = best_time(lambda: call(Xb, Ub), repeats) / batch
        print(f"{T:>4} | {t_np * 1e3:>7.2f} ms | {t_scan * 1e3:>6.3f} ms | {t_vmap * 1e3:>6.3f} ms | "
              f"{t_auto * 1e3:>6.3f} ms | {t_np / t_scan:>9.0f}× | {t_np / t_vmap:>9.0f}× | {t_np / t_auto:>9.0f}× | "
              f"{t_batch * 1e3:>8.3f} ms | {t_np / t_batch:>10.0f}×",
              flush=True)
    print("(per-step ratios equal the per-call ratios: both sides evaluate the same T steps. scan: lax.scan with "
          "LAPACK eigh per window; vmap: all windows at once, LAPACK eigh per window; auto: the default, the "
          "kernel route with its LAPACK-free pseudo-inverse; batch/trial: one auto call on "
          f"{batch} trials, per trial)")
    print()


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--trials", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--numpy-steps", type=int, default=60)
    ap.add_argument("--batch", type=int, default=16, help="equal-length trials in one batched API call")
    ap.add_argument("--calls-only", action="store_true", help="only the per-call table")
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
    per_call_table(d, 5, args.repeats, args.batch)
    if args.calls_only:
        return
    header = (f"{'N_T':>4} | {'scan pinv /step':>15} | {'kernel /step':>12} | {'API /step':>10} | "
              f"{'numpy /step':>11} | {'numpy/scan':>10} | {'numpy/kernel':>12} | "
              f"{'vmap pinv fits/s':>16} | {'kernel fits/s':>14}")
    print(header)
    print("-" * len(header))
    Xb = np.stack([trajectory(np.random.default_rng(s), args.steps)[0] for s in range(args.trials)]).astype(np.float32)
    Ub = np.stack([trajectory(np.random.default_rng(s), args.steps)[1] for s in range(args.trials)]).astype(np.float32)
    xj, uj = jnp.asarray(X32), jnp.asarray(U32)
    for n_t in (3, 5, 10):
        nts = jnp.array([n_t], jnp.int32)
        est = kj.edmd_estimator(d, solver="dual")
        p0 = est.init(sliding_window(pair_arrays(xj, uj, n_t), 0, n_t, n_t))
        scan_step = best_time(lambda: _online_jit(est.fit, est.predict, xj, uj, nts, p0, n_t, "scan")
                              .block_until_ready(), args.repeats) / args.steps
        kernel = jax.jit(lambda x, u: kernel_online_predictions(d, x, u, n_t, capacity=n_t, ridge=RIDGE))
        kernel_step = best_time(lambda: kernel(xj, uj).block_until_ready(), args.repeats) / args.steps
        api_step = best_time(lambda: kj.online_predictions(d, X32, U32, n_t, ridge=RIDGE, method="kernel")
                             .block_until_ready(), args.repeats) / args.steps
        Xs, Us = X[: args.numpy_steps + 1], U[: args.numpy_steps]
        t0 = time.perf_counter()
        online_predictions_numpy(gripper_lift, Xs, Us, n_t, rcond=1e-12, shift=shift, scale=scale)
        np_step = (time.perf_counter() - t0) / (args.numpy_steps - n_t)
        run_pinv = jax.jit(jax.vmap(lambda x, u: _online_jit(est.fit, est.predict, x, u, nts, p0, n_t, "vmap")))
        pinv_rate = args.trials * args.steps / best_time(lambda: run_pinv(Xb, Ub).block_until_ready(), 2)
        run_kernel = jax.jit(jax.vmap(lambda x, u: kernel_online_predictions(d, x, u, n_t, capacity=n_t, ridge=RIDGE)))
        kernel_rate = args.trials * args.steps / best_time(lambda: run_kernel(Xb, Ub).block_until_ready(),
                                                           args.repeats)
        print(f"{n_t:>4} | {scan_step * 1e6:>12.2f} µs | {kernel_step * 1e6:>9.2f} µs | {api_step * 1e6:>7.1f} µs | "
              f"{np_step * 1e6:>8.1f} µs | {np_step / scan_step:>9.0f}× | {np_step / kernel_step:>11.0f}× | "
              f"{pinv_rate:>16,.0f} | {kernel_rate:>14,.0f}")
    print()
    print("scan pinv /step: the jitted lax.scan core (exact pseudo-inverse, eigh per window) over the "
          "trajectory, divided by its length. kernel /step: the sliding-window dual route "
          f"(koopjax.online.kernel, ridge {RIDGE:g}) for the same trajectory. API /step: "
          "koopjax.online_predictions(method='kernel') including host-side checks. numpy /step: "
          "pinv(G) @ A per window in float64. fits/s: one window refit + prediction, vmapped over "
          "the batch of trajectories.")


if __name__ == "__main__":
    main()
