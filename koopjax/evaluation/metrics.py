"""MSE tables from a :class:`~koopjax.evaluation.sweep.SweepResult` (paper Table I layout).

The paper's error is, per trial, ``MSE = 1/(L - N_T) Σ_{t=N_T}^{L} (ξ^p_t - ξ^t_t)²`` per
coordinate, over the steps that have a prediction. Here it is computed per trial on the rows
actually evaluated (rows with a NaN prediction or truth are skipped and counted), then
summarised over trials by the mean and the 1-σ spread (population standard deviation), as
in the paper's error-bar figure. Beside that mean of per-trial MSEs, the *pooled* MSE
(all evaluated rows of all trials weighted equally, ``Σ sse / Σ count``) is reported, which
long and short trials do not weight differently. When the states are a gripper's fingertips
(``x1, y1, z1, x2, ...``) Table I groups them per finger,
``finger i: [MSE(x_i), MSE(y_i), MSE(z_i)]``; any other dataset gets one column per state.
Units come from the dataset (``dataset.json`` ``units``): an MSE is in the state's unit squared.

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


def is_gripper_states(state_names: Sequence[str]) -> bool:
    """True when the states are fingertip coordinates ``x1, y1, z1, x2, y2, z2, ...`` in order."""
    names = tuple(state_names)
    if not names or len(names) % 3:
        return False
    return names == tuple(f"{a}{i + 1}" for i in range(len(names) // 3) for a in "xyz")


def finger_groups(state_names: Sequence[str]) -> list[tuple[str, list[int]]]:
    """Column groups of the tables: ``x1, y1, z1`` -> ``("finger1", [0, 1, 2])`` for a gripper.

    Fingertip states (:func:`is_gripper_states`) are grouped per finger; any other dataset
    gets one group per state column, named after it.
    """
    if not is_gripper_states(state_names):
        return [(name, [i]) for i, name in enumerate(state_names)]
    groups: dict = {}
    for i, name in enumerate(state_names):
        groups.setdefault(f"finger{name[1:]}", []).append(i)
    return list(groups.items())


_UNITLESS = ("", "1", "-", "unitless", "dimensionless", "none")


def squared_unit(unit: str | None) -> str:
    """The unit of a squared error: ``"mm"`` -> ``"mm²"``, ``"N m"`` -> ``"(N m)²"``, unitless -> ``"1"``."""
    unit = (unit or "").strip()
    if unit.lower() in _UNITLESS:
        return "1"
    return f"{unit}²" if re.fullmatch(r"[A-Za-zµ°%]+", unit) else f"({unit})²"


def mse_units(state_names: Sequence[str], units: dict | None) -> list[str]:
    """Per state column, the unit of its MSE from the dataset's ``units`` (``"?"`` if not given)."""
    units = dict(units or {})
    return [squared_unit(units[n]) if n in units else "?" for n in state_names]


def common_unit(state_names: Sequence[str], units: dict | None) -> str | None:
    """The MSE unit shared by every state column, or None when they differ (or are unknown)."""
    found = set(mse_units(state_names, units))
    return found.pop() if len(found) == 1 and "?" not in found else None


class SummaryRow(NamedTuple):
    """One row of a results table.

    Attributes:
      design: design label; method: method as the paper names it; design_index: index into
        the sweep's designs.
      n_t: window length (0 for offline).
      mean: ``(n,)`` MSE per coordinate, mean over trials (state unit squared).
      std: ``(n,)`` 1-σ spread over trials.
      overall: mean of ``mean`` over coordinates (the selection score).
      trials: trials with at least one evaluated row.
      rows: rows evaluated in total; skipped: rows skipped (NaN) in total.
      rollout: ``(H,)`` mean-over-coordinates MSE of the ``h``-step rollout, or None.
      pooled: ``(n,)`` pooled MSE per coordinate, ``Σ_trials sse / Σ_trials count``.
      pooled_overall: mean of ``pooled`` over coordinates.
      per_trial: ``{trial name: (n,) MSE}`` of every summarised trial (NaN: nothing evaluated).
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
    pooled: np.ndarray | None = None
    pooled_overall: float = float("nan")
    per_trial: dict | None = None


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
    pooled = trial_mse(result.sse[:, :, idx].sum(2), result.count[:, :, idx].sum(2))  # (D, K, n)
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
                                   int(result.count[d, k, idx].sum()), int(result.skipped[d, k, idx].sum()), roll,
                                   pooled[d, k], _mean_finite(pooled[d, k]),
                                   {result.trials[i]: mse[d, k, j] for j, i in enumerate(idx)}))
    return rows


def _mean_finite(values) -> float:
    values = np.asarray(values, float)
    return float(np.mean(values[np.isfinite(values)])) if np.isfinite(values).any() else float("nan")


def finger_table(row: SummaryRow, state_names: Sequence[str], which: str = "mean") -> dict:
    """``{"finger1": [x, y, z], ...}`` of one row's mean (or ``which="std"``) MSE."""
    values = getattr(row, which)
    return {name: [float(values[i]) for i in idx] for name, idx in finger_groups(state_names)}


