"""Dictionaries of lifting functions: a hashable static spec plus array parameters.

A :class:`Dictionary` is a JAX pytree whose *static* part (:class:`DictionarySpec`: the
terms, their names and order) is hashable and whose *leaves* are arrays (normalisation
shift/scale, RBF centres). Only arrays cross ``jit``/``vmap`` boundaries, so designs that
differ only in their arrays (bounds, centres) are evaluated together with one ``vmap``.

Terms. Every feature is a product of univariate *factors* ``(variable, kind, order)``
on the normalised variables ``z̃ = (z - shift) / scale`` with ``z = [x, u]`` (states first,
then inputs), optionally times one radial basis function of the normalised state. Kinds:

* ``"he"``: probabilists' Hermite polynomial ``He_k`` (``He_0 = 1, He_1 = z, He_2 = z² - 1``);
* ``"pow"``: monomial ``z^k``;
* ``"sin"`` / ``"cos"``: ``sin z`` / ``cos z`` (angles, ``order`` unused).

The empty product is the constant feature ``1``. Kronecker products are *major-first*:
``kron(A, B)[i * len(B) + j] = A[i] * B[j]``, as ``numpy.kron``.
"""

from __future__ import annotations

import dataclasses
import itertools
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from koopjax.errors import DataError, ShapeError

Factor = tuple[int, str, int]          # (variable index in [x, u], kind, order)
Term = tuple[tuple[Factor, ...], int]  # (sorted factors, rbf centre index or -1)

_KINDS = ("he", "pow", "sin", "cos")


def canonical(factors: Sequence[Factor], rbf: int = -1) -> Term:
    """Canonical form of a term: factors sorted, constants (order-0 polynomials) dropped."""
    kept = []
    for var, kind, order in factors:
        if kind in ("he", "pow") and order == 0:
            continue
        if kind == "he" and order == 1:  # He_1(z) = z: one name for one function
            kind = "pow"
        kept.append((var, kind, order))
    return tuple(sorted(kept)), rbf


def term_name(term: Term, var_names: Sequence[str], state_dim: int | None = None) -> str:
    """Readable name of a term; input factors are written first (``u1*z1``)."""
    factors, rbf = term
    if state_dim is not None:
        factors = sorted(factors, key=lambda f: (f[0] < state_dim, f))
    parts = []
    for var, kind, order in factors:
        v = var_names[var]
        if kind == "pow":
            parts.append(v if order == 1 else f"{v}^{order}")
        elif kind == "he":
            parts.append(v if order == 1 else f"He{order}({v})")
        else:
            parts.append(f"{kind}({v})")
    if rbf >= 0:
        parts.append(f"rbf{rbf}")
    return "*".join(parts) if parts else "1"


def kron_terms(a: Sequence[Term], b: Sequence[Term]) -> list[Term]:
    """Kronecker product of two term lists, major-first, as :func:`numpy.kron`."""
    out = []
    for (fa, ra), (fb, rb) in itertools.product(a, b):
        if ra >= 0 and rb >= 0:
            raise ValueError("a term may carry at most one radial basis function")
        out.append(canonical(fa + fb, max(ra, rb)))
    return out


def unique_terms(terms: Sequence[Term]) -> list[Term]:
    """Removes duplicate terms, keeping the first occurrence (so earlier blocks win)."""
    seen, out = set(), []
    for t in terms:
        if t not in seen:
            seen.add(t)
            out.append(t)
    return out


