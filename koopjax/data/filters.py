"""Data-preparation filters applied to logged trials before fitting.

The paper smooths its offline training data with a moving-average filter of window 5
(§V-A). Here that is a separate, explicit data step (the simulator and the logger write raw
samples; :func:`filter_dataset` makes a filtered copy), so raw and filtered data never mix
silently.

Definition used (the same as MATLAB's ``movmean(x, w, 'omitnan')``, which the paper's
tooling most likely used): a *centred* window of ``w`` samples (for even ``w``, ``w/2``
before and ``w/2 - 1`` after), *shrunk* at the ends of the trial instead of padded, and
*ignoring NaN* (an occluded sample does not poison its neighbours; an output is NaN only
when every sample in its window is missing). The time column and inputs are left alone by
:func:`filter_dataset`; only states are smoothed.
"""

from __future__ import annotations

import numpy as np

from koopjax.data.dataset import Dataset, Trial
from koopjax.errors import ShapeError


def moving_average(X: np.ndarray, window: int = 5) -> np.ndarray:
    """Centred, end-shrinking, NaN-ignoring moving average along the time axis.

    Args:
      X: ``(T+1,)`` or ``(T+1, n)`` samples.
      window: number of samples per window, ``>= 1``.

    Returns:
      Array of the same shape as ``X``, float64.

    Host-side NumPy (a data step, not part of a jitted loop).
    """
    if int(window) != window or window < 1:
        raise ShapeError(f"moving_average: window must be a positive integer; got {window!r}")
    window = int(window)
    arr = np.asarray(X, dtype=float)
    squeeze = arr.ndim == 1
    if squeeze:
        arr = arr[:, None]
    if arr.ndim != 2:
        raise ShapeError(f"moving_average: X must be (T+1,) or (T+1, n); got shape {np.shape(X)}")
    rows = arr.shape[0]
    valid = np.isfinite(arr)
    # Prefix sums over valid samples give every window's sum and count in O(T).
    csum = np.vstack([np.zeros((1, arr.shape[1])), np.cumsum(np.where(valid, arr, 0.0), axis=0)])
    ccount = np.vstack([np.zeros((1, arr.shape[1])), np.cumsum(valid, axis=0)])
    before, after = window // 2, (window - 1) // 2
    k = np.arange(rows)
    lo = np.clip(k - before, 0, rows)
    hi = np.clip(k + after + 1, 0, rows)
    total = csum[hi] - csum[lo]
    count = ccount[hi] - ccount[lo]
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(count > 0, total / np.maximum(count, 1), np.nan)
    return out[:, 0] if squeeze else out


def filter_trial(trial: Trial, window: int = 5) -> Trial:
    """Returns a copy of ``trial`` with its states smoothed; metadata records the filter."""
    meta = dict(trial.metadata)
    meta["filter"] = {"kind": "moving_average", "window": int(window), "centred": True,
                      "ends": "shrink", "nan": "omit"}
    return trial._replace(X=moving_average(trial.X, window), metadata=meta)


def filter_dataset(dataset: Dataset, window: int = 5) -> Dataset:
    """Applies :func:`filter_trial` to every trial; dataset metadata records the filter."""
    meta = dict(dataset.metadata)
    meta["filter"] = {"kind": "moving_average", "window": int(window)}
    return dataset._replace(trials=[filter_trial(tr, window) for tr in dataset.trials], metadata=meta)