MIN_COVERAGE = 0.9
"""A row is ranked only if it scored at least this fraction of the samples that the best-covered
row of the same ``N_T`` scored: a fit that predicts NaN on most windows must not win on the few
it predicted."""


def coverage(rows: Sequence[SummaryRow]) -> list[float]:
    """Per row: its evaluated rows over the most any row of ``rows`` with the same ``N_T`` evaluated.

    Samples every method skips (a NaN in the truth, an occluded marker) count against none, so
    this measures only the predictions a row failed to make (1.0: as many as the best row).
    """
    most: dict = {}
    for r in rows:
        most[r.n_t] = max(most.get(r.n_t, 0), r.rows)
    return [r.rows / most[r.n_t] if most[r.n_t] else 0.0 for r in rows]


def persistence_scale(X, state_names: Sequence[str], units: dict | None) -> np.ndarray | None:
    """Per-column persistence MSE ``mean (x_{t+1} - x_t)²`` of ``X (B, L, n)`` (NaN-padded trials), the
    ranking scale of columns with different units; None when every column shares one unit (then
    the plain mean over columns ranks, as in the paper's tables)."""
    if common_unit(state_names, units) is not None:
        return None
    X = np.asarray(X, float)
    with np.errstate(invalid="ignore"):
        scale = np.nanmean((X[:, 1:] - X[:, :-1]).reshape(-1, X.shape[-1]) ** 2, axis=0)
    return np.where(np.isfinite(scale) & (scale > 0), scale, np.nan)


def score(row: SummaryRow, scale=None) -> float:
    """The ranking score of ``row``: its overall MSE, or with ``scale (n,)`` the mean over columns of
    ``MSE / scale`` (``× persistence`` with :func:`persistence_scale`: unit-free)."""
    if scale is None:
        return row.overall
    with np.errstate(invalid="ignore", divide="ignore"):
        rel = np.asarray(row.mean, float) / np.asarray(scale, float)
    return float(np.nanmean(rel)) if np.isfinite(rel).any() else float("nan")


def ranked_rows(rows: Sequence[SummaryRow], min_coverage: float = MIN_COVERAGE, scale=None) -> list[SummaryRow]:
    """The rows that may be ranked: a finite score (:func:`score`) on at least ``min_coverage`` of the
    samples (:func:`coverage`), best first."""
    keep = [r for r, c in zip(rows, coverage(rows)) if np.isfinite(score(r, scale)) and c >= min_coverage]
    return sorted(keep, key=lambda r: score(r, scale))


def best_row(rows: Sequence[SummaryRow], min_coverage: float = MIN_COVERAGE, scale=None) -> SummaryRow:
    """The row with the smallest :func:`score` among :func:`ranked_rows` (NaN rows, and rows that
    predicted on fewer than ``min_coverage`` of the samples, never win).

    Raises:
      ValueError: no row qualifies (the message counts the rows left out and why).
    """
    finite = ranked_rows(rows, min_coverage, scale)
    if not finite:
        n_nan = sum(not np.isfinite(r.overall) for r in rows)
        raise ValueError(f"no row can be ranked: {n_nan} of {len(rows)} have no finite MSE and the others "
                         f"predicted on fewer than {min_coverage:.0%} of the samples the best-covered row did")
    return finite[0]
