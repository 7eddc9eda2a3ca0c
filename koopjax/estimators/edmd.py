"""EDMD with inputs in the dictionary — ACD-EDMD when the dictionary is an ACD (paper eq. 2–3).

The snapshot pairs are lifted as ``Ψ_m = Ψ(x_m, u_m)`` and ``Ψ_{m+1} = Ψ(x_{m+1}, u_{m+1})``
(the next sample with the next input), so ``K = G† A`` is square over the whole dictionary.
States are read back through ``B``, the selection of the features holding the (normalised)
raw states: ``x̂_{t+1} = Ψ(x_t, u_t) K B``. Because ``K B = G† A B = argmin ‖Ψ_X W - X̃_next‖``,
the one-step readout ``W = K B`` is fitted directly when only predictions are needed (the
online loop); :func:`fit_edmd` returns both and a test checks they agree.

Everything is computed in the dictionary's normalised coordinates and mapped back to
physical units on output.
"""

from __future__ import annotations

import dataclasses
import warnings
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from koopjax import _validation as V
from koopjax.dictionaries.base import Dictionary
from koopjax.dictionaries.structure import as_structure, structure_groups
from koopjax.errors import ConfigError, DataError, RankWarning, ShapeError
from koopjax.estimators.base import Estimator, Window, make_window
from koopjax.estimators.linalg import (LstsqResult, choose_route, rank_loss, weighted_lstsq,
                                       weighted_lstsq_many)


class EDMDModel(NamedTuple):
    """A fitted EDMD model (a pytree; the dictionary's spec is static).

    Attributes:
      dictionary: the :class:`Dictionary` (with its normalisation) the model lives on.
      readout: ``(N, n)`` one-step map from features to the normalised next state, ``K B``.
      K: ``(N, N)`` Koopman matrix over the dictionary, or ``None`` when fitted without the
        next inputs (online readout fits).
      rank: ``()`` numerical rank of the weighted lifted data ``Ψ_w`` (the eigen-directions
        of the Gram kept by the tolerance rule of :mod:`koopjax.estimators.linalg`).
      count: ``()`` number of snapshot pairs used.
      discarded_energy: ``()`` fraction of the Gram's trace in discarded eigenvalues.
      condition: ``()`` condition number of the kept part of the Gram (``κ(Ψ_w)²``).
        Fits always fill both; a model built by hand should too (zeros), so that it has the
        pytree structure of a fitted one (a controller ``where``s between the two).
    """

    dictionary: Dictionary
    readout: jax.Array
    K: jax.Array | None
    rank: jax.Array
    count: jax.Array
    discarded_energy: jax.Array | None = None
    condition: jax.Array | None = None


@dataclasses.dataclass(frozen=True)
class EDMDOptions:
    """Static hyper-parameters of an EDMD fit (hashable, so equal options share compilations).

    Attributes:
      rcond: relative eigenvalue tolerance on the weighted Gram (None:
        ``default_rcond(dtype, N)``, ``N`` the dictionary's size).
      ridge: Tikhonov weight ``λ`` on ``‖W - W_0‖²``.
      prior: ``"zero"`` (pull toward 0), ``"fixed"`` (toward the model given to the
        estimator, e.g. fitted offline) or ``"previous"`` (toward the previous window's fit).
      solver: see :func:`koopjax.estimators.linalg.weighted_lstsq`.
      structure: ``(m, n)`` tuple of tuples of bools, input ``j`` may act on state
        coordinate ``i`` (:mod:`koopjax.dictionaries.structure`), or None (no constraint).
        A feature containing ``u_j`` then gets an exact zero in every target ``u_j`` may not
        move, and each group of targets is fitted on its allowed features only.
    """

    rcond: float | None = None
    ridge: float = 0.0
    prior: str = "zero"
    solver: str = "auto"
    structure: tuple | None = None

    def __post_init__(self):
        if self.prior not in ("zero", "fixed", "previous"):
            raise ValueError(f"prior must be 'zero', 'fixed' or 'previous'; got {self.prior!r}")
        if self.ridge < 0:
            raise ValueError(f"ridge must be >= 0; got {self.ridge}")
        if self.solver == "cholesky" and self.ridge <= 0:
            raise ValueError("solver='cholesky' needs ridge > 0 (use 'dual' or 'primal' for ridge = 0)")


