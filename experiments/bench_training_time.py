"""Benchmark (paper Table II analogue): training time per time step, ACD-EDMD vs SINDy vs LSTM.

For N_T = 3, 5, 10, on one synthetic gripper trajectory (``koopjax.plants.synthetic``: 9 tip
coordinates in mm, 2 duty cycles in [0.2, 0.35], 0.05 mm noise), side by side in the same run:

* **per step**: one jitted ``fit + predict`` call on one window, called from Python and
  waited for (``block_until_ready``); median over the trajectory's windows;
* **vmapped**: the same call ``vmap``-ed over all windows of the trajectory, time per window;
* **pysindy**: ``pysindy.DiscreteSINDy`` with the same library and scikit-learn's ``Lasso``
  (same ``alpha``, ``standardize="none"`` equivalent) refit per window, both as pysindy wraps
  it (``WrappedOptimizer``, one Lasso per state) and with the multi-target ``Lasso`` directly;
* one-step online MSE (mm²) of each method through ``koopjax.online_predictions``;
* the paper's Table II figures beside ours, read from ``../shared/paper_reference.json``.
  Theirs were measured with MATLAB R2020a on the authors' machine; ours on whatever runs this.

Then three side studies: the LSTM's warm start (accuracy and time, cold vs warm at two
iteration counts), SINDy's warm start, and the LASSO solvers' accuracy (ADMM and FISTA at
several iteration counts, and scikit-learn's ``Lasso`` at its default tolerance, all against
a converged solve of the same problems) — the study behind our default of 60 ADMM iterations.

By default the process runs in the real-time shell's runtime
(:func:`koopjax.runtime.low_latency`: pinned to one core, synchronous dispatch), pysindy
included, since per-step latency is what a control loop pays; ``--runtime default`` measures
JAX's default runtime (both cores, asynchronous dispatch) instead.

Usage::

    PYTHONPATH=. python experiments/bench_training_time.py [--steps 120] [--pysindy-windows 20]
        [--runtime {low-latency,default}]

Not a test: wall-clock numbers depend on the machine and its load.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from koopjax.models import library_size, lstm_estimator, persistence_estimator, sindy_estimator
from koopjax.models.library import sindy_library
from koopjax.models.sindy import DEFAULT_ITERS, fit_sindy, lasso_objective
from koopjax.online import online_predictions
from koopjax.online.windows import pair_arrays, sliding_window
from koopjax.plants.synthetic import synthetic_gripper_trajectory

N_TS = (3, 5, 10)
SINDY_ALPHA = 1e-2


def gripper_like(T: int, seed: int = 0, noise_mm: float = 0.05):
    """The project's synthetic gripper trajectory (9 tips in mm, 2 duties), inputs held 3 steps."""
    return synthetic_gripper_trajectory(np.random.default_rng(seed), T, noise_mm=noise_mm, hold=3)


def paper_table():
    """Paper Table II from ``../shared/paper_reference.json`` (None if not found)."""
    root = Path(__file__).resolve().parents[1]
    for path in (root / ".." / "shared" / "paper_reference.json",
                 Path("/work/shared/paper_reference.json")):
        if path.exists():
            return json.loads(path.read_text())["table_II_training_time_per_step_s"]
    return None


def windows_of(X, U, n_t):
    """All full windows of the trajectory (capacity ``n_t``) and the ``(x_t, u_t)`` after each."""
    pairs = pair_arrays(jnp.asarray(X), jnp.asarray(U), n_t)
    ts = np.arange(n_t, U.shape[0])
    W = jax.vmap(lambda t: sliding_window(pairs, t, n_t, n_t))(jnp.asarray(ts))
    return W, jnp.asarray(X[ts]), jnp.asarray(U[ts]), ts


def time_estimator(est, W, x, u, max_calls=60):
    """Jitted fit+predict from Python: median wall time per call, vmapped wall time per window,
    and median process CPU time per call (less sensitive to other processes on a shared box)."""
    p0 = est.init(jax.tree.map(lambda a: a[0], W))

    @jax.jit
    def step(params, window, x_t, u_t):
        params = est.fit(params, window)
        return params, est.predict(params, x_t, u_t)

    k = min(max_calls, x.shape[0])
    # inputs are sliced before timing: an eager x[i] costs tens of µs of op dispatch, which is
    # the benchmark's own overhead, not the method's
    singles = jax.block_until_ready(
        [jax.tree.map(lambda a, i=i: a[i], (W, x, u)) for i in range(k)])
    jax.block_until_ready(step(p0, *singles[0]))
    times, cpu = [], []
    for i in range(k):
        t0, c0 = time.perf_counter(), time.process_time()
        jax.block_until_ready(step(p0, *singles[i]))
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    batched = jax.jit(jax.vmap(step, (None, 0, 0, 0)))
    jax.block_until_ready(batched(p0, W, x, u))
    best = np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        jax.block_until_ready(batched(p0, W, x, u))
        best = min(best, time.perf_counter() - t0)
    return float(np.median(times)), best / x.shape[0], float(np.median(cpu))