@dataclasses.dataclass(frozen=True)
class DictionarySpec:
    """The static, hashable part of a dictionary.

    Attributes:
      state_dim: ``n``, number of state variables.
      input_dim: ``m``, number of input variables the features may use (0: state-only).
      terms: the features, in order (see module docstring).
      var_names: ``n + m`` variable names (states then inputs).
      rbf_kind: ``"thin_plate"`` or ``""`` when no term uses an RBF.
      label: a short design label for tables.
    """

    state_dim: int
    input_dim: int
    terms: tuple[Term, ...]
    var_names: tuple[str, ...]
    rbf_kind: str = ""
    label: str = ""

    def __post_init__(self):
        n, m = self.state_dim, self.input_dim
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"dictionary: state_dim must be an int >= 1; got {n!r}")
        if isinstance(m, bool) or not isinstance(m, (int, np.integer)) or m < 0:
            raise ValueError(f"dictionary: input_dim must be an int >= 0; got {m!r}")
        if len(self.var_names) != n + m:
            raise ValueError(f"dictionary: var_names must name the {n} states and {m} inputs ({n + m} names); "
                             f"got {len(self.var_names)}: {list(self.var_names)}")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(term_name(t, self.var_names, self.state_dim) for t in self.terms)

    @property
    def state_features(self) -> tuple[int, ...] | None:
        """Indices of the features equal to the normalised raw states, or None if absent."""
        index = {t: i for i, t in enumerate(self.terms)}
        out = []
        for i in range(self.state_dim):
            j = index.get(canonical(((i, "pow", 1),)))
            if j is None:
                return None
            out.append(j)
        return tuple(out)


class _Tables:
    """Gather tables that turn a spec into vectorised evaluation (built once per spec)."""

    def __init__(self, spec: DictionarySpec):
        nv = spec.state_dim + spec.input_dim
        factors = [f for t, _ in spec.terms for f in t]
        self.max_he = max([o for _, k, o in factors if k == "he"], default=0)
        self.max_pow = max([o for _, k, o in factors if k == "pow"], default=0)
        self.nv = nv
        # Layout of the univariate value table: [1, He_1..He_p (each nv), pow_1..pow_q, sin, cos].
        offsets, pos = {}, 1
        for k in range(1, self.max_he + 1):
            offsets[("he", k)] = pos
            pos += nv
        for k in range(1, self.max_pow + 1):
            offsets[("pow", k)] = pos
            pos += nv
        self.use_trig = any(k in ("sin", "cos") for _, k, _ in factors)
        if self.use_trig:
            offsets[("sin", 0)] = pos
            offsets[("cos", 0)] = pos + nv
            pos += 2 * nv
        width = max([len(t) for t, _ in spec.terms], default=0)
        width = max(width, 1)
        index = np.zeros((len(spec.terms), width), dtype=np.int32)
        for i, (fs, _) in enumerate(spec.terms):
            for j, (var, kind, order) in enumerate(fs):
                key = (kind, order if kind in ("he", "pow") else 0)
                index[i, j] = offsets[key] + var
        self.index = index
        self.rbf_index = np.array([r for _, r in spec.terms], dtype=np.int32)
        self.use_rbf = bool((self.rbf_index >= 0).any())


_TABLE_CACHE: dict[DictionarySpec, _Tables] = {}


def _tables(spec: DictionarySpec) -> _Tables:
    tab = _TABLE_CACHE.get(spec)
    if tab is None:
        tab = _TABLE_CACHE[spec] = _Tables(spec)
    return tab


def hermite_table(z, order: int):
    """``He_1(z) .. He_order(z)`` stacked, ``(order, *z.shape)``, by the three-term recurrence."""
    if order == 0:
        return jnp.zeros((0,) + z.shape, z.dtype)
    values = [z]
    prev, cur = jnp.ones_like(z), z
    for k in range(1, order):
        prev, cur = cur, z * cur - k * prev
        values.append(cur)
    return jnp.stack(values)


def thin_plate(r2):
    """Thin-plate spline ``φ(r) = r² log r`` from ``r²``, with ``φ(0) = 0`` and a safe gradient."""
    positive = r2 > 0
    safe = jnp.where(positive, r2, 1.0)
    return jnp.where(positive, 0.5 * safe * jnp.log(safe), 0.0)


