"""Weighted window statistics shared by the baseline models (private)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

Array = jax.Array


def normalized_weights(weights: Array) -> Array:
    """``w / sum(w)``, or zeros for an empty window (never NaN)."""
    total = jnp.sum(weights)
    return jnp.where(total > 0, weights / jnp.where(total > 0, total, 1.0), 0.0)


def weighted_moments(A: Array, wn: Array) -> tuple[Array, Array, Array]:
    """Weighted column means, standard deviations and a "varies" flag.

    Args:
      A: ``(C, k)`` data.
      wn: ``(C,)`` normalised weights (sum 1, or all 0).

    Returns:
      ``(mean (k,), std (k,), varies (k,) bool)``. A column counts as constant when its std is
      within a few hundred rounding units of its magnitude: rounding alone gives a constant
      float32 column a std of order ``eps * |mean|``, and dividing by it would amplify noise.
    """
    mean = wn @ A
    centred = A - mean[None, :]
    var = wn @ (centred * centred)
    std = jnp.sqrt(jnp.maximum(var, 0.0))
    eps = jnp.finfo(A.dtype).eps
    varies = std > 256 * eps * jnp.maximum(jnp.abs(mean), 1.0)
    return mean, std, varies
