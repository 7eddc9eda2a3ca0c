"""Model designs of an evaluation sweep: a method, its dictionary and its hyper-parameters.

A :class:`Design` is a small hashable record. :func:`build_design` turns it into what the
sweep runs: an :class:`~koopjax.estimators.base.Estimator` (or, for ACD-EDMD with a ridge,
a dictionary for the sliding-window kernel route), the parameter pytree that varies from
design to design (normalisation, RBF centres, ridge) and a *group key*: the static part
(dictionary spec, solver options, closures). Designs with equal group keys have equal
shapes and one compiled function; the sweep stacks their arrays and ``vmap`` s over them.

Methods (``METHODS``):

* ``acd_edmd`` — EDMD with inputs in the dictionary (paper eq. 2), dictionaries
  ``gripper`` (paper §III-C, Hermite ``order``, tip ``coordinate``, ``cross_terms`` on/off),
  ``polynomial`` (total ``degree``, inputs by Kronecker product), ``rbf`` (thin-plate,
  ``n_centers`` random centres drawn with ``seed``) or ``acd`` (the generic ACD over any
  dataset's own states: one sub-space per state, Hermite up to ``order`` or, for a state
  marked periodic in ``spaces``, ``[1, sin θ] ⊗ [1, cos θ]``); ``ridge`` and ``prior``
  (``"none"`` / ``"previous"``) regularise the fit, ``rcond`` and ``solver`` choose the
  least-squares tolerance and route (:func:`koopjax.estimators.linalg.weighted_lstsq`);
* ``edmdc`` — Korda–Mezić ``z+ = A z + B u`` on a state-only ``identity``, ``polynomial``
  or ``rbf`` dictionary (``ridge``, ``rcond``, ``solver`` as above);
* ``sindy`` — discrete-time SINDy (LASSO ``alpha``);
* ``lstm`` — one-layer LSTM (``hidden`` units, ``num_steps`` Adam steps per window);
* ``persistence`` — ``x_{t+1} = x_t``, the floor every method must beat;
* ``acd_edmd_prior``, ``acd_edmd_gated``, ``acd_edmd_kalman`` — adaptive ACD-EDMD anchored to
  a prior fitted on the training dataset (:mod:`koopjax.estimators.adaptive`): ``ridge`` is
  ``λ``, ``prior_weight`` ``β``, ``threshold`` ``τ``, ``process_noise`` ``q``, ``noise`` ``r``
  (0: the offline residual variance), ``forgetting`` ``ρ``, ``anchor`` ``"prior"``/``"previous"``.

Adding a method: name it in :data:`METHODS` (and :data:`DICTIONARIES` if it has a
dictionary), add any new hyper-parameter as a :class:`Design` field with a default, list the
fields the method uses in :data:`METHOD_FIELDS` (they become config keys
``config.<method>.<field>`` through :func:`koopjax.evaluation.runner.base_config`), validate
them in :func:`validate_design` and build the estimator in :func:`build_design`.

Not jittable: builds Python objects (the built estimators are pure).
"""

from __future__ import annotations

import dataclasses
import itertools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from koopjax.dictionaries.base import Dictionary, DictionarySpec, canonical, make_dictionary, unique_terms
from koopjax.dictionaries.polynomial import identity_dictionary, polynomial_dictionary
from koopjax.dictionaries.rbf import rbf_dictionary
from koopjax.errors import ConfigError

ADAPTIVE_METHODS = ("acd_edmd_prior", "acd_edmd_gated", "acd_edmd_kalman")
METHODS = ("acd_edmd", "edmdc", "sindy", "lstm", "persistence") + ADAPTIVE_METHODS
DICTIONARIES = {"acd_edmd": ("gripper", "polynomial", "rbf", "acd"),
                "edmdc": ("identity", "polynomial", "rbf")}
