"""Host-side argument checks shared by the public functions (not jittable on purpose)."""

from __future__ import annotations

import numpy as np

from koopjax.errors import ShapeError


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
