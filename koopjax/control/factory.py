"""Building the Alg. 1 controller from a config (the run loop's and the grasp driver's entry).

The defaults are those of ``configs/grasp.py`` (blocks ``mpc``, ``edmd``, ``sindy``,
``reference`` and ``dtype``); a controller config may override any key of those blocks and
choose ``method`` (``online_acd_edmd``, ``online_sindy``, or, with given parameters,
``offline_acd_edmd`` and ``adaptive_acd_edmd``). For example, in a rig config::

    c.controller.name = "mpc"
    c.controller.method = "online_acd_edmd"
    c.controller.mpc = ml_collections.ConfigDict(dict(n_t=5, horizon=3))
    c.controller.reference = ml_collections.ConfigDict(dict(
        kind="waypoints", waypoint_times_s=(0.0, 6.0), waypoints_mm=((...9 values...), (...))))

``adaptive_acd_edmd`` refits on every window like ``online_acd_edmd`` but anchored to a model
fitted offline (``K = argmin ‖ΨK - Y‖² + λ‖K - K₀‖²``, ``λ = adaptive.ridge``; with
``adaptive.estimator = "recursive"``, ``K₀`` is the previous step's model, started from the
offline one), runs the MPC
of ``mpc`` with the keys of ``adaptive.mpc`` laid over it (its trust region, rate limit,
horizon...) and tracks ``reference`` with the keys of ``adaptive.reference`` laid over it (its
schedule's duties, and a ``plates`` entry per plate), so the paper's rows keep their
controller and their desired trajectory. A rig config that changes
``reference.schedule_duties`` for every method sets ``adaptive.reference.schedule_duties``
too, and clears or sets ``adaptive.reference.plates`` for its plate.

Not jittable: builds closures and reads config files; jit the returned ``step`` yourself
(once, before the actuators are enabled).
"""

from __future__ import annotations

import warnings

import jax.numpy as jnp
import numpy as np

from koopjax.control.controller import cast_floating, online_mpc_controller
from koopjax.control.interface import Controller
from koopjax.control.mpc import shooting_mpc
from koopjax.control.references import tracking_weights, waypoint_reference
from koopjax.control.uncertainty import leverage_uncertainty
from koopjax.errors import ConfigError
from koopjax.plants.params import PLATES

# Fewer offline pairs than this many per feature is too little for the prior (the simulator's
# unloaded protocol gives 512 pairs for 29 features); make_controller warns.
MIN_PRIOR_PAIRS_PER_FEATURE = 10
CONTROLLER_METHODS = ("online_acd_edmd", "online_sindy", "offline_acd_edmd", "adaptive_acd_edmd")
PRIOR_METHODS = ("offline_acd_edmd", "adaptive_acd_edmd")  # need a model fitted offline
# "prior": anchored to the offline model at every step; "recursive": anchored to the last
# step's model, started from the offline one (what the windows taught it is kept); "gated" and
# "kalman": koopjax.estimators.adaptive's information-gated update and Kalman tracker, started
# from the offline fit and its Gram.
ADAPTIVE_ESTIMATORS = ("prior", "recursive", "bayesian", "gated", "kalman")
# Keys of a reference block that a ``plates`` entry may not change: the cost (one compiled
# controller serves every plate) and the entries themselves.
SHARED_REFERENCE_KEYS = ("plates", "tracked", "weight_mm")
STATE_DIM, INPUT_DIM = 9, 2  # three tips (x, y, z) and two boards: what the gripper dictionary lifts


def default_config():
    """The controller blocks of ``configs/grasp.py`` (a fresh ConfigDict)."""
    from koopjax.config import load_config

    return load_config("grasp")


# Keys whose value is a mapping by name (plate names), laid over as a whole rather than key by key.
WHOLE_VALUE_KEYS = ("plates",)


def _lay_over(base, value, where: str) -> None:
    """Sets ``value``'s keys in ``base`` in place, recursing into nested blocks; a key ``base`` lacks is an error."""
    for key in value.keys():
        path = f"{where}.{key}" if where else key
        if key not in base:
            raise ConfigError(f"controller config: unknown key {path} (known: {', '.join(sorted(base.keys()))})")
        sub = value[key]
        if hasattr(sub, "keys") and hasattr(base[key], "keys") and key not in WHOLE_VALUE_KEYS:
            _lay_over(base[key], sub, path)
        else:
            base[key] = sub