DICTIONARIES.update({m: DICTIONARIES["acd_edmd"] for m in ADAPTIVE_METHODS})
ANCHORS = ("prior", "previous")
PRIORS = ("none", "previous")
SOLVERS = ("auto", "primal", "svd", "dual", "cholesky")  # koopjax.estimators.linalg.weighted_lstsq routes
COORDINATES = ("x", "y", "z")
SPACES = ("R", "S1")  # sub-spaces of the ``acd`` dictionary: Euclidean, angle
_AXES = COORDINATES


@dataclasses.dataclass(frozen=True)
class Design:
    """One model design (hashable).

    Attributes:
      method: one of :data:`METHODS`.
      dictionary: dictionary family for ``acd_edmd``/``edmdc`` (see :data:`DICTIONARIES`).
      order: Hermite order per finger coordinate (``gripper``).
      coordinate: tip coordinate spanning each finger's sub-workspace (``gripper``).
      cross_terms: keep the products of different fingers' coordinates (``gripper``).
      degree: total degree (``polynomial``).
      n_centers: number of thin-plate centres (``rbf``).
      seed: seed of the RBF centres (uniform in the normalised box ``[-1, 1]^n``).
      ridge: Tikhonov weight ``λ`` (EDMD/EDMDc).
      prior: ``"none"`` (ridge toward zero) or ``"previous"`` (toward the previous window).
      rcond: pseudo-inverse tolerance (None: the estimator's default).
      solver: least-squares route, one of :data:`SOLVERS` (``"auto"``: by shape).
      alpha: LASSO weight (SINDy).
      hidden, num_steps: LSTM size and Adam steps per window.
      spaces: sub-space of each state for the ``acd`` dictionary, space-separated ``R``
        (Euclidean) or ``S1`` (angle in radians: give it the bounds ``(-1, 1)``, i.e. no
        normalisation, as the generic evaluation does), e.g. ``"R R S1"``; empty:
        every state Euclidean.
      prior_weight, threshold, process_noise, noise, forgetting, directional, anchor: adaptive
        methods' ``β, τ, q, r, ρ, δ`` and anchor (see :func:`koopjax.estimators.adaptive.adaptive_estimator`).
    """

    method: str
    dictionary: str = ""
    order: int = 1
    coordinate: str = "z"
    cross_terms: bool = True
    degree: int = 2
    n_centers: int = 10
    seed: int = 0
    ridge: float = 0.0
    prior: str = "none"
    rcond: float | None = None
    solver: str = "auto"
    alpha: float = 1e-3
    hidden: int = 20
    num_steps: int = 100
    spaces: str = ""
    prior_weight: float = 0.0
    threshold: float = 0.0
    process_noise: float = 0.0
    noise: float = 0.0
    forgetting: float = 1.0
    directional: float = 0.0
    anchor: str = "prior"

    @property
    def label(self) -> str:
        """Short human-readable name used in tables and figures."""
        if self.method in ("acd_edmd", "edmdc"):
            if self.dictionary == "gripper":
                d = f"gripper[{self.coordinate}]^{self.order}" + ("" if self.cross_terms else " no-cross")
            elif self.dictionary == "polynomial":
                d = f"poly^{self.degree}"
            elif self.dictionary == "rbf":
                d = f"rbf[{self.n_centers}] s{self.seed}"
            elif self.dictionary == "acd":
                d = f"acd^{self.order}" + (f"[{self.spaces.replace(' ', ',')}]" if "S1" in self.spaces else "")
            else:
                d = self.dictionary
            reg = f" λ={self.ridge:g}" if self.ridge else ""
            reg += " prior=prev" if self.prior == "previous" else ""
            reg += f" rcond={self.rcond:g}" if self.rcond is not None else ""
            reg += f" {self.solver}" if self.solver != "auto" else ""
            name = "ACD-EDMD" if self.method == "acd_edmd" else "EDMDc"
            return f"{name} {d}{reg}"
        if self.method in ADAPTIVE_METHODS:
            d = Design(**{**self.to_dict(), "method": "acd_edmd", "ridge": 0.0, "prior": "none"}).label[len("ACD-EDMD "):]
            kind = self.method[len("acd_edmd_"):]
            parts = {"prior": f"λ={self.ridge:g} β={self.prior_weight:g}",
                     "gated": f"τ={self.threshold:g} λ={self.ridge:g}",
                     "kalman": f"q={self.process_noise:g} r={self.noise or 'offline'} ρ={self.forgetting:g} "
                               f"λ={self.ridge:g} β={self.prior_weight:g}"
                               + (f" δ={self.directional:g}" if self.directional else "")}[kind]
            anchor = " anchor=prev" if self.anchor == "previous" and kind != "kalman" else ""
            return f"ACD-EDMD {kind} {d} {parts}{anchor}"
        if self.method == "sindy":
            return f"SINDy α={self.alpha:g}"
        if self.method == "lstm":
            return f"LSTM h={self.hidden}"
        return "persistence"

    @property
    def display_method(self) -> str:
        """The method as the paper names it."""
        return {"acd_edmd": "ACD-EDMD", "edmdc": "EDMDc", "sindy": "SINDy", "lstm": "LSTM",
                "persistence": "persistence", "acd_edmd_prior": "ACD-EDMD prior",
                "acd_edmd_gated": "ACD-EDMD gated", "acd_edmd_kalman": "ACD-EDMD Kalman"}[self.method]

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def validate_design(design: Design, where: str = "config") -> None:
    """Raises :class:`ConfigError` naming the bad field of ``design``."""
    if design.method not in METHODS:
        raise ConfigError(f"{where}: unknown method {design.method!r}; choose from {', '.join(METHODS)}")
    if design.method in DICTIONARIES:
        allowed = DICTIONARIES[design.method]
        if design.dictionary not in allowed:
            raise ConfigError(f"{where}: unknown dictionary {design.dictionary!r} for method {design.method!r}; "
                              f"choose from {', '.join(allowed)}")
    if design.coordinate not in COORDINATES:
        raise ConfigError(f"{where}: unknown tip coordinate {design.coordinate!r}; choose x, y or z")
    if any(s not in SPACES for s in design.spaces.split()):
        raise ConfigError(f"{where}: spaces {design.spaces!r}: each state's sub-space must be one of "
                          f"{', '.join(SPACES)}, separated by spaces")
    if design.prior not in PRIORS:
        raise ConfigError(f"{where}: unknown prior {design.prior!r}; choose from {', '.join(PRIORS)}")
    if design.solver not in SOLVERS:
        raise ConfigError(f"{where}: unknown solver {design.solver!r}; choose from {', '.join(SOLVERS)}")
    if design.solver == "cholesky" and design.ridge <= 0:
        raise ConfigError(f"{where}: solver 'cholesky' needs ridge > 0 (design {design.label}); "
                          "use 'auto', 'primal' or 'dual' for ridge = 0")
    if design.rcond is not None and not (isinstance(design.rcond, (int, float)) and not isinstance(design.rcond, bool)
                                         and 0.0 < float(design.rcond) < 1.0):
        raise ConfigError(f"{where}: rcond must be none (the default tolerance) or a number in (0, 1); "
                          f"got {design.rcond!r}")
    if design.ridge < 0 or design.order < 1 or design.degree < 1 or design.n_centers < 1:
        raise ConfigError(f"{where}: need ridge >= 0, order >= 1, degree >= 1, n_centers >= 1; got {design}")
    if design.method in ADAPTIVE_METHODS:
        _validate_adaptive(design, where)
    if design.prior == "previous" and design.ridge <= 0:
        raise ConfigError(f"{where}: prior 'previous' pulls toward the previous fit through the ridge; "
                          f"set ridge > 0 (design {design.label})")


