"""The paper's dictionary for an n-fingered gripper of bending fingers (paper §III-C).

Each finger bends in a plane, so one tip coordinate ``c_i`` per finger spans its
sub-workspace ℝ¹. With ``D_ξ = kron([1, c_1], ..., [1, c_n])`` sorted by degree
(``[1, c1, c2, c3, c1c2, c1c3, c2c3, c1c2c3]`` for three fingers) and ``u = [u_1 .. u_m]``::

    D = [ξ_1, ..., ξ_n,  (D_ξ minus 1 and the c_i),  kron(u, D_ξ)]

i.e. the ``3n`` tip coordinates, the cross products of the chosen coordinates, and every
input times every element of ``D_ξ`` (input-major). For three fingers and two inputs this is
the paper's 29 terms: 9 + 4 + 16.
"""

from __future__ import annotations

import itertools

from koopjax.dictionaries.base import (Dictionary, DictionarySpec, canonical, make_dictionary,
                                       unique_terms)

_AXES = ("x", "y", "z")


def gripper_state_names(n_fingers: int) -> tuple[str, ...]:
    """``x1, y1, z1, x2, ...``: tip coordinates, finger-major, millimetres."""
    return tuple(f"{a}{i + 1}" for i in range(n_fingers) for a in _AXES)


def gripper_dictionary(n_fingers: int = 3, coordinate: str = "z", *, input_dim: int = 2,
                       order: int = 1, include_constant: bool = False) -> Dictionary:
    """The ACD-EDMD dictionary of paper §III-C for ``n_fingers`` fingers.

    Args:
      n_fingers: number of fingers; the state is ``3 * n_fingers`` tip coordinates.
      coordinate: the tip coordinate (``"x"``, ``"y"`` or ``"z"``) that spans each finger's
        sub-workspace (the paper uses ``z``; any would do).
      input_dim: number of inputs (2 boards on the paper's rig).
      order: Hermite order per finger coordinate (1 reproduces the paper).
      include_constant: also keep the constant feature ``1`` (the paper drops it).

    Returns:
      A :class:`Dictionary`; for the defaults ``dim == 29`` with names
      ``x1 .. z3, z1*z2, z1*z3, z2*z3, z1*z2*z3, u1, u1*z1, ..., u2*z1*z2*z3``.
    """
    if coordinate not in _AXES:
        raise ValueError(f"gripper_dictionary: coordinate must be one of {_AXES}; got {coordinate!r}")
    if n_fingers < 1 or input_dim < 0 or order < 1:
        raise ValueError("gripper_dictionary: need n_fingers >= 1, input_dim >= 0, order >= 1")
    n = 3 * n_fingers
    axis = _AXES.index(coordinate)
    coords = [3 * i + axis for i in range(n_fingers)]
    # D_ξ in graded order: all products of He_k(c_i), sorted by total degree then lexically.
    choices = itertools.product(range(order + 1), repeat=n_fingers)
    d_xi = sorted(choices, key=lambda ks: (sum(ks), [-k for k in ks]))
    d_xi_terms = [canonical(tuple((coords[i], "he", k) for i, k in enumerate(ks))) for ks in d_xi]
    state = [canonical(((i, "pow", 1),)) for i in range(n)]
    constant = canonical(())
    extra = [t for t in d_xi_terms if include_constant or t != constant]
    inputs = [canonical(f + ((n + j, "pow", 1),)) for j in range(input_dim) for f, _ in d_xi_terms]
    terms = unique_terms(state + extra + inputs)
    names = gripper_state_names(n_fingers) + tuple(f"u{j + 1}" for j in range(input_dim))
    spec = DictionarySpec(n, input_dim, tuple(terms), names,
                          label=f"gripper[{n_fingers}{coordinate}]^{order}")
    return make_dictionary(spec)