def _lift_pairs(dictionary: Dictionary, X, U):
    if dictionary.input_dim:
        return jax.vmap(dictionary.lift)(X, U)
    return jax.vmap(lambda x: dictionary.lift(x))(X)


def fit_window(dictionary: Dictionary, window: Window, options: EDMDOptions = EDMDOptions(),
               prior_readout=None, *, with_koopman: bool = False, prior_koopman=None) -> EDMDModel:
    """Fits EDMD on a masked window (pure, jittable; ``options`` is static).

    The readout and ``K`` share ``Ψ_x`` and the weights, so they are one least-squares
    problem with the right-hand sides ``[X̃_next, Ψ_y]`` side by side: one factorisation.

    Args:
      dictionary: the dictionary (a pytree; its arrays may be traced, e.g. under ``vmap``).
      window: a :class:`Window` of ``capacity`` pairs.
      options: :class:`EDMDOptions`.
      prior_readout: ``(N, n)`` readout the ridge pulls toward (``None``: zeros).
      with_koopman: also fit the square ``K (N, N)`` from the next inputs.
      prior_koopman: ``(N, N)`` ``K`` the ridge pulls toward (``None``: zeros).

    Returns:
      :class:`EDMDModel` in the dictionary's normalised coordinates.
    """
    Psi_x = _lift_pairs(dictionary, window.X, window.U)
    Y = dictionary.normalize_state(window.X_next)
    n, N = Y.shape[1], Psi_x.shape[1]
    dtype = Psi_x.dtype
    prior = prior_readout
    if with_koopman:
        Y = jnp.concatenate([Y, _lift_pairs(dictionary, window.X_next, window.U_next).astype(Y.dtype)], axis=1)
        if prior_readout is not None or prior_koopman is not None:
            pr = jnp.zeros((N, n), dtype) if prior_readout is None else jnp.asarray(prior_readout, dtype)
            pk = jnp.zeros((N, N), dtype) if prior_koopman is None else jnp.asarray(prior_koopman, dtype)
            prior = jnp.concatenate([pr, pk], axis=1)
    if options.structure is None or not dictionary.input_dim:
        res = weighted_lstsq(Psi_x, Y, window.weights, prior=prior, rcond=options.rcond,
                             ridge=options.ridge, solver=options.solver)
    else:
        res = _structured_lstsq(dictionary, Psi_x, Y, window.weights, prior, options, with_koopman)
    K = res.W[:, n:] if with_koopman else None
    return EDMDModel(dictionary, res.W[:, :n], K, res.rank, res.count, res.discarded_energy, res.condition)


def _structured_lstsq(dictionary: Dictionary, Psi_x, Y, weights, prior, options: EDMDOptions, with_koopman: bool):
    """The fit under ``options.structure``: one least-squares problem per target group, one factorisation.

    Group ``g`` regresses its target columns on ``Ψ`` with the disallowed features zeroed;
    zero columns add exact zero eigenvalues, which the tolerance rule never keeps, so each
    group is solved as if those features did not exist (and gets exact zeros there). The
    reported rank is the smallest over the groups, the discarded energy and the condition
    the largest.
    """
    masks, groups = structure_groups(dictionary.spec, options.structure, with_koopman)
    dtype = Psi_x.dtype
    problems = []
    for mask, cols in zip(masks, groups):
        m = jnp.asarray(mask, dtype)
        pr = None if prior is None else jnp.asarray(prior, dtype)[:, cols] * m[:, None]
        problems.append((Psi_x * m[None, :], Y[:, cols], pr))
    # Every group has the full dictionary's N columns, so keeps an unstructured fit's tolerance.
    results = weighted_lstsq_many(problems, weights, rcond=options.rcond, ridge=options.ridge,
                                  solver=options.solver)
    W = jnp.zeros((Psi_x.shape[1], Y.shape[1]), dtype)
    for mask, cols, r in zip(masks, groups, results):
        W = W.at[:, cols].set(r.W * jnp.asarray(mask, dtype)[:, None])
    rank = jnp.min(jnp.stack([r.rank for r in results]))
    disc = jnp.max(jnp.stack([r.discarded_energy for r in results]))
    cond = jnp.max(jnp.stack([r.condition for r in results]))
    return LstsqResult(W, rank, results[0].count, disc, cond)