def time_pysindy(X, U, n_t, ts, wrapped: bool, alpha=SINDY_ALPHA):
    """Median wall and process-CPU time per window of pysindy ``DiscreteSINDy`` + Lasso fit and
    one prediction."""
    import pysindy as ps
    from sklearn.linear_model import Lasso

    times, cpu = [], []
    for t in ts:
        lib = ps.PolynomialLibrary(degree=2, include_interaction=False) + ps.FourierLibrary()
        lasso = Lasso(alpha=alpha, fit_intercept=False)
        opt = ps.optimizers.WrappedOptimizer(lasso, unbias=False) if wrapped else lasso
        t0, c0 = time.perf_counter(), time.process_time()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model = ps.DiscreteSINDy(optimizer=opt, feature_library=lib)
            model.fit(X[t - n_t:t], t=1.0, x_next=X[t - n_t + 1:t + 1], u=U[t - n_t:t])
            model.predict(X[t:t + 1], u=U[t:t + 1])
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return float(np.median(times)), float(np.median(cpu))


def online_mse(est, X, U, n_t):
    P = np.asarray(online_predictions(est, X, U, n_t))
    err = (P[1:] - X[1:]) ** 2
    return float(np.nanmean(err))


def edmd_or_none():
    """The ACD-EDMD estimator with the paper's 29-term gripper dictionary, if the core has it."""
    try:
        from koopjax.dictionaries import gripper_dictionary
        from koopjax.estimators.edmd import edmd_estimator
    except ImportError:  # core not merged: the row is reported as missing
        return None
    return edmd_estimator(gripper_dictionary().with_bounds((-100, 100), (0.2, 0.35)))


