"""Host-side argument checks shared by the public functions (not jittable on purpose)."""

from __future__ import annotations

import numpy as np

from koopjax.errors import DataError, ShapeError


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


def check_vector(name: str, value, *, size: int | None = None, where: str = "") -> int:
    """Checks that ``value`` is a 1-D array, optionally of a given size."""
    shape = np.shape(value)
    loc = f" in {where}" if where else ""
    if len(shape) != 1:
        raise ShapeError(f"{name}{loc} must be a 1-D array; got shape {shape}")
    if size is not None and shape[0] != size:
        raise ShapeError(f"{name}{loc} must have length {size}; got shape {shape}")
    return shape[0]


def check_finite(name: str, value, *, where: str = "") -> None:
    """Raises :class:`DataError` naming the first non-finite entry of a concrete array."""
    arr = np.asarray(value)
    if arr.dtype.kind not in "fc":
        return
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        loc = f" in {where}" if where else ""
        raise DataError(f"{name}{loc} has a non-finite value {arr[idx]!r} at index {idx}; "
                        "remove or mask such samples before fitting")


def is_concrete(value) -> bool:
    """True when ``value`` is not a JAX tracer (so host-side checks may read it)."""
    import jax

    return not isinstance(value, jax.core.Tracer)