def predict(model, x, u):
    """One-step prediction ``x̂_{t+1} = Ψ(x_t, u_t) K B`` in physical units.

    Works for :class:`EDMDModel` and :class:`koopjax.estimators.edmdc.EDMDcModel`.

    Args:
      model: a fitted model.
      x: ``(n,)`` state.
      u: ``(m,)`` input.

    Returns:
      ``(n,)`` predicted next state. Pure; jit/vmap/grad-compatible.
    """
    _check_step_shapes(model, "predict", x=jnp.shape(x), u=None if u is None else jnp.shape(u))
    if hasattr(model, "predict_one"):
        return model.predict_one(x, u)
    d = model.dictionary
    z = d.lift(x, u) if d.input_dim else d.lift(x)
    return d.denormalize_state(z @ model.readout.astype(z.dtype))


def _check_step_shapes(model, where: str, **shapes) -> None:
    """Static shape checks of :func:`predict` / :func:`rollout` (trace time, free under jit)."""
    d = getattr(model, "dictionary", None)
    if d is None:
        return
    n = d.state_dim
    B = getattr(model, "B", None)                    # an EDMDc model's inputs enter through B, not Ψ
    m = int(jnp.shape(B)[-1]) if B is not None and not d.input_dim else d.input_dim
    want = {"x": (n,), "x0": (n,), "u": (m,)}
    for name, shape in shapes.items():
        if shape is None or (m == 0 and name in ("u", "U")):     # a state-only model ignores its inputs
            continue
        if name == "U":
            if len(shape) != 2 or shape[1] != m:
                raise ShapeError(f"{where}: U must be (T, {m}), one input row per step; got shape {shape}")
        elif shape != want[name]:
            raise ShapeError(f"{where}: {name} must have shape {want[name]}; got {shape}")


def rollout(model, x0, U):
    """Multi-step prediction, re-lifting the predicted state at every step.

    Args:
      model: a fitted :class:`EDMDModel` (or any model with ``predict``).
      x0: ``(n,)`` initial state.
      U: ``(T, m)`` inputs.

    Returns:
      ``(T + 1, n)`` predicted states, ``X[0] = x0``. Pure (``lax.scan``).
    """
    _check_step_shapes(model, "rollout", x0=jnp.shape(x0), U=jnp.shape(U))
    if hasattr(model, "rollout"):
        return model.rollout(x0, U)

    def _step(x, u):
        x_next = predict(model, x, u)
        return x_next, x_next

    x0 = jnp.asarray(x0)
    _, X = jax.lax.scan(_step, x0, jnp.asarray(U, x0.dtype))
    return jnp.concatenate([x0[None], X], axis=0)


def check_pairs(dictionary: Dictionary, X, U, X_next, U_next=None, where: str = "fit") -> None:
    """Host-side shape checks for snapshot pairs (raises :class:`ShapeError`)."""
    n, m = dictionary.state_dim, dictionary.input_dim
    rows, _ = V.check_matrix("X", X, cols=n, where=where)
    V.check_matrix("X_next", X_next, cols=n, rows=rows, where=where)
    if U is not None or m:
        if U is None:
            raise ShapeError(f"{where}: the dictionary uses {m} inputs; pass U of shape ({rows}, {m})")
        V.check_matrix("U", U, rows=rows, where=where)
        if np.shape(U)[1] != m:
            hint = (" (it takes no inputs: use a dictionary with inputs, or fit_edmdc for a linear input term)"
                    if not m else "")
            raise ShapeError(f"U in {where} must have {m} columns (the dictionary's input_dim{hint}); "
                             f"got shape {np.shape(U)}")
    if U_next is not None:
        V.check_matrix("U_next", U_next, rows=rows, cols=np.shape(U)[1], where=where)
    if rows < 1:
        raise ShapeError(f"{where}: need at least one snapshot pair; got 0")


