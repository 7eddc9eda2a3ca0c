"""The SINDy candidate library ``Θ = [1, Z, Z², (Z_i Z_j), sin(kZ), cos(kZ)]`` over ``z = [x, u]``.

The paper (§V-B) uses ``Θ(X) = [1, X, X², sin X, cos X]`` over states and inputs, after the
original SINDy example: ``X²`` there means the element-wise squares. Pairwise products
``z_i z_j`` (``i < j``) and higher frequencies ``sin(k z), cos(k z)`` for ``k = 2..K`` are
optional extensions.

Feature ordering (explicit, so coefficients can be read and compared):

1. ``1``
2. ``z_0, ..., z_{d-1}`` with ``z = concat(x, u)``, ``d = n + m``
3. ``z_0², ..., z_{d-1}²``
4. (``pairwise=True``) ``z_i z_j`` for ``i < j`` in row-major order (``z0 z1, z0 z2, ...``)
5. for each frequency ``k = 1..K``: ``sin(k z_0), cos(k z_0), sin(k z_1), cos(k z_1), ...``

Blocks 1–3 and 5 match pysindy's
``PolynomialLibrary(degree=2, include_interaction=False) + FourierLibrary(n_frequencies=K)``
column for column, so coefficients compare directly with ``DiscreteSINDy`` fits. With
``pairwise=True`` pysindy's polynomial library interleaves the products with the squares
(``z0², z0 z1, ...``); use :func:`sindy_feature_names` to align by name.

Units: the library is applied to the numbers it is given. Trigonometric terms of
tip positions in millimetres oscillate once per 2π mm, and squares of millimetres reach 1e4;
:func:`koopjax.models.sindy.sindy_estimator` can evaluate it on variables normalised by
the window's statistics (its ``normalize`` option); its standardisation ignores columns that
vary by less than ``FEATURE_TOL`` of their size, which keeps raw-unit fits well posed.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

Array = jax.Array


class LibrarySpec(NamedTuple):
    """Hashable description of a SINDy library (static under jit).

    Attributes:
      pairwise: include ``z_i z_j`` for ``i < j``.
      frequencies: number ``K >= 0`` of sine/cosine frequencies (``k = 1..K``).
    """

    pairwise: bool = False
    frequencies: int = 1


def library_size(state_dim: int, input_dim: int, spec: LibrarySpec = LibrarySpec()) -> int:
    """Number of library features ``p`` for ``d = state_dim + input_dim`` variables.

    ``p = 1 + 2d + [d(d-1)/2 if pairwise] + 2Kd``; the paper's gripper set-up
    (``n = 9``, ``m = 2``, ``K = 1``) gives ``p = 45``.
    """
    d = state_dim + input_dim
    return 1 + 2 * d + (d * (d - 1) // 2 if spec.pairwise else 0) + 2 * spec.frequencies * d


def _pair_indices(d: int) -> tuple[np.ndarray, np.ndarray]:
    i, j = np.triu_indices(d, k=1)
    return i, j


def sindy_library(x: Array, u: Array, spec: LibrarySpec = LibrarySpec()) -> Array:
    """Evaluates the SINDy library on states and inputs.

    Args:
      x: ``(..., n)`` states.
      u: ``(..., m)`` inputs (``m`` may be 0).
      spec: which optional blocks to include (static).

    Returns:
      ``(..., p)`` features, ``p = library_size(n, m, spec)``, in the order of the module
      docstring. Pure and jittable; leading dimensions broadcast.
    """
    x = jnp.asarray(x)
    u = jnp.asarray(u, dtype=x.dtype)
    z = jnp.concatenate([x, u], axis=-1)
    d = z.shape[-1]
    blocks = [jnp.ones(z.shape[:-1] + (1,), z.dtype), z, z * z]
    if spec.pairwise and d > 1:
        i, j = _pair_indices(d)
        blocks.append(z[..., i] * z[..., j])
    for k in range(1, spec.frequencies + 1):
        kz = k * z
        # interleave sin/cos per variable, as pysindy's FourierLibrary does
        sc = jnp.stack([jnp.sin(kz), jnp.cos(kz)], axis=-1)
        blocks.append(sc.reshape(z.shape[:-1] + (2 * d,)))
    return jnp.concatenate(blocks, axis=-1)


def sindy_feature_names(state_names: Sequence[str], input_names: Sequence[str] = (),
                        spec: LibrarySpec = LibrarySpec()) -> list[str]:
    """Names of the library features, in column order, pysindy-style.

    Args:
      state_names: ``n`` state names, e.g. ``koopjax.plants.interface.STATE_NAMES``.
      input_names: ``m`` input names.
      spec: the library spec.

    Returns:
      ``p`` strings such as ``'1'``, ``'x1'``, ``'x1^2'``, ``'x1 u2'``, ``'sin(1 x1)'``; these
      equal pysindy's ``get_feature_names`` for the same library (products aside, which
      pysindy writes in its own order).
    """
    z = list(state_names) + list(input_names)
    names = ["1"] + z + [f"{a}^2" for a in z]
    if spec.pairwise and len(z) > 1:
        i, j = _pair_indices(len(z))
        names += [f"{z[a]} {z[b]}" for a, b in zip(i, j)]
    for k in range(1, spec.frequencies + 1):
        for a in z:
            names += [f"sin({k} {a})", f"cos({k} {a})"]
    return names
