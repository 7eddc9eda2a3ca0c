"""Radial-basis-function dictionaries (Korda & Mezić 2018 use thin-plate splines)."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from koopjax.dictionaries.base import (Dictionary, DictionarySpec, canonical, default_var_names,
                                       make_dictionary, unique_terms)
from koopjax.dictionaries.inputs import combine_inputs
from koopjax.errors import ShapeError

RBF_KINDS = ("thin_plate",)


def rbf_dictionary(centers, kind: str = "thin_plate", include_state: bool = True, *,
                   input_dim: int = 0, inputs: str = "kron", include_constant: bool = True,
                   var_names: Sequence[str] | None = None) -> Dictionary:
    """``[x, 1, φ(‖x̃ - c_1‖), ..., φ(‖x̃ - c_K‖)]`` with ``φ(r) = r² log r``, ``φ(0) = 0``.

    Args:
      centers: ``(K, n)`` centres in *normalised* state coordinates (after ``with_bounds``
        the workspace is ``[-1, 1]^n``; e.g. ``rng.uniform(-1, 1, (K, n))``).
      kind: only ``"thin_plate"``.
      include_state: raw states first.
      input_dim, inputs: how inputs enter (``inputs="kron"`` multiplies every feature by
        ``[1, u_j]``; ``input_dim=0`` is the state-only EDMDc form).
      include_constant: keep the constant feature.

    Returns:
      A :class:`Dictionary` whose ``params["centers"]`` is an array leaf, so designs with
      different centres (same ``K``) are evaluated together under ``vmap``.
    """
    if kind not in RBF_KINDS:
        raise ValueError(f"rbf_dictionary: kind must be one of {RBF_KINDS}; got {kind!r}")
    centers = np.asarray(centers, dtype=np.float64)
    if centers.ndim != 2 or centers.shape[0] < 1:
        raise ShapeError(f"rbf_dictionary: centers must be (K, n) with K >= 1; got {centers.shape}")
    if not np.all(np.isfinite(centers)):
        bad = tuple(int(i) for i in np.argwhere(~np.isfinite(centers))[0])
        raise ValueError(f"rbf_dictionary: centers must be finite; centers[{bad[0]}, {bad[1]}] = {centers[bad]}")
    k, n = centers.shape
    state = [canonical(((i, "pow", 1),)) for i in range(n)] if include_state else []
    if include_constant:
        state.append(canonical(()))
    state += [canonical((), rbf=c) for c in range(k)]
    terms = unique_terms(combine_inputs(unique_terms(state), n, input_dim, inputs))
    names = tuple(var_names) if var_names is not None else default_var_names(n, input_dim)
    spec = DictionarySpec(n, input_dim, tuple(terms), names, rbf_kind=kind, label=f"rbf[{k}]")
    return make_dictionary(spec, centers=centers)
