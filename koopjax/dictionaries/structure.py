"""Known input structure: which input may act on which state coordinate.

On the gripper the plumbing is known before any data is seen: board 1's pump drives fingers
1 and 3, board 2's drives finger 2 (``DESIGN.md`` §3). A model fitted on data that cannot
separate the two boards (constant-PWM sets, a stalled window) may still give board 2 an
effect on finger 1, and an MPC that trusts that effect will lower one board to help a
finger it does not drive. An *input structure* rules such effects out of the fit:

``structure[j][i]`` is true when input ``j`` may act on state coordinate ``i``. A feature
that contains input ``j`` (``u_j``, ``u_j·z_1``, ...) is then allowed in the regression of a
target only if input ``j`` may act on some state coordinate of that target (for the
readout, the target is one state coordinate; for the square ``K``, a feature's state
variables — a feature without state variables, or with an RBF, admits every input it
could). Targets with the same allowed features form one group; each group is an ordinary
least-squares problem on its own columns of ``Ψ`` (the others zeroed), and all groups share
one factorisation (:func:`koopjax.estimators.linalg.weighted_lstsq_many`).

Host-side and static: masks are computed from the hashable :class:`DictionarySpec`, once
per compilation.
"""

from __future__ import annotations

import functools
from typing import Sequence

import numpy as np

from koopjax.dictionaries.base import DictionarySpec
from koopjax.errors import ConfigError

Structure = tuple[tuple[bool, ...], ...]  # (m, n): input j may act on state coordinate i


def as_structure(structure, input_dim: int, state_dim: int, where: str = "input structure") -> Structure | None:
    """Validates ``structure`` (``(m, n)`` booleans, or None) into a hashable tuple of tuples.

    Raises:
      ConfigError: wrong shape, or an input that may act on nothing.
    """
    if structure is None:
        return None
    arr = np.asarray(structure)
    if arr.shape != (input_dim, state_dim) or arr.dtype.kind not in "biu":
        raise ConfigError(f"{where}: need an ({input_dim}, {state_dim}) boolean matrix "
                          f"(input j may act on state coordinate i); got shape {arr.shape}, dtype {arr.dtype}")
    arr = arr.astype(bool)
    idle = [j for j in range(input_dim) if not arr[j].any()]
    if idle:
        raise ConfigError(f"{where}: input(s) {[j + 1 for j in idle]} may act on no state coordinate")
    return tuple(tuple(bool(v) for v in row) for row in arr)


def finger_structure(input_fingers: Sequence[Sequence[int]], n_fingers: int = 3, axes: int = 3,
                     where: str = "input_fingers") -> Structure:
    """The structure of a gripper whose input ``j`` drives fingers ``input_fingers[j]`` (1-based).

    Every tip coordinate (x, y, z) of a driven finger may be moved by its input.

    Example: the paper's rig, ``finger_structure(((1, 3), (2,)))``.
    """
    rows = []
    for j, fingers in enumerate(input_fingers):
        fingers = [int(f) for f in fingers]
        if not fingers or any(not 1 <= f <= n_fingers for f in fingers):
            raise ConfigError(f"{where}[{j}]: fingers must be in 1..{n_fingers}, at least one; got {fingers}")
        rows.append(tuple(((i // axes) + 1) in fingers for i in range(n_fingers * axes)))
    return tuple(rows)


def _inputs_of(term, n: int) -> frozenset:
    factors, _ = term
    return frozenset(var - n for var, _, _ in factors if var >= n)


def _states_of(term, n: int) -> frozenset | None:
    """State variables of a term; None when it depends on all of them (an RBF) or on none."""
    factors, rbf = term
    if rbf >= 0:
        return None
    states = frozenset(var for var, _, _ in factors if var < n)
    return states or None


@functools.lru_cache(maxsize=256)
def structure_groups(spec: DictionarySpec, structure: Structure, with_koopman: bool = False):
    """Feature masks and target groups of a structured fit.

    Args:
      spec: the dictionary's static spec (``N`` features, ``n`` states, ``m`` inputs).
      structure: ``(m, n)`` from :func:`as_structure`.
      with_koopman: targets are the ``n`` readout columns followed by the ``N`` lifted
        features (the square ``K``); else the readout columns only.

    Returns:
      ``(masks, groups)``: ``masks`` a ``(G, N)`` float array, 1 where a feature is allowed
      in group ``g``; ``groups`` a tuple of ``G`` int arrays, the target columns of each
      group (together a partition of the targets).
    """
    n, N = spec.state_dim, len(spec.terms)
    S = np.asarray(structure, bool)
    feat_inputs = [_inputs_of(t, n) for t in spec.terms]
    targets = [frozenset((i,)) for i in range(n)]
    if with_koopman:
        targets += [_states_of(t, n) for t in spec.terms]
    keys, members = {}, []
    for col, states in enumerate(targets):
        if states is None:  # no state variable of its own, or all of them: any input may move it
            allowed_inputs = frozenset(j for j in range(S.shape[0]) if S[j].any())
        else:
            allowed_inputs = frozenset(j for j in range(S.shape[0]) if S[j, sorted(states)].any())
        mask = tuple(float(fi <= allowed_inputs) for fi in feat_inputs)
        if mask not in keys:
            keys[mask] = len(members)
            members.append([])
        members[keys[mask]].append(col)
    masks = np.array(list(keys), dtype=float).reshape(len(keys), N)
    return masks, tuple(np.asarray(m, dtype=np.int32) for m in members)