def merged_config(controller_config=None):
    """``configs/grasp.py`` with the blocks and keys of ``controller_config`` laid over it.

    Nested blocks merge key by key at every depth (``adaptive.mpc.initial_duty`` alone changes
    that key and keeps the rest of ``adaptive.mpc``); a ``plates`` entry replaces the block's
    ``plates`` as a whole (:data:`WHOLE_VALUE_KEYS`).

    Raises:
      ConfigError: a key that the grasp config does not define (a typo), with its dotted path.
    """
    base = default_config()
    if controller_config is None:
        return base
    own = ("name", "duty", "method", "prior_data", "prior_interrupted")   # the run loop's own keys, read apart
    _lay_over(base, {k: controller_config[k] for k in controller_config.keys() if k not in own}, "")
    return base


def config_dtype(config):
    """The float dtype named by ``config.dtype`` (``float64`` needs x64 enabled)."""
    import jax

    name = str(config.get("dtype", "float32"))
    if name not in ("float32", "float64"):
        raise ConfigError(f"config: dtype must be 'float32' or 'float64'; got {name!r}")
    if name == "float64" and not jax.config.read("jax_enable_x64"):
        raise ConfigError("config: dtype float64 needs JAX_ENABLE_X64=1 in the environment")
    return jnp.dtype(name)


def gripper_model_dictionary(config):
    """The paper's 29-term gripper dictionary with the config's fixed normalisation bounds.

    Each tip coordinate is mapped affinely from its workspace bounds (``edmd.xy_bounds_mm``
    for x and y, ``edmd.z_bounds_mm`` for z, plate frame) to ``[-1, 1]``, and the duties
    from the PWM box, so products of coordinates stay O(1) in float32.
    """
    from koopjax.dictionaries import gripper_dictionary

    e = config.edmd
    names = [f"{a}{i}" for i in (1, 2, 3) for a in "xyz"]
    lo = np.array([(e.z_bounds_mm if n[0] == "z" else e.xy_bounds_mm)[0] for n in names], float)
    hi = np.array([(e.z_bounds_mm if n[0] == "z" else e.xy_bounds_mm)[1] for n in names], float)
    return gripper_dictionary().with_bounds((lo, hi), (config.mpc.u_min, config.mpc.u_max))


