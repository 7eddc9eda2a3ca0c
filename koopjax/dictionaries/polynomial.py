"""Total-degree polynomial and identity dictionaries (the usual EDMD / EDMDc choices)."""

from __future__ import annotations

import itertools
from typing import Sequence

import numpy as np

from koopjax.dictionaries.base import (Dictionary, DictionarySpec, canonical, default_var_names,
                                       make_dictionary, unique_terms)
from koopjax.dictionaries.inputs import combine_inputs


def monomial_exponents(dim: int, degree: int) -> list[tuple[int, ...]]:
    """Exponent tuples of total degree ``<= degree`` in graded lexicographic order."""
    out = []
    for total in range(degree + 1):
        for ks in itertools.product(range(total + 1), repeat=dim):
            if sum(ks) == total:
                out.append(ks)
    return sorted(out, key=lambda ks: (sum(ks), [-k for k in ks]))


def polynomial_dictionary(state_dim: int, degree: int, input_dim: int = 0, *,
                          include_state: bool = True, basis: str = "monomial",
                          inputs: str = "kron", var_names: Sequence[str] | None = None) -> Dictionary:
    """All products of state coordinates of total degree ``<= degree`` (constant included).

    Args:
      state_dim: ``n``.
      degree: highest total degree.
      input_dim: ``m``; 0 gives a state-only dictionary (the EDMDc form).
      include_state: raw states first (then the remaining monomials), so ``B`` selects them.
      basis: ``"monomial"`` (``x^k``) or ``"hermite"`` (``He_k(x)``, better conditioned on
        normalised data).
      inputs: ``"kron"``, ``"linear"`` or ``"none"`` (see ``combine_inputs``).

    Returns:
      A :class:`Dictionary` of ``C(n + degree, degree)`` state features (times ``2**m`` for
      ``inputs="kron"``).
    """
    if basis not in ("monomial", "hermite"):
        raise ValueError(f"polynomial_dictionary: basis must be 'monomial' or 'hermite'; got {basis!r}")
    if isinstance(degree, bool) or not isinstance(degree, (int, np.integer)) or degree < 0:
        raise ValueError(f"polynomial_dictionary: degree must be an int >= 0; got {degree!r}")
    kind = "pow" if basis == "monomial" else "he"
    state = [canonical(tuple((i, kind, k) for i, k in enumerate(ks)))
             for ks in monomial_exponents(state_dim, degree)]
    if include_state:
        state = [canonical(((i, "pow", 1),)) for i in range(state_dim)] + state
    terms = unique_terms(combine_inputs(unique_terms(state), state_dim, input_dim, inputs))
    names = tuple(var_names) if var_names is not None else default_var_names(state_dim, input_dim)
    spec = DictionarySpec(state_dim, input_dim, tuple(terms), names, label=f"poly^{degree}")
    return make_dictionary(spec)


def identity_dictionary(state_dim: int, input_dim: int = 0, *, inputs: str = "linear",
                        var_names: Sequence[str] | None = None) -> Dictionary:
    """The raw state (plus inputs, linearly by default): EDMD with it is DMD / DMDc."""
    state = [canonical(((i, "pow", 1),)) for i in range(state_dim)]
    terms = unique_terms(combine_inputs(state, state_dim, input_dim, inputs))
    names = tuple(var_names) if var_names is not None else default_var_names(state_dim, input_dim)
    return make_dictionary(DictionarySpec(state_dim, input_dim, tuple(terms), names, label="identity"))