def fmt_ms(s):
    return "—" if s is None else (f"{s * 1e3:8.3f} ms" if s >= 1e-4 else f"{s * 1e6:7.1f} µs")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=120, help="trajectory length T")
    ap.add_argument("--pysindy-windows", type=int, default=20, help="windows timed for pysindy")
    ap.add_argument("--calls", type=int, default=60, help="windows timed per jitted method")
    ap.add_argument("--skip-studies", action="store_true", help="only the main table")
    ap.add_argument("--studies-only", action="store_true", help="only the side studies")
    ap.add_argument("--runtime", choices=("low-latency", "default"), default="low-latency",
                    help="JAX runtime for the whole run (see koopjax.runtime)")
    args = ap.parse_args()
    if args.runtime == "low-latency":
        from koopjax.runtime import low_latency
        runtime_note = low_latency().note
    else:
        runtime_note = "JAX default runtime (all cores, asynchronous dispatch)"

    X, U = gripper_like(args.steps, seed=0)
    X32, U32 = X.astype(np.float32), U.astype(np.float32)
    if args.studies_only:
        warm_start_study(X32, U32)
        print()
        sindy_warm_study(X32, U32)
        print()
        solver_gap_study(X, U)
        return
    paper = paper_table()
    methods = {"ACD-EDMD": edmd_or_none(),
               "SINDy (ours)": sindy_estimator(alpha=SINDY_ALPHA),
               "LSTM (ours)": lstm_estimator(),
               "persistence": persistence_estimator()}
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"jax {jax.__version__} on {jax.devices()[0].platform}, float32; shared machine, "
          "timings under contention")
    print(f"runtime: {runtime_note}")
    print(f"data: koopjax.plants.synthetic trajectory (noise 0.05 mm, inputs held 3 steps), T = {args.steps} steps, 9 states (mm), "
          f"2 inputs; SINDy library p = {library_size(9, 2)}, alpha = {SINDY_ALPHA}, "
          f"ADMM {DEFAULT_ITERS['admm']} iterations; LSTM 20 hidden, 50 Adam steps per window, "
          "cold start")
    if methods["ACD-EDMD"] is None:
        print("ACD-EDMD: PLACEHOLDER — koopjax.estimators.edmd not available in this checkout")
    print()

    rows = []
    for n_t in N_TS:
        W, x, u, ts = windows_of(X32, U32, n_t)
        row = {"N_T": n_t}
        for name, est in methods.items():
            if est is None:
                row[name] = (None, None, None, None)
                continue
            single, per_window, cpu = time_estimator(est, W, x, u, args.calls)
            row[name] = (single, per_window, online_mse(est, X32, U32, n_t), cpu)
        sel = ts[: args.pysindy_windows]
        row["pysindy wrapped"] = time_pysindy(X, U, n_t, sel, wrapped=True)
        row["pysindy multi"] = time_pysindy(X, U, n_t, sel, wrapped=False)
        rows.append(row)

    print("Training time per step: wall time of one jitted fit+predict call on one window "
          "(median) / vmapped wall time per window / process CPU time per call (median); "
          "pysindy cells: wall / CPU time per window (median)")
    header = (f"{'N_T':>3} | {'ACD-EDMD':>32} | {'SINDy (ours)':>32} | {'LSTM (ours)':>32} | "
              f"{'pysindy+Lasso':>22} | {'pysindy multi-Lasso':>22}")
    print(header)
    print("-" * len(header))
    for row in rows:
        cells = []
        for name in ("ACD-EDMD", "SINDy (ours)", "LSTM (ours)"):
            s, v, _, c = row[name]
            cells.append("placeholder" if s is None else
                         f"{fmt_ms(s)} /{fmt_ms(v)} /{fmt_ms(c)}")
        ps_cells = [f"{fmt_ms(row[k][0])} /{fmt_ms(row[k][1])}"
                    for k in ("pysindy wrapped", "pysindy multi")]
        print(f"{row['N_T']:>3} | {cells[0]:>32} | {cells[1]:>32} | {cells[2]:>32} | "
              f"{ps_cells[0]:>22} | {ps_cells[1]:>22}")
    if paper is not None:
        print("paper Table II (MATLAB R2020a, the authors' machine): " + "; ".join(
            f"N_T={nt}: ACD-EDMD {fmt_ms(paper['ACD-EDMD'][k]).strip()}, SINDy "
            f"{fmt_ms(paper['SINDy'][k]).strip()}, LSTM {fmt_ms(paper['LSTM'][k]).strip()}"
            for k, nt in enumerate(paper["N_T"])))
    else:
        print("paper Table II: ../shared/paper_reference.json not found")
    print()
    print("Targets (measured in this run; wall time, CPU time in brackets):")
    for k, row in enumerate(rows):
        s_single, s_vmap, _, s_cpu = row["SINDy (ours)"]
        l_single, l_cpu = row["LSTM (ours)"][0], row["LSTM (ours)"][3]
        psw, psc = row["pysindy wrapped"]
        best_ps = min(row["pysindy wrapped"][0], row["pysindy multi"][0])
        line = (f"  N_T={row['N_T']:>2}: pysindy(wrapped)/ours SINDy = "
                f"{psw / s_single:5.0f}× per call [{psc / s_cpu:5.0f}×], "
                f"{psw / s_vmap:6.0f}× vmapped; fastest pysindy/ours = "
                f"{best_ps / s_single:4.0f}× per call; LSTM per step "
                f"{l_single * 1e3:.2f} ms [{l_cpu * 1e3:.2f}] (target < 10 ms)")
        e_single = row["ACD-EDMD"][0]
        if e_single is not None and paper is not None:
            line += (f"; ACD-EDMD = paper LSTM / {paper['LSTM'][k] / e_single:,.0f} "
                     "(target > 1000)")
        print(line)
    print()
    print("One-step online MSE (mm², synthetic data; via koopjax.online_predictions)")
    print(f"{'N_T':>3} | " + " | ".join(f"{m:>12}" for m in methods))
    for row in rows:
        print(f"{row['N_T']:>3} | " + " | ".join(
            "—".rjust(12) if row[m][2] is None else f"{row[m][2]:12.4g}" for m in methods))
    print("paper's figures: MATLAB R2020a on the authors' machine, real gripper data — "
          "absolute times are not comparable, ratios are indicative only.")

    if args.skip_studies:
        return
    print()
    warm_start_study(X32, U32)
    print()
    sindy_warm_study(X32, U32)
    print()
    solver_gap_study(X, U)


def warm_start_study(X, U):
    """LSTM cold vs warm start: per-step time and one-step online MSE at two step counts."""
    print("LSTM warm start (online scan carries the previous window's weights)")
    print(f"{'N_T':>3} | {'Adam steps':>10} | {'cold ms/step':>12} | {'warm ms/step':>12} | "
          f"{'cold MSE':>10} | {'warm MSE':>10}")
    for n_t in (5, 10):
        W, x, u, _ = windows_of(X, U, n_t)
        for steps in (25, 50, 100):
            out = []
            for warm in (False, True):
                est = lstm_estimator(num_steps=steps, warm_start=warm)
                single, _, _ = time_estimator(est, W, x, u, max_calls=30)
                out.append((single, online_mse(est, X, U, n_t)))
            print(f"{n_t:>3} | {steps:>10} | {out[0][0] * 1e3:12.2f} | {out[1][0] * 1e3:12.2f} | "
                  f"{out[0][1]:10.4g} | {out[1][1]:10.4g}")