def model_structure(config, method: str):
    """The input structure ``method``'s fits respect, or None.

    ``config.input_fingers`` says which fingers each board drives (``"1,3;2"``: board 1
    fingers 1 and 3, board 2 finger 2, the rig of ``DESIGN.md`` §3); ``edmd.structured``
    (the paper's methods) or ``adaptive.structured`` (``adaptive_acd_edmd``, its offline
    prior included) switches it on. See :mod:`koopjax.dictionaries.structure`.

    Raises:
      ConfigError: a malformed ``input_fingers``.
    """
    from koopjax.dictionaries.structure import finger_structure

    block = config.get("adaptive", None) if method == "adaptive_acd_edmd" else config.get("edmd", None)
    if block is None or not bool(block.get("structured", False)):
        return None
    return finger_structure(_input_fingers(config), n_fingers=STATE_DIM // 3, where="config: input_fingers")


def admissibility_check(config, method: str, predict):
    """The refit check of ``method``, or None: with ``adaptive.monotone`` (``adaptive_acd_edmd`` only),
    a refit in which a board's duty would lower the tip ``z`` of a finger it drives is
    discarded (see :mod:`koopjax.control.admissible`; boards and fingers from ``input_fingers``).
    """
    from koopjax.control.admissible import finger_gain_signs, input_gain_check

    if method != "adaptive_acd_edmd" or not bool(config.adaptive.get("monotone", False)):
        return None
    return input_gain_check(predict, finger_gain_signs(_input_fingers(config)), INPUT_DIM,
                            steps=int(mpc_block(config, method).horizon))


def _input_fingers(config) -> list:
    """``config.input_fingers`` (``"1,3;2"``) as ``[[1, 3], [2]]``; ConfigError if malformed."""
    text = str(config.get("input_fingers", "1,3;2"))
    try:
        boards = [[int(f) for f in part.split(",") if f.strip()] for part in text.split(";")]
    except ValueError as err:
        raise ConfigError(f"config: input_fingers must read like '1,3;2' (fingers per board, boards "
                          f"separated by ';'); got {text!r}") from err
    if len(boards) != INPUT_DIM:
        raise ConfigError(f"config: input_fingers names {len(boards)} board(s); the gripper has {INPUT_DIM} "
                          f"(e.g. '1,3;2'); got {text!r}")
    return boards


def _fraction_or_none(block, key: str, where: str):
    """``block[key]`` as ``None`` (0, off) or a float in ``(0, 1]``; ConfigError naming ``where.key``."""
    value = float(block.get(key, 0.0) or 0.0)
    if not 0.0 <= value <= 1.0:
        raise ConfigError(f"config: {where}.{key} must be 0 (off) or in (0, 1] (fraction of the PWM box); got {value}")
    return value if value > 0.0 else None


def _box_duty(block, key: str, where: str, none_means: str):
    """``block[key]``: ``None`` or a duty in the block's ``[u_min, u_max]``, as a float.

    Raises:
      ConfigError: a duty outside the box, naming ``where.key`` and what ``None`` means.
    """
    duty = block.get(key, None)
    if duty is None:
        return None
    lo, hi = float(block.u_min), float(block.u_max)
    if not lo <= float(duty) <= hi:
        raise ConfigError(f"config: {where}.{key} must be None ({none_means}) or a duty in [{lo}, {hi}]; got {duty}")
    return float(duty)


def _effort_reference(block, where: str) -> float:
    """``effort_duty`` of an MPC block as a fraction of the PWM box (0 = ``u_min``, the default).

    Raises:
      ConfigError: a duty outside ``[u_min, u_max]``.
    """
    duty = _box_duty(block, "effort_duty", where, "u_min")
    if duty is None:
        return 0.0
    lo, hi = float(block.u_min), float(block.u_max)
    return (duty - lo) / (hi - lo)


def _adaptive_overlay(config, method: str, block: str):
    """``config[block]``, with ``config.adaptive[block]`` laid over it for the adaptive method.

    Raises:
      ConfigError: a key of ``adaptive.<block>`` that ``<block>`` does not define.
    """
    base = config[block].copy_and_resolve_references()
    if method != "adaptive_acd_edmd" or "adaptive" not in config:
        return base
    overrides = config.adaptive.get(block, None) or {}
    for key in overrides.keys():
        if key not in base:
            raise ConfigError(f"config: unknown key adaptive.{block}.{key} (it overrides {block}; known: "
                              f"{', '.join(sorted(base.keys()))})")
        base[key] = overrides[key]
    return base


def mpc_block(config, method: str):
    """The MPC settings of ``method``: ``config.mpc``, with ``config.adaptive.mpc`` over it for the adaptive method.

    Raises:
      ConfigError: a key of ``adaptive.mpc`` that ``mpc`` does not define.
    """
    return _adaptive_overlay(config, method, "mpc")


def reference_block(config, method: str | None, plate: str | None = None):
    """The desired-trajectory settings of ``method`` on ``plate``.

    ``config.reference``, with ``config.adaptive.reference`` over it for the adaptive method
    (``method=None``: the shared block), then the block's ``plates[plate]`` over that: the
    keys of the trajectory one plate (one gripper) changes, e.g. its schedule's duties; the
    cost's keys (``tracked``, ``weight_mm``) are the same on every plate, since one compiled
    controller serves all of them. ``plate=None`` leaves ``plates`` unapplied.

    The paper's rows and the baselines keep ``config.reference`` (whose ``plates`` is empty in
    ``configs/grasp.py``); the adaptive method may track its own (chosen on training seeds,
    like ``adaptive.mpc``).

    Raises:
      ConfigError: a key of ``adaptive.reference`` that ``reference`` does not define, a
        ``plates`` entry that is not a known plate, or a key in it that ``reference`` does
        not define or that is not per plate (:data:`SHARED_REFERENCE_KEYS`).
    """
    r = _adaptive_overlay(config, method or "", "reference")
    plates = r.get("plates", None) or {}
    where = "adaptive.reference" if method == "adaptive_acd_edmd" and "adaptive" in config else "reference"
    for name in plates.keys():
        if name not in PLATES:
            raise ConfigError(f"config: {where}.plates.{name}: unknown plate (known: {', '.join(sorted(PLATES))})")
        for key in plates[name].keys():
            if key not in r or key in SHARED_REFERENCE_KEYS:
                per_plate = sorted(k for k in r.keys() if k not in SHARED_REFERENCE_KEYS)
                raise ConfigError(f"config: {where}.plates.{name}.{key}: not a per-plate key of reference "
                                  f"(per plate: {', '.join(per_plate)})")
    if plate is not None and plate in plates:
        for key, value in plates[plate].items():
            r[key] = value
    return r


_MISSING = object()


def _at(config, path: str):
    """``config`` at the dotted ``path`` (references resolved), or ``_MISSING``."""
    node = config
    for part in path.split("."):
        if not hasattr(node, "keys") or part not in node:
            return _MISSING
        node = node[part]
    return node.copy_and_resolve_references().to_dict() if hasattr(node, "copy_and_resolve_references") else node


def _same(a, b) -> bool:
    try:
        return bool(np.all(np.asarray(a, dtype=object) == np.asarray(b, dtype=object))) and np.shape(a) == np.shape(b)
    except (TypeError, ValueError):
        return a == b


def unused_settings(config, method: str, plate: str | None = None, defaults=None) -> list[tuple[str, str]]:
    """Settings changed from ``defaults`` that ``method`` on ``plate`` does not read.

    A key can be set at several levels: ``mpc.K`` under ``adaptive.mpc.K`` (the adaptive
    method's own block), ``reference.K`` under ``adaptive.reference.K``, and either under the
    plate's entry ``….plates.<plate>.K``. The method reads the most specific level that
    defines the key; a change at a less specific level is then silently unused
    (``--config.controller.mpc.horizon=4`` with ``adaptive_acd_edmd``, whose ``adaptive.mpc``
    sets ``horizon``). A change at the level that is read is never listed.

    Args:
      config: a config with the blocks of ``configs/grasp.py`` (``merged_config`` for a rig).
      method: the controller method.
      plate: the plate, or None to leave the ``plates`` entries out.
      defaults: the config to compare with (default: :func:`default_config`).

    Returns:
      ``[(changed_key, key_read_instead)]``, dotted, in block order.
    """
    defaults = default_config() if defaults is None else defaults
    adaptive = method == "adaptive_acd_edmd" and "adaptive" in config
    out = []
    for block in ("mpc", "reference"):
        base = config.get(block, None)
        if base is None:
            continue
        own = config.adaptive.get(block, None) if adaptive else None
        own = own if own is not None else {}
        plates_at = f"adaptive.{block}.plates" if "plates" in own else f"{block}.plates"
        plates = _at(config, plates_at) if block == "reference" else _MISSING
        plate_keys = plates.get(plate, {}) if plate is not None and isinstance(plates, dict) else {}
        for key in base.keys():
            if key == "plates":
                continue
            chain = [f"{block}.{key}"] + ([f"adaptive.{block}.{key}"] if key in own else [])
            chain += [f"{plates_at}.{plate}.{key}"] if key in plate_keys else []
            read = chain[-1]
            if _same(_at(config, read), _at(defaults, read)):
                out += [(path, read) for path in chain[:-1]
                        if not _same(_at(config, path), _at(defaults, path))]
    return out


def warn_unused_settings(config, method: str, plates, *, prefix: str = "", defaults=None) -> list[str]:
    """Warns (:class:`~koopjax.errors.UnusedSettingWarning`) of every :func:`unused_settings` pair.

    Args:
      config, method: as :func:`unused_settings`.
      plates: the plates the method will run on.
      prefix: the block's path in the command's own config (``"controller."`` for a rig).
      defaults: as :func:`unused_settings`.

    Returns:
      The messages, one per changed key.
    """
    from koopjax.errors import UnusedSettingWarning

    defaults = default_config() if defaults is None else defaults
    found: dict[tuple[str, str], list[str]] = {}
    for plate in plates:
        for pair in unused_settings(config, method, plate, defaults):
            found.setdefault(pair, []).append(plate)
    messages = []
    for (changed, read), where in found.items():
        on = f" on the {' and '.join(where)} plate{'s' if len(where) > 1 else ''}" if ".plates." in read else ""
        messages.append(f"{prefix}{changed} is set, but {method} reads {prefix}{read}{on} "
                        f"(= {_at(config, read)!r}) instead: set --config.{prefix}{read}=... to change what it uses")
    for msg in messages:
        warnings.warn(msg, UnusedSettingWarning, stacklevel=2)
    return messages


def adaptive_settings(config) -> tuple[str, float]:
    """``(config.adaptive.estimator, config.adaptive.ridge)``: which anchor, and its weight ``λ`` (> 0)."""
    a = config.get("adaptive", None)
    if a is None:
        raise ConfigError("config: adaptive_acd_edmd needs an 'adaptive' block (see koopjax/configs/grasp.py)")
    estimator = str(a.get("estimator", "prior"))
    if estimator not in ADAPTIVE_ESTIMATORS:
        raise ConfigError(f"config: adaptive.estimator must be one of {', '.join(ADAPTIVE_ESTIMATORS)}; "
                          f"got {estimator!r}")
    ridge = float(a.ridge)
    if not ridge > 0.0:
        raise ConfigError(f"config: adaptive.ridge must be > 0 (the pull toward the offline model); got {ridge}")
    return estimator, ridge


def adaptive_estimator_for(config, prior):
    """The gated or Kalman estimator of ``config.adaptive`` on ``prior`` (a ``GaussianPrior``).

    ``adaptive.ridge`` is their ``λ`` (per summed squared feature, see
    :mod:`koopjax.estimators.adaptive`), ``adaptive.threshold`` the gate ``τ``,
    ``adaptive.process_noise`` / ``adaptive.forgetting`` the tracker's ``q`` / ``ρ``; the
    measurement noise is the offline fit's residual variance.
    """
    from koopjax.estimators.adaptive import adaptive_estimator

    kind, ridge = adaptive_settings(config)
    a = config.adaptive
    try:
        kind, beta = ("prior", float(a.get("prior_weight", 0.0))) if kind == "bayesian" else (kind, 0.0)
        return adaptive_estimator(gripper_model_dictionary(config), prior, kind, ridge=ridge, prior_weight=beta,
                                  threshold=float(a.get("threshold", 0.0)),
                                  process_noise=float(a.get("process_noise", 0.0)),
                                  forgetting=float(a.get("forgetting", 1.0)))
    except ConfigError as err:
        raise ConfigError(f"config: adaptive block: {err}") from err


def adaptive_initial_params(config, model, prior=None):
    """``adaptive_acd_edmd``'s starting parameters for one offline fit (one plate), in the config's dtype.

    Args:
      config: a grasp config.
      model: the offline ``EDMDModel``.
      prior: its ``GaussianPrior`` (``fit_prior`` on the same pairs); needed by ``gated`` and
        ``kalman``.

    Returns:
      ``EDMDParams`` (``prior``, ``recursive``) or ``AdaptiveParams`` (``gated``, ``kalman``).
    """
    from koopjax.estimators.edmd import EDMDParams
    from koopjax.online.buffer import buffer_init, buffer_window

    dtype = config_dtype(config)
    kind, _ = adaptive_settings(config)
    if kind in ("prior", "recursive"):
        model = model._replace(K=None)
        params = EDMDParams(model, model.readout)
    else:
        if prior is None:
            raise ConfigError(f"config: adaptive.estimator {kind!r} needs the offline fit's GaussianPrior")
        n_t = int(mpc_block(config, "adaptive_acd_edmd").n_t)
        params = adaptive_estimator_for(config, prior).init(buffer_window(buffer_init(n_t, STATE_DIM, INPUT_DIM,
                                                                                      dtype), n_t))
    return cast_floating(params, dtype)


def _check_adaptive_structure(config, estimator: str) -> None:
    """ConfigError if ``adaptive.structured`` is set for an estimator that takes no input structure."""
    if estimator in ("bayesian", "gated", "kalman") and model_structure(config, "adaptive_acd_edmd") is not None:
        raise ConfigError(f"config: adaptive.structured is for the prior and recursive estimators; "
                          f"{estimator!r} does not take an input structure")


def estimator_for(config, method: str, prior_model=None, offline_prior=None):
    """The estimator of ``method`` configured by ``config.edmd`` / ``config.sindy`` / ``config.adaptive``.

    Args:
      config: a config with the blocks of ``configs/grasp.py``.
      method: one of :data:`CONTROLLER_METHODS`.
      prior_model: the offline :class:`~koopjax.estimators.edmd.EDMDModel` that
        ``adaptive_acd_edmd`` is anchored to (its readout; the plate's own is swapped in
        through the parameters).
      offline_prior: its ``GaussianPrior``, for ``adaptive.estimator`` ``gated`` / ``kalman``.
    """
    if method == "adaptive_acd_edmd":
        from koopjax.estimators.edmd import edmd_estimator

        if prior_model is None:
            raise ConfigError("adaptive_acd_edmd needs a prior model (fitted offline, as offline_acd_edmd's)")
        estimator, ridge = adaptive_settings(config)
        if estimator in ("bayesian", "gated", "kalman"):
            _check_adaptive_structure(config, estimator)
            if offline_prior is None:
                raise ConfigError(f"config: adaptive.estimator {estimator!r} needs the offline fit's GaussianPrior")
            return adaptive_estimator_for(config, offline_prior)
        return edmd_estimator(gripper_model_dictionary(config), rcond=config.edmd.rcond, ridge=ridge,
                              prior="previous" if estimator == "recursive" else prior_model,
                              structure=model_structure(config, method))
    if method in ("online_acd_edmd", "offline_acd_edmd"):
        from koopjax.estimators.edmd import edmd_estimator

        prior = str(config.edmd.get("prior", "none"))
        if prior not in ("none", "previous"):
            raise ConfigError(f"config: edmd.prior must be 'none' or 'previous'; got {prior!r}")
        use_previous = prior == "previous" and method == "online_acd_edmd"
        return edmd_estimator(gripper_model_dictionary(config), rcond=config.edmd.rcond,
                              ridge=config.edmd.ridge, prior="previous" if use_previous else None,
                              structure=model_structure(config, method))
    if method == "online_sindy":
        from koopjax.models.sindy import sindy_estimator

        iters = config.sindy.get("num_iters", None)
        return sindy_estimator(alpha=config.sindy.alpha, solver=str(config.sindy.get("solver", "admm")),
                               num_iters=None if iters is None else int(iters))
    raise ConfigError(f"config: unknown controller method {method!r}; choose from {', '.join(CONTROLLER_METHODS)}")


def _model_uncertainty(config, method: str, m, where: str):
    """The leverage cost of ``method``'s window fit when ``<where>.uncertainty_weight > 0``, else None.

    Raises:
      ConfigError: a negative weight, or a weight on a method whose model is not a ridge
        window fit (``online_acd_edmd`` with ``edmd.ridge > 0``, ``adaptive_acd_edmd`` with
        ``adaptive.estimator`` ``prior`` or ``recursive``).
    """
    w = float(m.get("uncertainty_weight", 0.0) or 0.0)
    if not (np.isfinite(w) and w >= 0):
        raise ConfigError(f"config: {where}.uncertainty_weight must be >= 0 (0: off); got {w}")
    if w == 0:
        return None
    if method == "adaptive_acd_edmd":
        estimator, ridge = adaptive_settings(config)
        ok = estimator in ("prior", "recursive")
    else:
        ridge, ok = float(config.edmd.ridge), method == "online_acd_edmd" and float(config.edmd.ridge) > 0
    if not ok:
        raise ConfigError(f"config: {where}.uncertainty_weight is the leverage of a ridge window fit: it takes "
                          f"online_acd_edmd with edmd.ridge > 0 or adaptive_acd_edmd with adaptive.estimator "
                          f"prior / recursive; {method} here is not one (set it to 0)")
    return leverage_uncertainty(ridge, int(m.n_t))


def _contact_cap(block, where: str) -> tuple[float, float]:
    """``(contact_lag_mm, indentation_mm)`` of an MPC block: both 0 (off) or both > 0."""
    lag, depth = float(block.get("contact_lag_mm", 0.0) or 0.0), float(block.get("indentation_mm", 0.0) or 0.0)
    if lag < 0 or depth < 0 or (lag == 0) != (depth == 0):
        raise ConfigError(f"config: {where}.contact_lag_mm and {where}.indentation_mm are both 0 (off) or both > 0; "
                          f"got {lag} and {depth}")
    return lag, depth


def check_controller_config(config, method: str) -> None:
    """Every check of ``method``'s controller settings that needs no fitted model.

    :func:`controller_from_config` runs it first; a command calls it before it simulates or
    fits anything, so that a bad setting fails in seconds, not after the offline sets.

    Raises:
      ConfigError: naming the first bad key.
    """
    if method not in CONTROLLER_METHODS:
        raise ConfigError(f"config: unknown controller method {method!r}; expected one of "
                          f"{', '.join(CONTROLLER_METHODS)}")
    where = "adaptive.mpc" if method == "adaptive_acd_edmd" else "mpc"
    m = mpc_block(config, method)
    reference_block(config, method)
    model_structure(config, method)
    if method == "adaptive_acd_edmd":
        _check_adaptive_structure(config, adaptive_settings(config)[0])
    _model_uncertainty(config, method, m, where)
    _fraction_or_none(m, "trust_radius", where)
    _fraction_or_none(m, "rate_limit", where)
    _effort_reference(m, where)
    _box_duty(m, "initial_duty", where, "random initial inputs")
    _contact_cap(m, where)


def controller_from_config(config, method: str, reference, *, initial_params=None,
                           offline_prior=None) -> Controller:
    """The Alg. 1 controller of ``method`` with the MPC of ``config.mpc``.

    Args:
      config: a config with the blocks of ``configs/grasp.py``.
      method: one of :data:`CONTROLLER_METHODS`.
      reference: ``(T_ref, 9)`` desired tip trajectory, mm (swappable later in the state).
      initial_params: the model fitted offline, as estimator params (``EDMDParams`` whose
        ``prior`` is the same model's readout): fixed for ``offline_acd_edmd``, the anchor and
        starting point of ``adaptive_acd_edmd`` (:func:`adaptive_initial_params`).
      offline_prior: the offline fit's ``GaussianPrior`` (``adaptive.estimator`` ``gated`` /
        ``kalman``).

    Returns:
      A :class:`Controller` (not jitted).
    """
    if method in PRIOR_METHODS and initial_params is None:
        raise ConfigError(f"{method} needs initial_params (a model fitted offline)")
    check_controller_config(config, method)
    where = "adaptive.mpc" if method == "adaptive_acd_edmd" else "mpc"
    m, r = mpc_block(config, method), reference_block(config, method)   # tracked, weight_mm: every plate's
    est = estimator_for(config, method, None if initial_params is None else initial_params.model, offline_prior)
    q = tracking_weights(STATE_DIM, r.tracked, 1.0 / float(r.weight_mm) ** 2)
    unc = _model_uncertainty(config, method, m, where)
    mpc = shooting_mpc(est.predict, horizon=int(m.horizon), input_dim=INPUT_DIM, u_min=m.u_min, u_max=m.u_max,
                       state_weights=q, terminal_weight=m.terminal_weight, effort_weight=m.effort_weight,
                       effort_reference=_effort_reference(m, where),
                       rate_weight=m.rate_weight, iterations=int(m.iterations), learning_rate=m.learning_rate,
                       trust_radius=_fraction_or_none(m, "trust_radius", where),
                       rate_limit=_fraction_or_none(m, "rate_limit", where),
                       uncertainty=None if unc is None else unc.cost,
                       uncertainty_weight=0.0 if unc is None else float(m.uncertainty_weight))
    lag, depth = _contact_cap(m, where)
    kw = dict(state_dim=STATE_DIM, n_t=int(m.n_t), initial_steps=int(m.initial_steps),
              uncertainty=unc,
              initial_input=_box_duty(m, "initial_duty", where, "random initial inputs"),
              dtype=config_dtype(config),
              admissible=admissibility_check(config, method, est.predict),
              contact_lag=lag or None, indentation=depth or None)
    if method == "offline_acd_edmd":
        return online_mpc_controller(est, mpc, reference, refit=False, initial_params=initial_params, **kw)
    return online_mpc_controller(est, mpc, reference, initial_params=initial_params, **kw)


def make_controller(controller_config=None, *, state_dim: int = STATE_DIM, input_dim: int = INPUT_DIM,
                    reference=None, plate: str = "symmetric", prior_data=None, steps: int | None = None,
                    sample_time: float | None = None) -> Controller:
    """The run loop's factory: the configured online MPC controller of paper Alg. 1.

    Args:
      controller_config: overrides of the grasp config's blocks plus ``method`` (see the
        module docstring); None uses ``configs/grasp.py`` as is.
      state_dim: must be 9 (three tips); input_dim: must be 2 (two boards).
      reference: ``(T_ref, 9)`` desired trajectory in mm; default from ``reference.kind``:
        ``waypoints`` (pure: ``reference.waypoint_times_s`` and ``reference.waypoints_mm``),
        or ``free_space_schedule`` / ``blend`` computed on the simulator for ``plate`` (its
        geometry, not a real rig's: give waypoints measured on the rig instead).
      plate: the plate the controller grasps with: the simulator-derived reference's, and the
        reference block's ``plates`` entry applied (``koopjax run`` passes its ``plate``).
      prior_data: for ``offline_acd_edmd`` and ``adaptive_acd_edmd``: a logged dataset
        directory (or a directory of them, one per ``koopjax run``, merged), or a
        :class:`~koopjax.data.dataset.Dataset`, of unloaded sets recorded on the plant, e.g.
        constant duties held by ``koopjax run`` with ``controller.name='hold'``;
        default ``controller_config.prior_data``. The offline model is fitted on it with
        ``offline.filter_window``, ``edmd`` and the method's input structure.
      steps: the run's controller steps (the reference has ``steps + 1`` samples); default
        the grasp config's ``steps``.
      sample_time: the run's sample period, s: the waypoints are sampled at it; default the
        simulator's. A simulator-derived reference exists at the simulator's period only.

    Returns:
      A :class:`Controller` (not jitted).

    Raises:
      ConfigError: wrong dimensions, unknown keys or method, or a prior method without data.
      DatasetFormatError: an unreadable dataset.
    """
    if state_dim != STATE_DIM or input_dim != INPUT_DIM:
        raise ConfigError(f"make_controller: the gripper controller takes {STATE_DIM} states and {INPUT_DIM} "
                          f"inputs; the plant has {state_dim} and {input_dim}")
    if plate not in PLATES:
        raise ConfigError(f"make_controller: unknown plate {plate!r} (known: {', '.join(sorted(PLATES))})")
    config = merged_config(controller_config)
    method = "online_acd_edmd"
    if controller_config is not None and "method" in controller_config:
        method = str(controller_config["method"])
    check_controller_config(config, method)
    warn_unused_settings(config, method, (plate,), prefix="controller.")
    if method in PRIOR_METHODS:
        if prior_data is None and controller_config is not None:
            prior_data = controller_config.get("prior_data", None) or None
        if prior_data is None:
            raise ConfigError(f"make_controller: {method} needs a model fitted offline: set controller.prior_data "
                              f"to a logged dataset of unloaded sets (or call controller_from_config with a fit)")
    if steps is not None:
        config.steps = int(steps)
    period = float(config.sim.sample_time_s) if sample_time is None else float(sample_time)
    if reference is None:
        r = reference_block(config, method, plate)
        n_ref = int(config.steps) + 1
        if r.kind == "waypoints":
            values = np.asarray(r.waypoints_mm, float)
            if values.ndim != 2 or values.shape[1] != STATE_DIM:
                raise ConfigError(f"reference.waypoints_mm must be (W, {STATE_DIM}) mm; got shape {values.shape}")
            reference = np.asarray(waypoint_reference(r.waypoint_times_s, values, period, n_ref))
        else:
            if abs(period - float(config.sim.sample_time_s)) > 1e-9:
                raise ConfigError(f"make_controller: reference.kind {r.kind!r} is computed on the simulator, which "
                                  f"samples every {config.sim.sample_time_s} s, not the run's {period} s: measure "
                                  "the rig's path and give it as reference.kind='waypoints' (README, 'Running on "
                                  "the real rig', step 5)")
            from koopjax.control.grasp_reference import build_reference
            from koopjax.plants.protocols import sim_params_from_config
            from koopjax.plants.sim import GripperSim

            sim = GripperSim(sim_params_from_config(config))
            try:
                reference = build_reference(sim, plate, config, method)
            finally:
                sim.close()
    if method not in PRIOR_METHODS:
        return controller_from_config(config, method, np.asarray(reference))
    from koopjax.control import offline
    from koopjax.data.dataset import Dataset

    interrupted = "keep" if controller_config is None else str(controller_config.get("prior_interrupted", "keep"))
    ds = prior_data if isinstance(prior_data, Dataset) else offline.read_unloaded_sets(prior_data,
                                                                                      interrupted=interrupted)
    if len(ds.state_names) != STATE_DIM or len(ds.input_names) != INPUT_DIM:
        raise ConfigError(f"make_controller: prior_data has {len(ds.state_names)} states and {len(ds.input_names)} "
                          f"inputs; the gripper controller takes {STATE_DIM} and {INPUT_DIM}")
    pairs = offline.dataset_pairs(ds, int(config.offline.filter_window))
    dictionary = gripper_model_dictionary(config)
    if len(pairs[0]) < MIN_PRIOR_PAIRS_PER_FEATURE * dictionary.dim:
        warnings.warn(f"make_controller: the offline model of {method} is fitted on {len(pairs[0])} pairs from "
                      f"{len(ds.trials)} unloaded set(s) for {dictionary.dim} features; record at least "
                      f"{MIN_PRIOR_PAIRS_PER_FEATURE * dictionary.dim} pairs (README, 'Running on the real rig', "
                      "step 6: 16 duty pairs of 16 s each give 512)", RuntimeWarning, stacklevel=2)
    fit = offline.fit_offline_model(config, pairs, dictionary,
                                    structure=model_structure(config, method))
    return controller_from_config(config, method, np.asarray(reference),
                                  initial_params=offline.initial_params(config, method, fit), offline_prior=fit.prior)