def _validate_adaptive(design: Design, where: str) -> None:
    if design.anchor not in ANCHORS:
        raise ConfigError(f"{where}: unknown anchor {design.anchor!r}; choose from {', '.join(ANCHORS)}")
    if design.method != "acd_edmd_gated" and design.ridge <= 0:
        raise ConfigError(f"{where}: {design.method} needs ridge > 0 (the prior precision λ I keeps the "
                          f"update well posed); got ridge={design.ridge}")
    if not (0 <= design.prior_weight <= 1 and design.threshold >= 0 and design.process_noise >= 0
            and design.noise >= 0 and 0 < design.forgetting <= 1 and 0 <= design.directional <= 1):
        raise ConfigError(f"{where}: {design.method} needs 0 <= prior_weight <= 1, threshold >= 0, "
                          f"process_noise >= 0, noise >= 0, 0 < forgetting <= 1 and 0 <= directional <= 1; "
                          f"got {design}")


def gripper_design_dictionary(n_fingers: int, coordinate: str, order: int, cross_terms: bool,
                              input_dim: int, state_names=None) -> Dictionary:
    """The gripper dictionary of paper §III-C, optionally without cross terms.

    With ``cross_terms=True`` this is :func:`koopjax.gripper_dictionary` (29 terms for the
    paper's rig). Without, ``D_ξ = [1, He_1(c_i) .. He_p(c_i) for each finger i]`` (no
    products of different fingers' coordinates), so ``D = [ξ, D_ξ \\ {1, c_i}, kron(u, D_ξ)]``
    has ``3n + n(p-1) + m(1 + np)`` terms (17 for the paper's rig).

    Returns:
      A :class:`Dictionary` with identity normalisation (the sweep sets the bounds).
    """
    from koopjax.dictionaries.gripper import gripper_dictionary

    if cross_terms:
        return gripper_dictionary(n_fingers, coordinate, input_dim=input_dim, order=order)
    n = 3 * n_fingers
    axis = _AXES.index(coordinate)
    coords = [3 * i + axis for i in range(n_fingers)]
    d_xi = [canonical(())] + [canonical(((c, "he", k),)) for k in range(1, order + 1) for c in coords]
    state = [canonical(((i, "pow", 1),)) for i in range(n)]
    extra = [t for t in d_xi if t != canonical(())]
    inputs = [canonical(f + ((n + j, "pow", 1),)) for j in range(input_dim) for f, _ in d_xi]
    names = tuple(state_names) if state_names is not None else tuple(
        f"{a}{i + 1}" for i in range(n_fingers) for a in _AXES)
    names = names + tuple(f"u{j + 1}" for j in range(input_dim))
    spec = DictionarySpec(n, input_dim, tuple(unique_terms(state + extra + inputs)), names,
                          label=f"gripper[{n_fingers}{coordinate}]^{order} no-cross")
    return make_dictionary(spec)