def sindy_warm_study(X, U):
    """SINDy ADMM from zeros (60 it.) vs warm-started from the previous window (fewer it.)."""
    print("SINDy warm start (ADMM starts from the previous window's coefficients)")
    print(f"{'N_T':>3} | {'setting':>16} | {'ms/step':>8} | {'online MSE':>10}")
    for n_t in N_TS:
        W, x, u, _ = windows_of(X, U, n_t)
        for warm, iters in ((False, 60), (True, 20), (True, 40)):
            est = sindy_estimator(alpha=SINDY_ALPHA, num_iters=iters, warm_start=warm)
            single, _, _ = time_estimator(est, W, x, u, max_calls=40)
            label = f"{'warm' if warm else 'cold'} {iters} it"
            print(f"{n_t:>3} | {label:>16} | {single * 1e3:8.3f} | "
                  f"{online_mse(est, X, U, n_t):10.4g}")


def solver_gap_study(X, U):
    """Relative LASSO objective gap of ADMM, FISTA and scikit-learn's ``Lasso`` (default
    ``tol``, the accuracy pysindy gets) to a converged solve of the same windows (float64)."""
    from sklearn.linear_model import Lasso

    prev = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    try:
        print(f"SINDy LASSO accuracy (alpha = {SINDY_ALPHA}, standardize='scale', float64, 40 "
              "windows per N_T): median / max relative objective gap to a 20000-iteration "
              "ADMM solve")
        def fit(Theta, Y, w, solver, num_iters):
            one = lambda th, y: fit_sindy(th, y, w, alpha=SINDY_ALPHA, solver=solver,
                                          num_iters=num_iters)
            return jax.jit(jax.vmap(one))(Theta, Y)

        settings = [("admm", 20), ("admm", 40), ("admm", 60), ("admm", 100),
                    ("fista", 60), ("fista", 300), ("fista", 1000)]
        for n_t in N_TS:
            ts = range(n_t, min(U.shape[0], n_t + 40))
            Theta = jnp.stack([sindy_library(jnp.asarray(X[t - n_t:t]), jnp.asarray(U[t - n_t:t]))
                               for t in ts])
            Y = jnp.stack([jnp.asarray(X[t - n_t + 1:t + 1]) for t in ts])
            w = jnp.ones(n_t)
            objective = jax.vmap(_raw_objective)
            f_ref = objective(Theta, Y, fit(Theta, Y, w, "admm", 20000))
            cells = []
            for solver, k in settings:
                gap = (objective(Theta, Y, fit(Theta, Y, w, solver, k)) - f_ref) / f_ref
                cells.append(f"{solver} {k}: {float(jnp.median(gap)):.1e}/{float(gap.max()):.1e}")
            gaps = []
            for i in range(Theta.shape[0]):
                F, Yc, scale, varies = _scaled_problem(Theta[i], Y[i])
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    coef = Lasso(alpha=SINDY_ALPHA, fit_intercept=False).fit(F, Yc).coef_.T
                Xi = np.zeros((Theta.shape[2], Y.shape[2]))
                Xi[varies] = coef[varies] / scale[varies, None]
                gaps.append((float(_raw_objective(Theta[i], Y[i], jnp.asarray(Xi))) - float(f_ref[i]))
                            / float(f_ref[i]))
            cells.append(f"sklearn Lasso: {np.median(gaps):.1e}/{np.max(gaps):.1e}")
            print(f"  N_T={n_t:>2}: " + ", ".join(cells))
    finally:
        jax.config.update("jax_enable_x64", prev)


def _scaled_problem(Theta, Y):
    """The 'scale'-mode features and centred targets of one window, in NumPy."""
    from koopjax.models._weighted import normalized_weights, weighted_moments

    wn = normalized_weights(jnp.ones(Theta.shape[0]))
    mu, sd, varies = weighted_moments(Theta, wn)
    varies = np.asarray(varies.at[0].set(False))
    scale = np.where(varies, np.asarray(sd), 1.0)
    F = (np.asarray(Theta) - np.asarray(mu)) * (varies / scale)
    return F, np.asarray(Y) - np.asarray(Y).mean(0), scale, varies


def _raw_objective(Theta, Y, Xi):
    """The 'scale'-mode LASSO objective evaluated from raw-feature coefficients."""
    from koopjax.models._weighted import normalized_weights, weighted_moments

    wn = normalized_weights(jnp.ones(Theta.shape[0]))
    mu, sd, varies = weighted_moments(Theta, wn)
    varies = varies.at[0].set(False)
    scale = jnp.where(varies, sd, 1.0)
    F = (Theta - mu) * (varies / scale)
    Xi_s = Xi * scale[:, None] * varies[:, None]
    return lasso_objective(F, Y - wn @ Y, wn, Xi_s, SINDY_ALPHA)


if __name__ == "__main__":
    main()
