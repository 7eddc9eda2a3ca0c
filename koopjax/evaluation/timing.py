"""Training time per time step (paper Table II): one window refit of each method, jitted.

For every method and ``N_T`` the estimator's ``fit`` is compiled once for a window of
capacity ``N_T`` and then timed on the windows of a trajectory, one call per step, as an
online controller would call it (``block_until_ready`` after each call, so dispatch and
synchronisation are included). The median over steps and repeats is reported, beside the
per-step time of the whole jitted online loop (one ``lax.scan`` over the trajectory, refit and
predict every step, divided by its length), which is what a batch evaluation pays.

Not jittable: measures wall-clock time.
"""

from __future__ import annotations

import os
import platform
import time
from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

TABLE_II_METHODS = ("acd_edmd", "sindy", "lstm")
_PAPER_KEYS = {"acd_edmd": "ACD-EDMD", "sindy": "SINDy", "lstm": "LSTM"}


class TimingRow(NamedTuple):
    """Attributes: method; n_t; fit_s: median seconds per jitted refit call; loop_s: seconds per
    step of the jitted online loop; calls: timed calls."""

    method: str
    n_t: int
    fit_s: float
    loop_s: float
    calls: int


def machine_description() -> str:
    """A one-line description of the machine and JAX backend."""
    cpu = platform.processor() or platform.machine()
    return (f"{cpu}, {os.cpu_count()} CPU cores, {platform.system()}; jax {jax.__version__} on "
            f"{jax.devices()[0].platform} ({len(jax.devices())} device(s))")


def _estimator(method: str, n: int, m: int, lstm_steps: int, state_bounds, input_bounds):
    from koopjax.evaluation.designs import Design, build_design

    design = {"acd_edmd": Design("acd_edmd", "gripper"), "sindy": Design("sindy"),
              "lstm": Design("lstm", num_steps=lstm_steps)}[method]
    return build_design(design, n, m, state_bounds=state_bounds, input_bounds=input_bounds, kernel=False).static


def training_time_per_step(X, U, *, methods: Sequence[str] = TABLE_II_METHODS, n_t: Sequence[int] = (3, 5, 10),
                           repeats: int = 3, lstm_steps: int = 100, input_bounds=(0.20, 0.35),
                           progress_fn=None) -> list[TimingRow]:
    """Times one online refit per step for each method and ``N_T`` on a trajectory.

    Args:
      X: ``(T + 1, n)`` states (mm); U: ``(T, m)`` inputs.
      methods: among ``"acd_edmd"`` (paper dictionary, exact pseudo-inverse), ``"sindy"``,
        ``"lstm"``.
      n_t: window lengths.
      repeats: passes over the trajectory's windows (median over all calls).
      lstm_steps: Adam steps per LSTM refit.

    Returns:
      One :class:`TimingRow` per method and ``N_T``.
    """
    from koopjax.online.loop import _online_jit
    from koopjax.online.windows import pair_arrays, sliding_window

    X = jnp.asarray(X, jnp.float32)
    U = jnp.asarray(U, jnp.float32)
    T, n, m = U.shape[0], X.shape[1], U.shape[1]
    Xh = np.asarray(X)
    bounds = (np.nanmin(Xh, 0) - 1.0, np.nanmax(Xh, 0) + 1.0)
    rows = []
    for method in methods:
        for k in n_t:
            est = _estimator(method, n, m, lstm_steps, bounds, input_bounds)
            pairs = pair_arrays(X, U, k)
            windows = [sliding_window(pairs, t, k, k) for t in range(k, T)]
            params = est.init(windows[0])
            fit = jax.jit(est.fit)
            jax.block_until_ready(fit(params, windows[0]))  # compile
            times = []
            for _ in range(repeats):
                for w in windows:
                    t0 = time.perf_counter()
                    params = fit(params, w)
                    jax.block_until_ready(params)
                    times.append(time.perf_counter() - t0)
            nts = jnp.array([k], jnp.int32)
            p0 = est.init(windows[0])
            route = "scan"
            jax.block_until_ready(_online_jit(est.fit, est.predict, X, U, nts, p0, k, route))
            loop = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                jax.block_until_ready(_online_jit(est.fit, est.predict, X, U, nts, p0, k, route))
                loop.append((time.perf_counter() - t0) / T)
            rows.append(TimingRow(method, int(k), float(np.median(times)), float(min(loop)), len(times)))
            if progress_fn is not None:
                progress_fn(method, int(k))
    return rows


def timing_markdown(rows: Sequence[TimingRow], paper: dict | None = None) -> str:
    """Table II layout: methods as rows, ``N_T`` as columns; ours (refit call, loop step) and the paper's."""
    n_ts = sorted({r.n_t for r in rows})
    head = ["method"] + [f"N_T = {k}: ours refit / loop step" for k in n_ts]
    if paper:
        head += [f"paper N_T = {k}" for k in paper.get("N_T", [])]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for method in dict.fromkeys(r.method for r in rows):
        cells = [_PAPER_KEYS.get(method, method)]
        for k in n_ts:
            r = next((r for r in rows if r.method == method and r.n_t == k), None)
            cells.append("n/a" if r is None else f"{_ms(r.fit_s)} / {_ms(r.loop_s)}")
        if paper:
            cells += [_ms(v) for v in paper.get(_PAPER_KEYS.get(method, method), [None] * len(paper.get("N_T", [])))]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _ms(seconds) -> str:
    if seconds is None:
        return "n/a"
    ms = 1e3 * float(seconds)
    return f"{ms:.3g} ms" if ms >= 0.1 else f"{ms * 1e3:.3g} µs"