def build_dictionary(design: Design, state_dim: int, input_dim: int) -> Dictionary:
    """The (unnormalised) dictionary of an ``acd_edmd`` or ``edmdc`` design.

    Raises:
      ConfigError: the gripper dictionary needs ``3 · fingers`` states.
    """
    with_inputs = design.method != "edmdc"
    m = input_dim if with_inputs else 0
    if design.dictionary == "gripper":
        if state_dim % 3:
            raise ConfigError(f"dictionary 'gripper' needs 3 tip coordinates per finger; the data have "
                              f"{state_dim} states. Use 'polynomial' or 'rbf'.")
        return gripper_design_dictionary(state_dim // 3, design.coordinate, design.order, design.cross_terms, m)
    if design.dictionary == "polynomial":
        return polynomial_dictionary(state_dim, design.degree, m, basis="hermite",
                                     inputs="kron" if with_inputs else "none")
    if design.dictionary == "rbf":
        centers = np.random.default_rng(design.seed).uniform(-1.0, 1.0, (design.n_centers, state_dim))
        return rbf_dictionary(centers, input_dim=m, inputs="kron" if with_inputs else "none")
    if design.dictionary == "identity":
        return identity_dictionary(state_dim, 0)
    if design.dictionary == "acd":
        from koopjax.dictionaries.acd import acd_dictionary

        spaces = tuple(design.spaces.split()) or ("R",) * state_dim
        if len(spaces) != state_dim:
            raise ConfigError(f"dictionary 'acd': spaces {design.spaces!r} names {len(spaces)} sub-spaces for "
                              f"{state_dim} states")
        return acd_dictionary(spaces, design.order, m, include_state="S1" in spaces,
                              inputs="kron" if with_inputs else "none")
    raise ConfigError(f"unknown dictionary {design.dictionary!r}")


class BuiltDesign(NamedTuple):
    """What the sweep needs to run one design.

    Attributes:
      design: the :class:`Design`.
      route: ``"kernel"`` (ACD-EDMD without a sequential prior: every step at once; ridge > 0,
        or ridge 0 up to the kernel capacity limit),
        ``"vmap"`` (windows fitted in parallel) or ``"scan"`` (sequential; carries the fit).
      key: hashable static group key; equal keys share one compiled, vmapped call.
      static: the static objects of the group (estimator or dictionary spec).
      arrays: the pytree that varies within a group (stacked along a new axis 0).
      numerics: EDMD designs' least-squares settings as computed (``features``, ``ridge``,
        ``rcond`` with the default rule applied, ``rcond_rule``, ``solver``, ``route``); None
        for the baselines.
    """

    design: Design
    route: str
    key: Any
    static: Any
    arrays: Any
    numerics: dict | None = None


_ROUTE_NAMES = {"vmap": "per-window", "scan": "per-window, sequential", "jacobi": "kernel pseudo-inverse",
                "cholesky": "kernel Cholesky"}


def _numerics(design: Design, features: int, dtype, route: str) -> dict:
    """What a table needs to say how an EDMD design was solved (see :class:`BuiltDesign`)."""
    from koopjax.estimators.linalg import default_rcond

    given = design.rcond is not None
    rcond = float(design.rcond) if given else float(default_rcond(dtype, features))
    rule = "given" if given else "default 10·N·eps"
    if design.method in ADAPTIVE_METHODS:
        rule += ", the prior's fit"          # and a window solve without a ridge
    elif design.ridge > 0:                   # Tikhonov on the whole spectrum: no cut-off (linalg._filter)
        rcond, rule = None, "none: ridge > 0"
    return {"features": int(features), "ridge": float(design.ridge), "rcond": rcond, "rcond_rule": rule,
            "solver": design.solver, "route": _ROUTE_NAMES[route]}


def build_design(design: Design, state_dim: int, input_dim: int, *, state_bounds, input_bounds,
                 dtype=jnp.float32, kernel: bool = True, prior_window=None,
                 kernel_capacity: int | None = None) -> BuiltDesign:
    """Builds an estimator for ``design`` on data with ``state_dim`` states and ``input_dim`` inputs.

    Args:
      design: the design.
      state_dim, input_dim: ``n`` and ``m``.
      state_bounds, input_bounds: ``(lo, hi)`` normalisation boxes (physical units).
      dtype: dtype of the arrays.
      kernel: allow the kernel route (one-step predictions only; no rollout).
      prior_window: every training pair as a :class:`~koopjax.estimators.base.Window`; the
        adaptive methods fit their prior on it (in the design's normalisation).
      kernel_capacity: the window capacity the sweep will use. With it, ACD-EDMD at
        ``ridge = 0`` (``solver="auto"``) takes the kernel route's LAPACK-free pseudo-inverse
        where ``online_predictions`` would (:func:`koopjax.online.loop.auto_takes_kernel`:
        capacity at most ``AUTO_KERNEL_MAX["jacobi"]``); without it, the per-window route.

    Returns:
      :class:`BuiltDesign`.

    Raises:
      ConfigError: an invalid design, or an adaptive method without ``prior_window``.
    """
    from koopjax.estimators.edmd import edmd_estimator
    from koopjax.estimators.edmdc import edmdc_estimator
    from koopjax.estimators.linalg import default_rcond
    from koopjax.models import lstm_estimator, persistence_estimator, sindy_estimator
    from koopjax.online.loop import auto_takes_kernel

    validate_design(design)
    cast = lambda tree: jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype), tree)
    if design.method in ADAPTIVE_METHODS:
        return _build_adaptive(design, state_dim, input_dim, state_bounds, input_bounds, cast, prior_window, dtype)
    if design.method in ("acd_edmd", "edmdc"):
        d = build_dictionary(design, state_dim, input_dim)
        d = d.with_bounds(state_bounds, input_bounds if design.method == "acd_edmd" else None)
        d = cast(d)
        if design.method == "acd_edmd" and kernel and design.prior == "none" and design.solver == "auto":
            exact = (design.ridge == 0 and kernel_capacity is not None
                     and auto_takes_kernel("auto", 0.0, kernel_capacity))
            if design.ridge > 0 or exact:
                solver = "jacobi" if exact else "cholesky"
                rcond = default_rcond(dtype, d.dim) if design.rcond is None else design.rcond
                arrays = (d, jnp.asarray(design.ridge, dtype), jnp.asarray(rcond, dtype))
                return BuiltDesign(design, "kernel", ("kernel", d.spec, solver), d.spec, arrays,
                                   _numerics(design, d.dim, dtype, solver))
        if design.method == "acd_edmd":
            est = edmd_estimator(d, rcond=design.rcond, ridge=design.ridge,
                                 prior="previous" if design.prior == "previous" else None,
                                 solver=design.solver)
            route = "scan" if design.prior == "previous" else "vmap"
            key = ("edmd", d.spec, est.fit, route)
        else:
            est = edmdc_estimator(d, rcond=design.rcond, ridge=design.ridge, solver=design.solver)
            route = "vmap"
            key = ("edmdc", d.spec, est.fit, route)
        return BuiltDesign(design, route, key, est, None, _numerics(design, d.dim, dtype, route))
    # Baseline estimators are closures: reuse one per design so repeated sweeps hit the jit cache.
    key = (design.method, design.alpha, design.hidden, design.num_steps)
    est = _BASELINES.get(key)
    if est is None:
        if design.method == "sindy":
            est = sindy_estimator(alpha=design.alpha)
        elif design.method == "lstm":
            est = lstm_estimator(hidden=design.hidden, num_steps=design.num_steps)
        else:
            est = persistence_estimator()
        _BASELINES[key] = est
    return BuiltDesign(design, "vmap", key, est, None)


