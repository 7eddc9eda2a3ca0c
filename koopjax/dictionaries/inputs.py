"""Input dictionaries and the ways inputs enter a state dictionary."""

from __future__ import annotations

from koopjax.dictionaries.base import Term, canonical, kron_terms


def input_terms(state_dim: int, input_dim: int) -> list[Term]:
    """``D_u = kron([1, u_1], ..., [1, u_m])`` (zero- and first-order Hermite), first input major.

    Returns ``2**m`` terms: ``[1, u_m, u_{m-1}, u_{m-1} u_m, ..., u_1 ... u_m]`` for the
    Kronecker order; variables are indexed after the ``state_dim`` states.
    """
    terms: list[Term] = [canonical(())]
    for j in range(input_dim):
        terms = kron_terms(terms, [canonical(()), canonical(((state_dim + j, "pow", 1),))])
    return terms


def combine_inputs(state_terms: list[Term], state_dim: int, input_dim: int, mode: str) -> list[Term]:
    """Adds inputs to a state dictionary.

    Args:
      mode: ``"kron"``: ``kron(D_u, D_x)`` (input-major, the ACD construction);
        ``"linear"``: ``[D_x, u_1, ..., u_m]`` (inputs enter affinely, DMDc-like);
        ``"none"``: state-only (EDMDc, where ``u`` enters the lifted model linearly).
    """
    if input_dim == 0 or mode == "none":
        return list(state_terms)
    if mode == "kron":
        return kron_terms(input_terms(state_dim, input_dim), state_terms)
    if mode == "linear":
        return list(state_terms) + [canonical(((state_dim + j, "pow", 1),)) for j in range(input_dim)]
    raise ValueError(f"inputs must be 'kron', 'linear' or 'none'; got {mode!r}")