def fit_edmd(dictionary: Dictionary, X, U, X_next, U_next=None, *, weights=None, rcond=None,
             ridge: float = 0.0, prior: EDMDModel | None = None, solver: str = "auto",
             structure=None) -> EDMDModel:
    """Fits (ACD-)EDMD on snapshot pairs, paper eq. 2.

    Args:
      dictionary: a dictionary with ``input_dim == U.shape[1]``.
      X: ``(M, n)`` states ``x_m``; U: ``(M, m)`` inputs ``u_m``.
      X_next: ``(M, n)`` successors ``x_{m+1}``.
      U_next: ``(M, m)`` next inputs ``u_{m+1}``; given, the square ``K (N, N)`` is fitted too.
      weights: ``(M,)`` optional pair weights.
      rcond, ridge, solver: see :class:`EDMDOptions`.
      prior: a model whose readout (and ``K``) the ridge pulls toward, e.g. fitted offline.
      structure: ``(m, n)`` booleans, input ``j`` may act on state ``i`` (see
        :class:`EDMDOptions`; e.g. :func:`koopjax.dictionaries.structure.finger_structure`).

    Returns:
      :class:`EDMDModel`. Pairs with a non-finite entry are masked out (``model.count``).

    Raises:
      ShapeError: inconsistent shapes. DataError: no finite pair left.
    """
    check_pairs(dictionary, X, U, X_next, U_next, where="fit_edmd")
    V.check_fit_options("fit_edmd", np.shape(X)[0], weights=weights, ridge=ridge, rcond=rcond)
    if prior is not None and not isinstance(prior, EDMDModel):
        raise ConfigError(f"fit_edmd: prior must be an EDMDModel (e.g. a fit on offline data) or None; got "
                          f"{type(prior).__name__} (online_predictions(..., prior='previous') anchors to the "
                          "previous window)")
    window = make_window(X, U, X_next, U_next, weights)
    if int(window.count()) == 0:
        raise DataError("fit_edmd: every snapshot pair has a non-finite entry or zero weight")
    options = EDMDOptions(rcond=rcond, ridge=float(ridge), solver=solver,
                          prior="fixed" if prior is not None else "zero",
                          structure=as_structure(structure, dictionary.input_dim, dictionary.state_dim,
                                                 "fit_edmd: structure"))
    prior_readout = None if prior is None else prior.readout
    prior_koopman = None if prior is None or U_next is None else prior.K
    model = _fit_jit(dictionary, window, options, prior_readout, U_next is not None, prior_koopman)
    warn_rank_loss("fit_edmd", model.rank, model.count, dictionary.dim, float(ridge), model.discarded_energy,
                   choose_route(window.capacity, dictionary.dim, solver), rcond)
    return model


_fit_jit = jax.jit(lambda d, w, o, p, k, pk: fit_window(d, w, o, p, with_koopman=k, prior_koopman=pk),
                   static_argnums=(2, 4))