_BASELINES: dict = {}


def _build_adaptive(design, state_dim, input_dim, state_bounds, input_bounds, cast, prior_window,
                    dtype) -> BuiltDesign:
    from koopjax.estimators.adaptive import jit_prior_from_window, adaptive_estimator, sequential

    if prior_window is None:
        raise ConfigError(f"method {design.method!r} fits its prior on a training dataset: pass --train DIR "
                          f"(or set config.train_data)")
    d = cast(build_dictionary(design, state_dim, input_dim).with_bounds(state_bounds, input_bounds))
    window = cast(prior_window)
    prior = jit_prior_from_window(d, window, _prior_options(design))
    kind = design.method[len("acd_edmd_"):]
    est = adaptive_estimator(d, prior, kind, prior_weight=design.prior_weight, ridge=design.ridge,
                             threshold=design.threshold, process_noise=design.process_noise,
                             noise=design.noise or None, forgetting=design.forgetting,
                             directional=design.directional,
                             anchor=design.anchor, rcond=design.rcond)
    route = "scan" if sequential(kind, design.anchor) else "vmap"
    return BuiltDesign(design, route, ("adaptive", d.spec, est.fit, route), est, None,
                       _numerics(design, d.dim, dtype, route))


def _prior_options(design: Design):
    from koopjax.estimators.edmd import EDMDOptions

    return EDMDOptions(rcond=design.rcond)


