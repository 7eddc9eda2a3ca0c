"""The analytically constructed dictionary (ACD) of ACD-EDMD (Shi & Karydis, 2021).

The state space is split into one-dimensional sub-spaces. A Euclidean coordinate (``"R"``)
gets the probabilists' Hermite polynomials ``He_0 .. He_p``; an angle (``"S1"``) is mapped to
``[1, sin θ] ⊗ [1, cos θ] = [1, cos θ, sin θ, sin θ cos θ]``. The state dictionary is the
Kronecker product of the sub-space dictionaries (first coordinate major), the input
dictionary the Kronecker product of ``[1, u_j]``, and the full dictionary
``kron(D_u, D_x)`` (input-major), with duplicate terms removed (first occurrence kept).
"""

from __future__ import annotations

from typing import Sequence

from koopjax.dictionaries.base import (Dictionary, DictionarySpec, canonical, default_var_names,
                                       kron_terms, make_dictionary, unique_terms)
from koopjax.dictionaries.inputs import combine_inputs

_SPACES = ("R", "S1")


def subspace_terms(var: int, space: str, order: int):
    """Terms of one sub-space dictionary for variable ``var``."""
    if space == "R":
        return [canonical(((var, "he", k),)) for k in range(order + 1)]
    if space == "S1":
        return kron_terms([canonical(()), canonical(((var, "sin", 0),))],
                          [canonical(()), canonical(((var, "cos", 0),))])
    raise ValueError(f"unknown sub-space {space!r}: use one of {_SPACES}")


def acd_dictionary(spaces: Sequence[str], order: int = 1, input_dim: int = 0, *,
                   include_state: bool = False, inputs: str = "kron",
                   var_names: Sequence[str] | None = None) -> Dictionary:
    """Builds an ACD dictionary.

    Args:
      spaces: one entry per state coordinate, ``"R"`` (Euclidean) or ``"S1"`` (angle), e.g.
        ``("R", "R", "S1")``.
      order: highest Hermite order for Euclidean coordinates (1 gives ``[1, x]``).
      input_dim: number of inputs ``m``; their dictionary is ``kron([1, u_j])``.
      include_state: put the raw state coordinates first (needed for a selection readout of
        angles, which the trigonometric sub-dictionary does not contain).
      inputs: how inputs enter, see :func:`koopjax.dictionaries.inputs.combine_inputs`.
      var_names: names of the ``n + m`` variables (default ``x1.., u1..``).

    Returns:
      A :class:`Dictionary` with ``prod(len(D_i)) * 2**m`` features (fewer after duplicate
      removal), identity normalisation (use :meth:`Dictionary.with_bounds`).
    """
    spaces = tuple(spaces)
    if not spaces:
        raise ValueError("acd_dictionary: spaces must name at least one sub-space")
    if order < 0:
        raise ValueError(f"acd_dictionary: order must be >= 0; got {order}")
    n = len(spaces)
    state = [canonical(())]
    for i, space in enumerate(spaces):
        state = kron_terms(state, subspace_terms(i, space, order))
    if include_state:
        state = [canonical(((i, "pow", 1),)) for i in range(n)] + state
    terms = unique_terms(combine_inputs(unique_terms(state), n, input_dim, inputs))
    names = tuple(var_names) if var_names is not None else default_var_names(n, input_dim)
    spec = DictionarySpec(n, input_dim, tuple(terms), names,
                          label=f"acd[{','.join(spaces)}]^{order}")
    return make_dictionary(spec)