def warn_rank_loss(where: str, rank, count, feature_dim: int, ridge: float, discarded, route: str,
                   rcond: float | None = None) -> None:
    """Issues one :class:`~koopjax.errors.RankWarning` if a host-level fit truncated its data.

    Called on the host after a fit (never inside jitted code). It warns when ``ridge == 0``,
    the kept rank is below ``min(count, feature_dim)`` *and* the discarded eigenvalues hold
    more of the Gram's trace than rounding alone puts there on the route used —
    ``feature_dim · eps`` for the Gram routes (``primal``, ``dual``), ``feature_dim · eps²``
    for ``svd`` (singular values round at ``eps · σ_1``) — so exactly collinear data (a
    repeated sample, a constant input) do not warn, while a direction the data has does.
    With ``ridge > 0`` nothing the precision resolves is truncated (the Tikhonov term shrinks
    weak directions).

    Args:
      where: the caller's name, for the message.
      rank, count: the fit's reported rank and pair count (scalars or batches).
      feature_dim: ``N``, the columns of the design matrix.
      ridge: the fit's ridge.
      discarded: the fit's ``discarded_energy`` (its dtype sets ``eps``).
      route: the route the fit took (:func:`~koopjax.estimators.linalg.choose_route`).
      rcond: the fit's tolerance (``None``: the default rule); an ``rcond`` already at what the
        svd route resolves is not advised again.
    """
    discarded = np.asarray(discarded)
    eps = float(np.finfo(discarded.dtype).eps)
    floor = int(feature_dim) * (eps * eps if route == "svd" else eps)
    if ridge > 0 or not rank_loss(rank, count, feature_dim) or float(np.max(discarded)) <= floor:
        return
    r, c = int(np.min(np.asarray(rank))), int(np.min(np.asarray(count)))
    svd_rcond = (10.0 * int(feature_dim) * eps) ** 2     # σ_i / σ_1 = 10 N eps, what an SVD of Ψ resolves
    if route == "svd" and rcond is not None and float(rcond) <= 1.01 * svd_rcond:
        advice = (f"rcond={float(rcond):.1e} is already what the svd route resolves in this precision, so the "
                  "discarded directions are below its reach: compute in float64 (jax_enable_x64)")
    elif route == "svd":
        advice = (f"rcond cuts the Gram's eigenvalues (σ² of the data); the svd route resolves them down to "
                  f"about {svd_rcond:.1e} of the largest: pass rcond={svd_rcond:.1e}")
    else:
        advice = (f"the {route} route forms the Gram, which squares the data's condition number: "
                  f"solver='svd', rcond={svd_rcond:.1e} keeps the directions down to σ/σ_1 = "
                  f"{np.sqrt(svd_rcond):.1e}" + (" (or compute in float64)" if eps > 1e-10 else ""))
    warnings.warn(f"{where}: the fit kept rank {r} of min(pairs={c}, features={int(feature_dim)}) = "
                  f"{min(c, int(feature_dim))}; the discarded directions hold {float(np.max(discarded)):.2e} of "
                  f"the Gram's trace (above the rounding level {floor:.1e}). If the data have them, {advice}; "
                  "or set ridge > 0 to regularise instead. Normalise the data's columns first if they are not "
                  "(Dictionary.with_bounds).", RankWarning, stacklevel=3)


class KoopmanSpectrum(NamedTuple):
    """Koopman eigen-decomposition of a fitted ``K`` (paper eq. 3).

    Attributes:
      eigenvalues: ``(N,)`` complex ``λ_n``.
      eigenvectors: ``(N, N)`` complex right eigenvectors ``η_n`` (columns), ``K η = λ η``.
      left_eigenvectors: ``(N, N)`` complex ``w_n`` (columns) scaled so ``w_nᵀ η_n = 1``.
      modes: ``(N, n)`` complex Koopman modes ``v_n = (w_nᵀ B)ᵀ`` in physical units (rows).
    """

    eigenvalues: np.ndarray
    eigenvectors: np.ndarray
    left_eigenvectors: np.ndarray
    modes: np.ndarray


def koopman_spectrum(model: EDMDModel) -> KoopmanSpectrum:
    """Eigenvalues, eigenvectors, eigenfunctions' coefficients and modes of ``K``.

    With ``φ_n(x, u) = Ψ(x, u) η_n`` the eigenfunctions, the one-step prediction is
    ``x̂_{t+1} = shift + scale ⊙ Σ_n λ_n φ_n(x_t, u_t) v_n`` (``scale``/``shift`` undo the
    normalisation, applied inside ``modes``; the shift is added separately).

    Not jittable: NumPy eigen-decomposition on the host (float64).

    Raises:
      DataError: the model has no square ``K`` (fit with ``U_next``) or no state selection.
    """
    if not isinstance(model, EDMDModel):
        raise ConfigError(f"koopman_spectrum: takes an EDMDModel (fit_edmd with U_next); got {type(model).__name__} "
                          "(an EDMDc model's linear part is model.A, its eigenvalues np.linalg.eigvals(model.A))")
    if model.K is None:
        raise DataError("koopman_spectrum: the model has no square K; fit it with U_next")
    idx = model.dictionary.state_features
    if idx is None:
        raise DataError("koopman_spectrum: the dictionary does not contain the raw states, "
                        "so B (state selection) is undefined; use include_state=True")
    K = np.asarray(model.K, np.float64)
    lam, eta = np.linalg.eig(K)
    w_t = np.linalg.inv(eta)  # rows are w_nᵀ with w_nᵀ η_n = 1
    n = model.dictionary.state_dim
    scale = np.asarray(model.dictionary.params["scale"], np.float64)[:n]
    modes = w_t[:, list(idx)] * scale[None, :]
    return KoopmanSpectrum(lam, eta, w_t.T, modes)