# ----------------------------------------------------------------------------- from configs

_DESIGN_FIELDS = {f.name for f in dataclasses.fields(Design)}


def _as_tuple(value) -> tuple:
    """A config value as a tuple; strings are split at commas (``--config.methods=a,b``)."""
    if isinstance(value, str):
        return tuple(_literal(v.strip()) for v in value.split(",") if v.strip())
    if isinstance(value, (list, tuple)):
        return tuple(x for v in value for x in (_as_tuple(v) if isinstance(v, str) else (v,)))
    return (value,)


def _literal(text: str):
    """Numbers and booleans from override text; any other word stays a string (``"none"``)."""
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return {"true": True, "false": False}.get(text.lower(), text)


def expand_grid(method: str, grid) -> list[Design]:
    """All designs of ``method`` in the Cartesian product of a grid ``{field: values}``.

    Args:
      method: one of :data:`METHODS`.
      grid: mapping from :class:`Design` field names to a value or a sequence of values
        (``"dictionary"`` included).

    Raises:
      ConfigError: unknown method or field, or an invalid combination.
    """
    if method not in METHODS:
        raise ConfigError(f"unknown method {method!r}; choose from {', '.join(METHODS)}")
    grid = dict(grid or {})
    unknown = sorted(set(grid) - _DESIGN_FIELDS)
    if unknown:
        raise ConfigError(f"method {method!r}: unknown design field(s) {unknown}; known: {sorted(_DESIGN_FIELDS - {'method'})}")
    keys = sorted(grid)
    designs = []
    for values in itertools.product(*(_as_tuple(grid[k]) for k in keys)):
        kw = dict(zip(keys, values))
        if "prior" in kw and kw["prior"] is None:  # ``--config.acd_edmd.prior=none`` parses to None
            kw["prior"] = "none"
        if isinstance(kw.get("rcond"), str) and kw["rcond"].lower() in ("none", "null", ""):
            kw["rcond"] = None
        if "cross_terms" in kw and isinstance(kw["cross_terms"], str):
            kw["cross_terms"] = kw["cross_terms"].lower() in ("true", "1", "yes")
        design = Design(method=method, **kw)
        if design.prior == "previous" and design.ridge == 0 and any(r > 0 for r in _as_tuple(grid.get("ridge", 0.0))):
            continue  # a grid crossing ridge 0 with the 'previous' prior: that pair has no meaning
        validate_design(design, where=f"method {method!r}")
        designs.append(design)
    # Irrelevant fields can repeat a design (e.g. an rbf seed for a gripper design): keep one.
    return list(dict.fromkeys(_canonical(d) for d in designs))


