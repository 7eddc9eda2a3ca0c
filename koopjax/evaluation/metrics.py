"""MSE tables from a :class:`~koopjax.evaluation.sweep.SweepResult` (paper Table I layout).

The paper's error is, per trial, ``MSE = 1/(L - N_T) Σ_{t=N_T}^{L} (ξ^p_t - ξ^t_t)²`` per
coordinate, over the steps that have a prediction. Here it is computed per trial on the rows
actually evaluated (rows with a NaN prediction or truth are skipped and counted), then
summarised over trials by the mean and the 1-σ spread (population standard deviation), as
in the paper's error-bar figure. Table I groups the nine coordinates per finger:
``finger i: [MSE(x_i), MSE(y_i), MSE(z_i)]``.

Not jittable: NumPy post-processing on the host.
"""

from __future__ import annotations

import re
from typing import NamedTuple, Sequence

import numpy as np


def trial_mse(sse, count):
    """Per-trial MSE ``sse / count`` with NaN where nothing was evaluated.

    Args:
      sse: ``(..., n)`` summed squared errors; count: ``(...)`` rows evaluated.

    Returns:
      ``(..., n)`` MSE (units of the state squared, mm²).
    """
    sse = np.asarray(sse, float)
    count = np.asarray(count, float)[..., None]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, sse / np.where(count > 0, count, 1.0), np.nan)


def mean_std(values, axis: int):
    """Mean and population standard deviation over ``axis``, ignoring NaN (trials without rows)."""
    values = np.asarray(values, float)
    valid = np.isfinite(values)
    n = valid.sum(axis=axis)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(valid, values, 0.0).sum(axis=axis) / np.where(n > 0, n, 1)
        dev = np.where(valid, values - np.expand_dims(mean, axis), 0.0)
        std = np.sqrt((dev ** 2).sum(axis=axis) / np.where(n > 0, n, 1))
    mean = np.where(n > 0, mean, np.nan)
    std = np.where(n > 0, std, np.nan)
    return mean, std


def finger_groups(state_names: Sequence[str]) -> list[tuple[str, list[int]]]:
    """Groups state columns by finger: ``x1, y1, z1`` -> ``("finger1", [0, 1, 2])``.

    Names ending in a number are grouped by that number (in order of appearance); any other
    column is its own group.
    """
    groups: dict = {}
    for i, name in enumerate(state_names):
        m = re.fullmatch(r"[A-Za-z_]+?(\d+)", name)
        key = f"finger{m.group(1)}" if m else name
        groups.setdefault(key, []).append(i)
    return list(groups.items())


class SummaryRow(NamedTuple):
    """One row of a results table.

    Attributes:
      design: design label; method: method as the paper names it; design_index: index into
        the sweep's designs.
      n_t: window length (0 for offline).
      mean: ``(n,)`` MSE per coordinate, mean over trials (mm²).
      std: ``(n,)`` 1-σ spread over trials.
      overall: mean of ``mean`` over coordinates (the selection score).
      trials: trials with at least one evaluated row.
      rows: rows evaluated in total; skipped: rows skipped (NaN) in total.
      rollout: ``(H,)`` mean-over-coordinates MSE of the ``h``-step rollout, or None.
    """

    design: str
    method: str
    design_index: int
    n_t: int
    mean: np.ndarray
    std: np.ndarray
    overall: float
    trials: int
    rows: int
    skipped: int
    rollout: np.ndarray | None


def summarize(result, trials: Sequence[int] | None = None) -> list[SummaryRow]:
    """Mean and 1-σ over trials for every (design, ``N_T``) of a sweep.

    Args:
      result: a :class:`~koopjax.evaluation.sweep.SweepResult`.
      trials: indices of the trials to summarise (default all), e.g. held-out trials.

    Returns:
      One :class:`SummaryRow` per design and ``N_T``, designs outer.
    """
    idx = np.arange(len(result.trials)) if trials is None else np.asarray(list(trials), int)
    mse = trial_mse(result.sse[:, :, idx], result.count[:, :, idx])          # (D, K, b, n)
    mean, std = mean_std(mse, axis=2)
    rows = []
    for d, design in enumerate(result.designs):
        for k, nt in enumerate(result.n_t):
            roll = None
            if result.rollout_sse is not None:
                r_mse = trial_mse(result.rollout_sse[d, k][idx].sum(0), result.rollout_count[d, k][idx].sum(0))
                roll = np.nanmean(r_mse, axis=-1)
            with np.errstate(invalid="ignore"):
                overall = float(np.nanmean(mean[d, k])) if np.isfinite(mean[d, k]).any() else float("nan")
            rows.append(SummaryRow(design.label, design.display_method, d, int(nt), mean[d, k], std[d, k],
                                   overall, int(np.isfinite(mse[d, k]).all(-1).sum()),
                                   int(result.count[d, k, idx].sum()), int(result.skipped[d, k, idx].sum()), roll))
    return rows


def finger_table(row: SummaryRow, state_names: Sequence[str], which: str = "mean") -> dict:
    """``{"finger1": [x, y, z], ...}`` of one row's mean (or ``which="std"``) MSE."""
    values = getattr(row, which)
    return {name: [float(values[i]) for i in idx] for name, idx in finger_groups(state_names)}


def best_row(rows: Sequence[SummaryRow]) -> SummaryRow:
    """The row with the smallest overall MSE (NaN rows never win)."""
    finite = [r for r in rows if np.isfinite(r.overall)]
    if not finite:
        raise ValueError("no row has a finite MSE")
    return min(finite, key=lambda r: r.overall)
