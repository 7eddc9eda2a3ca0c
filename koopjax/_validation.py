"""Host-side argument checks shared by the public functions (not jittable on purpose)."""

from __future__ import annotations

import numpy as np

from koopjax.errors import ConfigError, DataError, ShapeError


def check_matrix(name: str, value, *, cols: int | None = None, rows: int | None = None,
                 where: str = "") -> tuple[int, int]:
    """Checks that ``value`` is a 2-D array, optionally with a given number of rows/cols.

    Returns:
      ``(rows, cols)`` of the array.

    Raises:
      ShapeError: naming the argument, the expected and the actual shape.
    """
    shape = np.shape(value)
    loc = f" in {where}" if where else ""
    if len(shape) != 2:
        raise ShapeError(f"{name}{loc} must be a 2-D array (samples, features); got shape {shape}")
    if cols is not None and shape[1] != cols:
        raise ShapeError(f"{name}{loc} must have {cols} columns; got shape {shape}")
    if rows is not None and shape[0] != rows:
        raise ShapeError(f"{name}{loc} must have {rows} rows; got shape {shape}")
    return shape[0], shape[1]


def check_fit_options(where: str, rows: int, *, weights=None, ridge=0.0, rcond=None) -> None:
    """Checks a fit's pair weights ``(rows,)`` (finite, ``>= 0``), ``ridge >= 0`` and ``0 <= rcond < 1``.

    Raises:
      ShapeError / DataError / ConfigError: naming the argument and ``where``.
    """
    if weights is not None:
        if np.shape(weights) != (rows,):
            raise ShapeError(f"weights in {where} must have shape ({rows},), one per snapshot pair; "
                             f"got {np.shape(weights)}")
        w = np.asarray(weights, float)
        if not np.all(np.isfinite(w)) or np.any(w < 0):
            bad = int(np.flatnonzero(~np.isfinite(w) | (w < 0))[0])
            raise DataError(f"weights in {where} must be finite and >= 0; weights[{bad}] = {w[bad]}")
    try:
        ridge_value = float(ridge)
    except TypeError:
        raise ConfigError(f"ridge in {where} must be a number; got {ridge!r}") from None
    if not (np.isfinite(ridge_value) and ridge_value >= 0):
        raise ConfigError(f"ridge in {where} must be finite and >= 0; got {ridge!r}")
    if rcond is not None and np.ndim(rcond) == 0:
        r = float(rcond)
        if not (np.isfinite(r) and 0 <= r < 1):
            raise ConfigError(f"rcond in {where} must be None (the default rule) or in [0, 1), relative to the "
                              f"largest Gram eigenvalue; got {rcond!r}")