# The Design fields each method uses (its config keys); dictionary-specific fields are added
# from DICTIONARY_FIELDS by the design's dictionary.
METHOD_FIELDS = {
    "acd_edmd": ("dictionary", "ridge", "rcond", "solver", "prior"),
    "edmdc": ("dictionary", "ridge", "rcond", "solver"),
    "sindy": ("alpha",),
    "lstm": ("hidden", "num_steps"),
    "persistence": (),
    "acd_edmd_prior": ("dictionary", "ridge", "rcond", "prior_weight", "anchor"),
    "acd_edmd_gated": ("dictionary", "ridge", "rcond", "threshold", "anchor"),
    "acd_edmd_kalman": ("dictionary", "ridge", "rcond", "prior_weight", "process_noise", "noise", "forgetting",
                        "directional"),
}
DICTIONARY_FIELDS = {"gripper": ("order", "coordinate", "cross_terms"), "polynomial": ("degree",),
                     "rbf": ("n_centers", "seed"), "identity": (), "acd": ("order", "spaces")}


def _canonical(d: Design) -> Design:
    """Resets the fields a design does not use, so duplicates collapse."""
    keep = set(METHOD_FIELDS.get(d.method, ()))
    if "dictionary" in keep:
        keep |= set(DICTIONARY_FIELDS.get(d.dictionary, ()))
    return dataclasses.replace(Design(method=d.method), **{k: getattr(d, k) for k in keep})


def designs_from_config(config) -> list[Design]:
    """Designs of a config: for every name in ``config.methods`` the grid ``config.<method>``.

    Raises:
      ConfigError: unknown method names, fields or values.
    """
    methods = _as_tuple(config.methods)
    if not methods:
        raise ConfigError("config.methods is empty; name at least one of " + ", ".join(METHODS))
    out = []
    for method in methods:
        if method not in METHODS:
            raise ConfigError(f"config.methods: unknown method {method!r}; choose from {', '.join(METHODS)}")
        grid = config.get(method, None)
        grid = grid.to_dict() if hasattr(grid, "to_dict") else dict(grid or {})
        out += expand_grid(method, grid)
    return list(dict.fromkeys(out))
