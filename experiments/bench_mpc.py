"""Benchmark: per-step latency of refit + shooting MPC (paper Alg. 1), beside the 500 ms period.

For the paper's setting (29-term gripper dictionary, N_T = 5, H_p = 3, 2 inputs), the
baselines' models and ``adaptive`` (``adaptive_acd_edmd``: the refit anchored to an offline
model, with the grasp config's ``adaptive`` ridge, input structure and MPC constraints), prints per
controller step:

* ``python call``: one jitted ``controller.step`` called from Python and waited for (the
  hardware loop's case: one observation in, one input out), median over many calls;
* ``in scan``: the same step inside one jitted ``lax.scan`` closed loop against a pure
  synthetic plant (the batch case), total time / steps;
* ``refit only`` and ``MPC only`` from Python, to see where the time goes;

``adaptive+unc`` is ``adaptive`` with the MPC's cost on model uncertainty on
(``adaptive.mpc.uncertainty_weight = 1``, :mod:`koopjax.control.uncertainty`; off in the grasp
config), to show what that term costs;

and, as floors, a trivial jitted call's dispatch time and the 500 ms sample period.

Usage::

    python experiments/bench_mpc.py [--steps 200] [--calls 300] [--iterations 40]
        [--runtime {low-latency,default}]

The default runtime is the rig's (``koopjax.runtime.low_latency``: one core, synchronous
dispatch); ``--runtime default`` measures JAX's defaults for comparison.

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

from koopjax.control.controller import online_mpc_controller, run_closed_loop
from koopjax.control.mpc import shift_plan, shooting_mpc
from koopjax.control.references import tracking_weights
from koopjax.dictionaries import gripper_dictionary
from koopjax.estimators.edmd import EDMDParams, edmd_estimator, fit_edmd
from koopjax.online.buffer import buffer_window

N, M = 9, 2
SAMPLE_PERIOD_MS = 500.0


def synthetic_plant(x, u):
    """Three bending tips on two boards (fingers 1, 3 on board 1): a smooth pure stand-in."""
    bend = (x[2::3] + 100.0) / 30.0  # recover bend from z
    drive = jnp.stack([u[0], u[1], u[0]]) * 2.5
    bend = bend + 0.4 * (drive - bend)
    ang = 1.5 * bend
    tips = jnp.stack([40 * jnp.cos(ang), 40 * jnp.sin(ang), -100.0 + 30.0 * bend], axis=1)
    return tips.reshape(-1)


def median_call_ms(fn, calls):
    jax.block_until_ready(fn())  # compile / warm up
    times = []
    for _ in range(calls):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def offline_prior(d, steps=400, seed=0, structure=None):
    """An ACD-EDMD model fitted once on the synthetic plant under random inputs (the adaptive prior)."""
    rng = np.random.default_rng(seed)
    U = rng.uniform(0.2, 0.35, size=(steps, M))
    X = [np.asarray(synthetic_plant(jnp.full(N, -100.0), jnp.full(M, 0.2)))]
    for u in U:
        X.append(np.asarray(synthetic_plant(jnp.asarray(X[-1]), jnp.asarray(u))))
    X = np.asarray(X)
    model = fit_edmd(d, X[:-1], U, X[1:], rcond=1e-6, ridge=1e-6, structure=structure)
    return EDMDParams(jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float32), model._replace(K=None)),
                      jnp.asarray(model.readout, jnp.float32))


def build(name, iterations, horizon, n_t):
    d = gripper_dictionary().with_bounds((-110, 110), (0.2, 0.35))
    initial_params, mpc_kw, unc = None, {}, None
    if name == "ACD-EDMD":
        est = edmd_estimator(d, rcond=1e-6, ridge=1e-6)
    elif name in ("adaptive", "adaptive+unc"):
        # adaptive_acd_edmd as the grasp config sets it: the refit anchored to an offline model
        # and the MPC with the config's adaptive.mpc constraints.
        from koopjax.config import load_config
        from koopjax.control.factory import model_structure

        config = load_config("grasp")
        a, structure = config.adaptive, model_structure(config, "adaptive_acd_edmd")
        initial_params = offline_prior(d, structure=structure)
        est = edmd_estimator(d, rcond=1e-6, ridge=float(a.ridge), prior=initial_params.model, structure=structure)
        mpc_kw = dict(trust_radius=float(a.mpc.trust_radius) or None, rate_limit=float(a.mpc.rate_limit) or None)
        if name == "adaptive+unc":
            from koopjax.control.uncertainty import leverage, leverage_uncertainty

            unc = leverage_uncertainty(float(a.ridge), n_t)
            mpc_kw.update(uncertainty=leverage, uncertainty_weight=1.0)
    elif name == "SINDy":
        from koopjax.models.sindy import sindy_estimator

        est = sindy_estimator(alpha=1e-3)
    else:
        raise ValueError(name)
    q = tracking_weights(N, (2, 5, 8), 1e-2)
    mpc = shooting_mpc(est.predict, horizon=horizon, input_dim=M, state_weights=q, rate_weight=0.1,
                       iterations=iterations, **mpc_kw)
    steps = 400
    z = -100.0 + 25.0 * (1 - np.exp(-np.arange(steps) / 8.0))
    ref = np.zeros((steps, N), np.float32)
    ref[:, 2::3] = z[:, None]
    ctrl = online_mpc_controller(est, mpc, ref, state_dim=N, n_t=n_t, initial_steps=n_t, initial_params=initial_params,
                                 uncertainty=unc)
    return est, mpc, ctrl, unc


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=200, help="closed-loop steps inside the scan")
    ap.add_argument("--calls", type=int, default=300, help="Python calls per median")
    ap.add_argument("--iterations", type=int, default=40, help="MPC optimiser iterations")
    ap.add_argument("--horizon", type=int, default=3)
    ap.add_argument("--n-t", type=int, default=5)
    ap.add_argument("--runtime", choices=("low-latency", "default"), default="low-latency",
                    help="JAX runtime (koopjax.runtime.low_latency is what `koopjax run` uses on the rig)")
    args = ap.parse_args()
    if args.runtime == "low-latency":
        from koopjax.runtime import low_latency
        print(f"runtime: {low_latency().note}")
    else:
        print("runtime: JAX default (all cores, asynchronous dispatch)")
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"jax {jax.__version__} on {jax.devices()[0].platform}; float32; "
          f"N_T = {args.n_t}, H_p = {args.horizon}, {args.iterations} MPC iterations")
    trivial = jax.jit(lambda x: x + 1.0)
    x1 = jnp.ones(N)
    dispatch = median_call_ms(lambda: trivial(x1), args.calls)
    rows = []
    for name in ("ACD-EDMD", "adaptive", "adaptive+unc", "SINDy"):
        est, mpc, ctrl, unc = build(name, args.iterations, args.horizon, args.n_t)
        step = jax.jit(ctrl.step)
        # A state in the MPC phase with a full window: run the loop for a while first.
        s = ctrl.init(jax.random.PRNGKey(0))
        x = synthetic_plant(jnp.full(N, -100.0), jnp.full(M, 0.2))
        for _ in range(2 * args.n_t):
            s, u, _ = step(s, x)
            x = synthetic_plant(x, u)
        py_step = median_call_ms(lambda: step(s, x)[1], args.calls)
        fit = jax.jit(est.fit)
        window = buffer_window(s.buffer, args.n_t)
        py_fit = median_call_ms(lambda: fit(s.params, window), args.calls)
        solve = jax.jit(mpc.solve)
        r = s.reference[1:1 + args.horizon]
        U0 = shift_plan(s.plan)  # outside the timed call: an eager op would add its own dispatch
        aux = None if unc is None else jax.jit(unc.aux)(s.params, window)
        py_mpc = median_call_ms(lambda: solve(s.params, x, r, s.u_last, U0, aux).U, args.calls)
        loop = jax.jit(lambda key, x0: run_closed_loop(ctrl, synthetic_plant, key, x0, args.steps))
        x0 = jnp.full(N, -100.0).at[::3].set(40.0)
        scan_total = median_call_ms(lambda: loop(jax.random.PRNGKey(1), x0)[1], max(5, args.calls // 50))
        rows.append((name, py_step, scan_total / args.steps, py_fit, py_mpc))
    header = (f"{'model':>12} | {'python call':>11} | {'in scan':>9} | {'refit only':>10} | {'MPC only':>9} | "
              f"{'trivial jit call':>16} | {'sample period':>13}")
    print()
    print("per controller step, milliseconds (target < 1 ms per call)")
    print(header)
    print("-" * len(header))
    for name, py_step, in_scan, py_fit, py_mpc in rows:
        print(f"{name:>12} | {py_step:11.3f} | {in_scan:9.3f} | {py_fit:10.3f} | {py_mpc:9.3f} | "
              f"{dispatch:16.4f} | {SAMPLE_PERIOD_MS:13.1f}")


if __name__ == "__main__":
    main()