@jax.tree_util.register_pytree_node_class
class Dictionary:
    """A dictionary of lifting functions ``Ψ(x, u) -> (dim,)``.

    Attributes:
      spec: the static :class:`DictionarySpec`.
      params: dict of arrays — ``shift`` and ``scale`` of shape ``(n + m,)`` (affine
        normalisation ``z̃ = (z - shift) / scale`` applied before lifting) and, for RBF
        dictionaries, ``centers`` ``(K, n)`` in normalised state coordinates.
    """

    def __init__(self, spec: DictionarySpec, params: dict):
        self.spec = spec
        self.params = params

    # pytree protocol: arrays are leaves, the spec is static auxiliary data.
    def tree_flatten(self):
        keys = tuple(sorted(self.params))
        return tuple(self.params[k] for k in keys), (self.spec, keys)

    @classmethod
    def tree_unflatten(cls, aux, leaves):
        spec, keys = aux
        return cls(spec, dict(zip(keys, leaves)))

    def __repr__(self) -> str:
        label = f" {self.spec.label!r}" if self.spec.label else ""
        return (f"Dictionary{label}(dim={self.dim}, state_dim={self.state_dim}, "
                f"input_dim={self.input_dim})")

    @property
    def dim(self) -> int:
        """Number of features ``N``."""
        return len(self.spec.terms)

    @property
    def names(self) -> tuple[str, ...]:
        """Human-readable feature names, in feature order."""
        return self.spec.names

    @property
    def state_dim(self) -> int:
        return self.spec.state_dim

    @property
    def input_dim(self) -> int:
        return self.spec.input_dim

    @property
    def state_features(self) -> tuple[int, ...] | None:
        """Feature indices holding the (normalised) raw states — the columns ``B`` selects."""
        return self.spec.state_features

    def _state_affine(self, x):
        n = self.state_dim
        lead = (1,) * (jnp.ndim(x) - 1)
        shift = self.params["shift"][:n].reshape(lead + (n,)).astype(jnp.result_type(x))
        scale = self.params["scale"][:n].reshape(lead + (n,)).astype(jnp.result_type(x))
        return shift, scale

    def normalize_state(self, x):
        """``(x - shift) / scale`` on ``(..., n)`` states."""
        shift, scale = self._state_affine(x)
        return (x - shift) / scale

    def denormalize_state(self, x_tilde):
        """Inverse of :meth:`normalize_state`."""
        shift, scale = self._state_affine(x_tilde)
        return x_tilde * scale + shift

    def lift(self, x, u=None):
        """Evaluates the dictionary at one sample.

        Args:
          x: ``(n,)`` state in physical units (normalised internally).
          u: ``(m,)`` input, required when ``input_dim > 0``, ignored otherwise.

        Returns:
          ``(dim,)`` feature vector. Pure; jit-, vmap- and grad-compatible.
        """
        spec, tab = self.spec, _tables(self.spec)
        x = jnp.asarray(x)
        if x.shape != (spec.state_dim,):
            raise ShapeError(f"lift: x must have shape ({spec.state_dim},); got {x.shape} "
                             "(use jax.vmap(dictionary.lift) for batches)")
        if spec.input_dim > 0:
            if u is None:
                raise ShapeError(f"lift: this dictionary uses {spec.input_dim} inputs; pass u")
            u = jnp.asarray(u, dtype=x.dtype)
            if u.shape != (spec.input_dim,):
                raise ShapeError(f"lift: u must have shape ({spec.input_dim},); got {u.shape}")
            z = jnp.concatenate([x, u])
        else:
            z = x
        zt = (z - self.params["shift"].astype(z.dtype)) / self.params["scale"].astype(z.dtype)
        blocks = [jnp.ones((1,), zt.dtype)]
        if tab.max_he:
            blocks.append(hermite_table(zt, tab.max_he).reshape(-1))
        if tab.max_pow:
            blocks.append(jnp.cumprod(jnp.broadcast_to(zt, (tab.max_pow, tab.nv)), axis=0).reshape(-1))
        if tab.use_trig:
            blocks += [jnp.sin(zt), jnp.cos(zt)]
        values = jnp.concatenate(blocks)
        features = jnp.prod(values[tab.index], axis=-1)
        if tab.use_rbf:
            xt = zt[: spec.state_dim]
            centers = self.params["centers"].astype(zt.dtype)
            r2 = jnp.sum((xt[None, :] - centers) ** 2, axis=-1)
            phi = jnp.concatenate([thin_plate(r2), jnp.ones((1,), zt.dtype)])
            features = features * phi[tab.rbf_index]  # index -1 picks the trailing 1
        return features

    def lift_batch(self, X, U=None):
        """``jax.vmap`` of :meth:`lift`: ``X (M, n)``, ``U (M, m)`` -> ``(M, dim)``."""
        if self.input_dim > 0:
            return jax.vmap(self.lift)(X, U)
        return jax.vmap(lambda x: self.lift(x))(X)

    def with_bounds(self, state_bounds=None, input_bounds=None) -> "Dictionary":
        """Returns a copy whose normalisation maps the given boxes onto ``[-1, 1]``.

        Args:
          state_bounds: ``(lo, hi)``, each scalar or ``(n,)``, physical units (e.g. mm).
          input_bounds: ``(lo, hi)``, each scalar or ``(m,)`` (e.g. PWM duty 0.20–0.35).

        Fixed workspace bounds are the recommended choice: the same map for every window,
        so models from different windows stay comparable and products of three millimetre
        coordinates stay O(1) in float32.
        """
        n, m = self.state_dim, self.input_dim
        shift = np.array(self.params["shift"], dtype=np.float64)
        scale = np.array(self.params["scale"], dtype=np.float64)
        for bounds, sl, size, what in ((state_bounds, slice(0, n), n, "state"),
                                       (input_bounds, slice(n, n + m), m, "input")):
            if bounds is None or size == 0:
                continue
            if np.ndim(bounds) == 0 or len(bounds) != 2:
                raise ShapeError(f"with_bounds: {what}_bounds must be (lo, hi); got {bounds!r}")
            try:
                lo = np.broadcast_to(np.asarray(bounds[0], np.float64), (size,))
                hi = np.broadcast_to(np.asarray(bounds[1], np.float64), (size,))
            except ValueError:
                raise ShapeError(f"with_bounds: {what}_bounds lo and hi must be scalars or have {size} entries "
                                 f"(the dictionary's {what}_dim); got shapes {np.shape(bounds[0])} and "
                                 f"{np.shape(bounds[1])}") from None
            if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
                raise DataError(f"with_bounds: {what} bounds must be finite; got {lo}, {hi}")
            if np.any(hi <= lo):
                raise DataError(f"with_bounds: {what} bounds need hi > lo everywhere; got {lo}, {hi}")
            shift[sl] = 0.5 * (hi + lo)
            scale[sl] = 0.5 * (hi - lo)
        params = dict(self.params, shift=jnp.asarray(shift), scale=jnp.asarray(scale))
        return Dictionary(self.spec, params)

    def with_statistics(self, X, U=None) -> "Dictionary":
        """Returns a copy normalised by the mean and standard deviation of data (NaN ignored)."""
        Z = np.asarray(X, np.float64)
        if self.input_dim:
            Z = np.concatenate([Z, np.asarray(U, np.float64)], axis=1)
        shift = np.nanmean(Z, axis=0)
        scale = np.nanstd(Z, axis=0)
        scale = np.where(np.isfinite(scale) & (scale > 0), scale, 1.0)
        shift = np.where(np.isfinite(shift), shift, 0.0)
        return Dictionary(self.spec, dict(self.params, shift=jnp.asarray(shift), scale=jnp.asarray(scale)))


def make_dictionary(spec: DictionarySpec, centers=None) -> Dictionary:
    """Wraps a spec with identity normalisation (and RBF centres when the spec uses them)."""
    nv = spec.state_dim + spec.input_dim
    params = {"shift": jnp.zeros(nv), "scale": jnp.ones(nv)}
    if centers is not None:
        params["centers"] = jnp.asarray(centers)
    return Dictionary(spec, params)


def default_var_names(state_dim: int, input_dim: int) -> tuple[str, ...]:
    return tuple(f"x{i + 1}" for i in range(state_dim)) + tuple(f"u{j + 1}" for j in range(input_dim))