def eigenfunctions(model: EDMDModel, spectrum: KoopmanSpectrum, X, U=None):
    """Evaluates ``φ_n(x_m, u_m) = Ψ(x_m, u_m) η_n``: ``X (M, n)`` -> ``(M, N)`` complex.

    Raises:
      ShapeError: ``X`` is not ``(M, n)`` or ``U`` not ``(M, m)`` (one sample per row).
    """
    rows, _ = V.check_matrix("X", X, cols=model.dictionary.state_dim, where="eigenfunctions")
    if model.dictionary.input_dim:
        V.check_matrix("U", U, cols=model.dictionary.input_dim, rows=rows, where="eigenfunctions")
    Psi = np.asarray(_lift_pairs(model.dictionary, jnp.asarray(X), None if U is None else jnp.asarray(U)))
    return Psi @ spectrum.eigenvectors


class EDMDParams(NamedTuple):
    """Estimator parameters of EDMD: the model plus the fixed prior readout (if any)."""

    model: EDMDModel
    prior: jax.Array


def edmd_estimator(dictionary: Dictionary, *, rcond=None, ridge: float = 0.0, prior=None,
                   solver: str = "auto", structure=None) -> Estimator:
    """ACD-EDMD as an :class:`Estimator` (the online loop and the MPC use this).

    Args:
      dictionary: the dictionary; its arrays travel in the parameters, so one compiled
        ``fit`` serves every dictionary of the same spec.
      rcond, ridge, solver, structure: see :class:`EDMDOptions`.
      prior: ``None`` (ridge toward zero), ``"previous"`` (toward the previous window's
        readout — keeps ``N_T = 3`` well posed on noisy data) or an :class:`EDMDModel`
        (toward a fixed model, e.g. fitted offline; its dictionary must match).

    Returns:
      ``Estimator(init, fit, predict)`` whose params are :class:`EDMDParams`.
    """
    if isinstance(prior, str):
        if prior != "previous":
            raise ValueError(f"prior must be None, 'previous' or an EDMDModel; got {prior!r}")
        mode = "previous"
    else:
        mode = "zero" if prior is None else "fixed"
    options = EDMDOptions(rcond=rcond, ridge=float(ridge), prior=mode, solver=solver,
                          structure=as_structure(structure, dictionary.input_dim, dictionary.state_dim,
                                                 "edmd_estimator: structure"))
    n, N = dictionary.state_dim, dictionary.dim
    fixed = None if mode != "fixed" else jnp.asarray(prior.readout)

    def init(window: Window) -> EDMDParams:
        dtype = window.X.dtype
        zero = jnp.zeros((N, n), dtype)
        model = EDMDModel(jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype), dictionary),
                          zero, None, jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32),
                          jnp.zeros((), dtype), jnp.zeros((), dtype))
        return EDMDParams(model, zero if fixed is None else fixed.astype(dtype))

    return Estimator(init, _EDMDFit(options), _edmd_predict)


@dataclasses.dataclass(frozen=True)
class _EDMDFit:
    """``fit(params, window)`` of :func:`edmd_estimator`; hashable by its options."""

    options: EDMDOptions

    def __call__(self, params: EDMDParams, window: Window) -> EDMDParams:
        mode = self.options.prior
        prior = None if mode == "zero" else (params.model.readout if mode == "previous" else params.prior)
        model = fit_window(params.model.dictionary, window, self.options, prior)
        model = model._replace(rank=model.rank.astype(jnp.int32), count=model.count.astype(jnp.int32),
                               discarded_energy=model.discarded_energy.astype(window.X.dtype),
                               condition=model.condition.astype(window.X.dtype))
        return params._replace(model=model)


def _edmd_predict(params: EDMDParams, x, u):
    return predict(params.model, x, u)
