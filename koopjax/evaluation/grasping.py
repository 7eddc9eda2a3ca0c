"""The grasping experiment of paper §V-D on the simulator, and its success table (Table III).

For every method, plate, object and trial: reset the simulator over the object, run the
controller for ``steps`` periods (Alg. 1: ``M`` random valid inputs, then MPC with the model
refit at every step), then lift and hold for ``hold_s`` with the last input; the trial
succeeds if the object stays in the grasp (:meth:`GripperSim.lift_test`).

Methods (same trial seeds, so the comparison is paired; the same desired trajectory but for
the adaptive method, see below):

* ``online_acd_edmd``: the paper's controller, ACD-EDMD refit on the last ``N_T`` pairs.
* ``open_loop``: the desired PWM schedule played without feedback.
* ``offline_acd_edmd``: the same MPC on an ACD-EDMD model fitted once on unloaded
  constant-PWM data of the same plate (no refit).
* ``online_sindy``: the same MPC with discrete-time SINDy refit on every window.
* ``adaptive_acd_edmd``: ACD-EDMD refit on every window, anchored to that offline model
  (ridge ``adaptive.ridge`` toward it), with the MPC settings of ``adaptive.mpc`` and the
  desired trajectory of ``adaptive.reference`` (both laid over the shared blocks).

The desired trajectory (the same for every object) comes from the configured PWM schedule
played once on the plate without an object (:func:`build_reference`), or from a smooth step
by configured tip rises (``reference.kind = "blend"``). Every method but the adaptive one
tracks ``config.reference``; :func:`build_references` gives each method its own.

Not jittable: runs a physics engine, threads and file I/O; the controllers it drives are the
jitted pure steps of :mod:`koopjax.control.controller`.
"""

from __future__ import annotations

import json
import math
import pathlib
import threading
import time
import zlib
from concurrent.futures import ThreadPoolExecutor
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

from koopjax.control import offline
from koopjax.control.factory import (CONTROLLER_METHODS, PRIOR_METHODS, check_controller_config, config_dtype,
                                    controller_from_config, gripper_model_dictionary, reference_block,
                                    warn_unused_settings)
from koopjax.control.grasp_reference import build_reference, schedule  # noqa: F401  (re-exported)
from koopjax.control.offline import OfflineFit, dataset_pairs  # noqa: F401  (OfflineFit re-exported)
from koopjax.data.dataset import Dataset, Trial, default_units, write_dataset
from koopjax.errors import ConfigError
from koopjax.evaluation import stats
from koopjax.plants.interface import INPUT_NAMES, STATE_NAMES, GraspOutcome
from koopjax.provenance import provenance

METHODS = ("online_acd_edmd", "open_loop", "offline_acd_edmd", "online_sindy", "adaptive_acd_edmd")
METHOD_LABELS = {
    "online_acd_edmd": "online ACD-EDMD MPC (ours, Alg. 1)",
    "open_loop": "open loop (desired PWM schedule)",
    "offline_acd_edmd": "MPC, ACD-EDMD fitted offline on unloaded data",
    "online_sindy": "online SINDy MPC",
    "adaptive_acd_edmd": "adaptive ACD-EDMD MPC (online refit anchored to the offline model)",
}


class GraspTrialLog(NamedTuple):
    """Everything one grasp trial produced.

    Attributes:
      method: method name (see :data:`METHODS`).
      trial: the logged :class:`Trial` (mocap tips, duties applied), dataset format.
      tips_true: ``(T+1, 9)`` noise-free tips, mm.
      reference: ``(T+1, 9)`` desired trajectory, mm.
      flags: name -> ``(T,)`` bool array per controller step (held_input, nonfinite_model, ...).
      outcome: :class:`GraspOutcome` of the lift test.
      step_ms: ``(T,)`` wall time of each controller call from Python, milliseconds.
    """

    method: str
    trial: Trial
    tips_true: np.ndarray
    reference: np.ndarray
    flags: dict
    outcome: GraspOutcome
    step_ms: np.ndarray


# ----------------------------------------------------------------------------- set-up


def _words(value) -> list:
    """A tuple-valued config key as a list of names (a dotted override ``a,b`` arrives as one string)."""
    return [w.strip() for item in (value if isinstance(value, (list, tuple)) else [value])
            for w in str(item).split(",") if w.strip()]


def method_names(config) -> list:
    """``config.methods`` as a list (a dotted override ``a,b`` arrives as one string)."""
    names = _words(config.methods)
    for method in names:
        if method not in METHODS:
            raise ConfigError(f"grasp config: unknown method {method!r}; choose from {', '.join(METHODS)}")
    return names


def _dtype(config):
    return config_dtype(config)


def sim_params(config):
    """:class:`SimParams` from the config's ``sim`` block."""
    from koopjax.plants.protocols import sim_params_from_config

    return sim_params_from_config(config)


def offline_pairs(config, plate: str, *, threads: int = 1) -> tuple:
    """Snapshot pairs ``(X, U, X_next, U_next)`` of the unloaded constant-PWM sets of ``plate``.

    Runs ``config.offline.n_sets`` sets (half pressurising, half depressurising, as in paper
    §V-A), keeps those of the modes in ``config.offline.modes`` and filters them with the
    moving average of ``config.offline.filter_window``. Not jittable: runs the simulator.
    """
    from koopjax.plants.batch import run_trials
    from koopjax.plants.protocols import build_specs

    o = config.offline
    pc = ml_collections.ConfigDict(dict(protocol="unloaded_offline", seed=int(config.seed) + 1000,
                                        plate=plate, n_sets=int(o.n_sets), duration_s=float(o.duration_s),
                                        duty_design="grid", preinflate_duty=0.35))
    params = sim_params(config)
    modes = _offline_modes(config)
    results = run_trials(build_specs(pc, params), threads=threads, params=params)
    trials = [res.trial for res in results if res.trial.metadata["mode"] in modes]
    return dataset_pairs(Dataset(trials, STATE_NAMES, INPUT_NAMES, params.sample_time_s, {}, {}), int(o.filter_window))


def fit_offline_model(config, plate: str, dictionary, *, threads: int = 1, structure=None,
                      pairs: tuple | None = None) -> OfflineFit:
    """ACD-EDMD fitted once on unloaded constant-PWM sets of ``plate`` (the offline baseline).

    Args:
      config: a grasp config (blocks ``offline`` and ``edmd``).
      plate: plate name.
      dictionary: the model's dictionary.
      threads: simulator threads.
      structure: input structure of the fit (:func:`~koopjax.control.factory.model_structure`),
        or None.
      pairs: :func:`offline_pairs` of the plate, when already simulated.

    Returns:
      :class:`OfflineFit`: the ``EDMDModel`` and its ``GaussianPrior`` (the same pairs' Gram
      and residual variance, for the gated and Kalman adaptive estimators, which do not
      take a structure).
    """
    pairs = offline_pairs(config, plate, threads=threads) if pairs is None else pairs
    return offline.fit_offline_model(config, pairs, dictionary, structure=structure)


def offline_fits(config, methods, dictionary, *, threads: int = 1, pairs_cache: dict | None = None) -> dict:
    """``{method: {plate: OfflineFit}}`` for the methods of ``PRIOR_METHODS`` among ``methods``.

    Each plate's sets are simulated once; a method gets the fit of its own input structure
    (:func:`~koopjax.control.factory.model_structure`), computed once per distinct structure.
    ``pairs_cache`` (a dict the caller keeps) reuses simulated sets across calls: keyed by
    the seed, plate and ``offline`` block.
    """
    from koopjax.control.factory import model_structure

    wanted = [m for m in methods if m in PRIOR_METHODS]
    out = {m: {} for m in wanted}
    cache = {} if pairs_cache is None else pairs_cache
    for plate in (config.plates if wanted else ()):
        key = (int(config.seed), plate, repr(sorted(config.offline.to_dict().items())))
        if key not in cache:
            cache[key] = offline_pairs(config, plate, threads=threads)
        pairs = cache[key]
        by_structure = {}
        for m in wanted:
            st = model_structure(config, m)
            if st not in by_structure:
                by_structure[st] = fit_offline_model(config, plate, dictionary, structure=st, pairs=pairs)
            out[m][plate] = by_structure[st]
    return out


def _offline_modes(config) -> tuple:
    modes = tuple(_words(config.offline.get("modes", ("pressurise", "depressurise"))))
    bad = [m for m in modes if m not in ("pressurise", "depressurise")]
    if not modes or bad:
        raise ConfigError(f"grasp config: offline.modes must name 'pressurise' and/or 'depressurise'; got {modes!r}")
    return modes


class MethodRunner(NamedTuple):
    """A method ready to run: jitted controller ``init``/``step`` (None for open loop)."""

    name: str
    init: Callable | None
    step: Callable | None
    plate_params: dict  # plate -> estimator params replacing the initial ones (offline model)


def offline_plate_params(config, name: str, offline_fits: dict | None) -> dict:
    """Plate -> starting params of ``name`` (one of ``PRIOR_METHODS``) from each plate's :class:`OfflineFit`.

    ``offline_acd_edmd``: ``EDMDParams`` of the offline model (fixed); ``adaptive_acd_edmd``:
    :func:`~koopjax.control.factory.adaptive_initial_params` (its anchor and start). Cast to
    the config's dtype.
    """
    return {plate: offline.initial_params(config, name, fit) for plate, fit in (offline_fits or {}).items()}


def build_method(config, name: str, reference_len: int, offline_models: dict | None = None) -> MethodRunner:
    """Builds and compiles one method's controller (once: plates swap arrays, not code).

    Args:
      config: a grasp config.
      name: a method of :data:`METHODS`.
      reference_len: rows of the desired trajectory (``steps + 1``).
      offline_models: plate -> :class:`OfflineFit` (:func:`fit_offline_model`), for the
        methods of ``PRIOR_METHODS``. Another seed's fits swap in as arrays:
        ``runner._replace(plate_params=offline_plate_params(config, name, fits))``.

    Not jittable: compiles.
    """
    if name == "open_loop":
        return MethodRunner(name, None, None, {})
    dtype = _dtype(config)
    n = len(STATE_NAMES)
    reference0 = np.zeros((reference_len, n))
    if name in PRIOR_METHODS:
        plate_params = offline_plate_params(config, name, offline_models)
        if not plate_params:
            raise ConfigError(f"{name} needs the offline models (fit_offline_model)")
        first = next(iter(offline_models))
        ctrl = controller_from_config(config, name, reference0, initial_params=plate_params[first],
                                      offline_prior=offline_models[first].prior)
    elif name in METHODS:
        plate_params = {}
        ctrl = controller_from_config(config, name, reference0)
    else:
        raise ConfigError(f"grasp config: unknown method {name!r}; choose from {', '.join(METHODS)}")
    init, step = jax.jit(ctrl.init), jax.jit(ctrl.step)
    # Compile and warm up before any trial (no compilation inside the loop).
    s = init(jax.random.PRNGKey(0))
    s, u, _ = step(s, jnp.full((n,), -90.0, dtype))
    jax.block_until_ready(u)
    return MethodRunner(name, init, step, plate_params)


# ----------------------------------------------------------------------------- one trial


def trial_seed(config, plate: str, object_id: int, repeat: int) -> int:
    """The seed of one (plate, object, repeat), shared by every method (paired trials)."""
    # By plate name, not position, so a run over one plate reproduces that plate's trials.
    plate_key = zlib.crc32(plate.encode())
    return int(np.random.SeedSequence([int(config.seed), plate_key, int(object_id), int(repeat)]).generate_state(1)[0])


def run_grasp_trial(sim, runner: MethodRunner, config, plate: str, object_id: int, repeat: int,
                    reference: np.ndarray) -> GraspTrialLog:
    """Runs one trial of ``runner`` on ``sim`` and the lift test. Not jittable: physics."""
    seed = trial_seed(config, plate, object_id, repeat)
    steps = int(config.steps)
    obs = sim.reset(object_id=object_id, plate=plate, seed=seed)
    T = steps
    t = np.empty(T + 1)
    X = np.empty((T + 1, 9))
    truth = np.empty((T + 1, 9))
    U = np.full((T + 1, 2), np.nan)
    flag_names = ("initial_phase", "held_input", "refit_skipped", "rejected_model", "inadmissible_model",
                  "nonfinite_model", "infeasible_reference")
    flags = {k: np.zeros(T, bool) for k in flag_names}
    step_ms = np.zeros(T)
    cost = np.full(T, np.nan)
    t[0], X[0], truth[0] = obs.t, obs.tips, obs.info["tips_true"]
    if runner.step is not None:
        dtype = _dtype(config)
        state = runner.init(jax.random.PRNGKey(seed))
        state = state._replace(reference=jnp.asarray(reference, dtype))
        if plate in runner.plate_params:
            state = state._replace(params=runner.plate_params[plate])
    else:
        duties = schedule(config, plate=plate)
    u = None
    for k in range(T):
        if runner.step is not None:
            t0 = time.perf_counter()
            state, u_j, info = runner.step(state, jnp.asarray(obs.tips, dtype))
            u = np.asarray(u_j, dtype=float)  # blocks until the step is done
            step_ms[k] = 1e3 * (time.perf_counter() - t0)
            for name in flag_names:
                flags[name][k] = bool(getattr(info, name))
            cost[k] = float(info.cost)
        else:
            u = duties[k]
        obs = sim.step(u)
        U[k] = obs.duty
        t[k + 1], X[k + 1], truth[k + 1] = obs.t, obs.tips, obs.info["tips_true"]
    outcome = sim.lift_test(U[T - 1], hold_s=float(config.hold_s))
    sim.safe_stop()
    obj = sim.objects[object_id]
    meta = {"object": int(object_id), "object_name": obj.name, "plate": plate, "loaded": True,
            "source": "simulator", "seed": seed, "repeat": int(repeat), "method": runner.name,
            "grasp": outcome._asdict(), "flag_counts": {k: int(v.sum()) for k, v in flags.items()},
            "mpc_cost": [None if not math.isfinite(c) else float(c) for c in cost]}
    name = f"{plate[:4]}_obj{object_id}_trial{repeat:02d}"
    return GraspTrialLog(runner.name, Trial(name, t, X, U, meta), truth, np.asarray(reference), flags, outcome,
                         step_ms)


# ----------------------------------------------------------------------------- experiment


def find_paper_reference(config=None):
    """``paper_reference.json``: ``config.paper_reference`` if set, else the one shipped in the package."""
    from koopjax.data.paper import paper_reference_file

    explicit = str(config.get("paper_reference", "") or "") if config is not None else ""
    return paper_reference_file(explicit or None)


def trial_outcomes(logs, method: str) -> dict:
    """``{(plate, object, trial seed, repeat): success}`` of one method's trials.

    The trial seed and the repeat identify a trial across methods (:func:`trial_seed`), so
    logs of several runs pair up; a log without them counts by its order in its cell.

    Raises:
      ValueError: two logs of ``method`` for the same trial.
    """
    out, seen = {}, {}
    for lg in logs:
        if lg.method != method:
            continue
        md = lg.trial.metadata
        cell = (md["plate"], int(md["object"]))
        key = cell + (md.get("seed"), int(md.get("repeat", seen.get(cell, 0))))
        seen[cell] = seen.get(cell, 0) + 1
        if key in out:
            raise ValueError(f"success_table: two {method} logs of the same trial (plate {key[0]}, object {key[1]}, "
                             f"trial seed {key[2]}, repeat {key[3]}); pass each trial once")
        out[key] = bool(lg.outcome.success)
    return out


def success_table(logs, config) -> dict:
    """Success rates per method, plate and object, with the paper's Table III beside them.

    Beside the rates it says how sure they are (:mod:`koopjax.evaluation.stats`): the count
    and the 95 % Wilson interval of every cell, an exact McNemar test between every two
    methods over the trials both ran (every method gets the same trial seeds, so the same
    placements), and a Fisher exact test of every cell against the paper's (10 real trials
    per cell, independent of ours).

    Returns:
      ``{"objects": [...], "plates": [...], "trials": int, "methods": {method: {plate: [rate
      or None per object]}}, "counts": {method: {plate: [[successes, trials] or None]}},
      "intervals": {method: {plate: [[low, high] or None]}}, "paired": [{"a", "b", "both",
      "a_only", "b_only", "neither", "p_value"}], "paper": {plate: [...]} or None,
      "paper_source": str, "vs_paper": {method: {plate: [Fisher p or None]}} or None}``.
    """
    objects, plates = [int(o) for o in config.objects], list(config.plates)
    out = {"objects": objects, "plates": plates, "trials": int(config.trials), "n_t": int(config.mpc.n_t),
           "horizon": int(config.mpc.horizon), "methods": {}, "counts": {}, "intervals": {}}
    methods = method_names(config)
    outcomes = {m: trial_outcomes(logs, m) for m in methods}
    for method in methods:
        rows, counts, intervals = {}, {}, {}
        for plate in plates:
            rates, cell_counts, cell_intervals = [], [], []
            for obj in objects:
                hits = [v for (p, o, _, _), v in outcomes[method].items() if p == plate and o == obj]
                k, n = int(sum(hits)), len(hits)
                rates.append(k / n if n else None)
                cell_counts.append([k, n] if n else None)
                cell_intervals.append(list(stats.wilson_interval(k, n)) if n else None)
            rows[plate], counts[plate], intervals[plate] = rates, cell_counts, cell_intervals
        out["methods"][method], out["counts"][method], out["intervals"][method] = rows, counts, intervals
    out["paired"] = []
    for i, a in enumerate(methods):
        for b in methods[i + 1:]:
            test = stats.paired_by_trial(outcomes[a], outcomes[b], where=f"success_table ({a} against {b})")
            if test is not None:
                out["paired"].append({"a": a, "b": b, **test._asdict()})
    path = find_paper_reference(config)
    out["paper"], out["paper_source"], out["vs_paper"] = None, "not found (set --config.paper_reference)", None
    if path is not None and path.is_file():
        ref = json.loads(path.read_text())["table_III_grasp_success_rate"]
        paper = {}
        for plate in plates:
            by_obj = dict(zip(ref["objects"], ref[plate]))
            paper[plate] = [by_obj.get(o) for o in objects]
        out["paper"], out["paper_source"] = paper, str(path)
        n_paper = stats.PAPER_TRIALS
        out["vs_paper"] = {
            m: {plate: [None if c is None or r is None
                        else stats.fisher_exact(c[0], c[1], round(r * n_paper), n_paper)
                        for c, r in zip(out["counts"][m][plate], paper[plate])] for plate in plates}
            for m in methods}
    return out


def _pct(v) -> str:
    return "n/a" if v is None else f"{100 * v:.0f} %"


# Below this many trials per cell the table says it is a smoke run (--quick runs 1).
SMOKE_TRIALS = 5


def table_markdown(table: dict, not_run: dict | None = None) -> str:
    """The success table as Markdown: one block per plate, methods as rows, paper first."""
    lines = ["# Grasp success rate (paper Table III) on the simulator", "",
             f"{table['trials']} trials per object and plate; N_T = {table.get('n_t', '?')}, "
             f"H_p = {table.get('horizon', '?')}. "
             f"Paper numbers from `{table['paper_source']}` are the real rig's, ours the simulator's.", ""]
    n = int(table["trials"])
    if n < SMOKE_TRIALS:
        lines += [f"**{n} trial(s) per cell: a smoke run.** A cell moves in steps of {100 / n:.0f} points, so these "
                  "rates say nothing about the methods; the full table has 10 trials per cell.", ""]
    objects = table["objects"]
    for plate in table["plates"]:
        lines += [f"## {plate} plate", "", "| method | " + " | ".join(f"obj {o}" for o in objects) + " |",
                  "|---|" + "---|" * len(objects)]
        if table["paper"] is not None:
            lines.append("| paper (online ACD-EDMD, real rig) | "
                         + " | ".join(_pct(v) for v in table["paper"][plate]) + " |")
        for method, rows in table["methods"].items():
            lines.append(f"| {METHOD_LABELS.get(method, method)} | " + " | ".join(_pct(v) for v in rows[plate]) + " |")
        for method, why in (not_run or {}).items():
            lines.append(f"| {METHOD_LABELS.get(method, method)} | " + " | ".join("not run" for _ in objects)
                         + f" |  <!-- {why} -->")
        lines.append("")
    for method, why in (not_run or {}).items():
        lines.append(f"- {METHOD_LABELS.get(method, method)}: not run ({why}).")
    if table.get("counts"):
        lines += [""] + _certainty_markdown(table)
    return "\n".join(lines) + "\n"


def _certainty_markdown(table: dict) -> list:
    """The table's "how sure" section: totals with intervals, paired tests, shortfalls against the paper."""
    label = lambda m: METHOD_LABELS.get(m, m)   # noqa: E731
    n = max(1, int(table["trials"]))
    k = round(0.8 * n)
    lo, hi = stats.wilson_interval(k, n)
    lines = ["## How sure these numbers are", "",
             f"Every cell is a count of trials, so it is a binomial draw: at {n} trials a rate of {100 * k / n:.0f} % "
             f"has a 95 % Wilson interval of {100 * lo:.0f}–{100 * hi:.0f} %. Every method ran the same trial seeds "
             "(the same placements and noise), "
             "so two methods are compared on the trials only one of them won (exact McNemar test); a cell is "
             f"compared with the paper's ({stats.PAPER_TRIALS} real trials, independent of ours) by Fisher's "
             "exact test. A p-value above 0.05 means the difference could be the draw.", "",
             "| method | successes | rate (95 % Wilson interval, pooled over the cells) |", "|---|---|---|"]
    for method, plates in table["counts"].items():
        cells = [c for plate in table["plates"] for c in plates[plate] if c is not None]
        k, n = sum(c[0] for c in cells), sum(c[1] for c in cells)
        if n:
            lo, hi = stats.wilson_interval(k, n)
            lines.append(f"| {label(method)} | {k} of {n} | {100 * k / n:.0f} % ({100 * lo:.0f}–{100 * hi:.0f} %) |")
    if table.get("paired"):
        lines += ["", "| first | second | both held | first only | second only | neither | exact McNemar p |",
                  "|---|---|---|---|---|---|---|"]
        for t in table["paired"]:
            lines.append(f"| {label(t['a'])} | {label(t['b'])} | {t['both']} | {t['a_only']} | {t['b_only']} | "
                         f"{t['neither']} | {t['p_value']:.3g} |")
    short = []
    for method, plates in (table.get("vs_paper") or {}).items():
        for plate in table["plates"]:
            for obj, c, r, p in zip(table["objects"], table["counts"][method][plate], table["paper"][plate],
                                    plates[plate]):
                if p is not None and c[0] / c[1] < r - 0.1 - 1e-9:
                    short.append(f"| {label(method)} | {plate} | {obj} | {c[0]} of {c[1]} | "
                                 f"{round(r * stats.PAPER_TRIALS)} of {stats.PAPER_TRIALS} | {p:.3g} |")
    if short:
        lines += ["", "Cells more than 10 points below the paper's:", "",
                  "| method | plate | object | ours | paper | Fisher exact p |", "|---|---|---|---|---|---|"] + short
    return lines


def plot_tracking(log: GraspTrialLog, path) -> pathlib.Path:
    """Tip ``z`` of each finger against the desired trajectory, and the duties. Not jittable: writes a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tr = log.trial
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7, 5.5), sharex=True)
    for i, col in enumerate((2, 5, 8)):
        line, = ax1.plot(tr.t, tr.X[:, col], ".", ms=4, label=f"z{i + 1} observed")
        ax1.plot(tr.t, log.tips_true[:, col], "-", color=line.get_color(), lw=1)
        ax1.plot(tr.t, log.reference[:len(tr.t), col], "--", color=line.get_color(), lw=1, label=f"z{i + 1} desired")
    ax1.set_ylabel("tip z, mm (plate frame)")
    ax1.legend(fontsize=7, ncol=3)
    ax2.step(tr.t[:-1], tr.U[:-1, 0], where="post", label="u1 (fingers 1, 3)")
    ax2.step(tr.t[:-1], tr.U[:-1, 1], where="post", label="u2 (finger 2)")
    held = log.flags["held_input"]
    if held.any():
        ax2.plot(tr.t[:-1][held], tr.U[:-1, 0][held], "kx", label="held (occluded)")
    ax2.set_ylabel("PWM duty")
    ax2.set_xlabel("t, s")
    ax2.legend(fontsize=7)
    md = tr.metadata
    fig.suptitle(f"{METHOD_LABELS.get(log.method, log.method)}: {md['plate']} plate, object {md['object']} "
                 f"({md['object_name']}), {log.outcome.reason}", fontsize=9)
    from koopjax.evaluation.report import save_figure

    return save_figure(fig, path)


def reference_key(config, method: str | None) -> str:
    """A string that is equal for two methods (or configs) exactly when their reference blocks are."""
    return json.dumps(reference_block(config, method).to_dict(), sort_keys=True, default=str)


def build_references(sim, config, methods) -> dict:
    """``{method: {plate: (steps + 1, 9) desired trajectory}}``, each distinct reference block built once.

    Args:
      sim: a :class:`~koopjax.plants.sim.GripperSim` (reset and stepped without an object).
      config: a grasp config.
      methods: method names (see :data:`METHODS`).

    Not jittable: runs the simulator.
    """
    built, out = {}, {}
    for method in methods:
        key = reference_key(config, method)
        if key not in built:
            built[key] = {plate: build_reference(sim, plate, config, method) for plate in config.plates}
        out[method] = built[key]
    return out


def run_grasp_trials(config, runners: dict, references: dict, *,
                     progress_fn: Callable[[str, int, int], None] | None = None) -> list:
    """Every runner × ``config.plates`` × ``config.objects`` × ``config.trials``, on ``config.threads`` simulators.

    Args:
      config: a grasp config (its ``seed`` sets the trial seeds).
      runners: method name -> :class:`MethodRunner` (compiled once, e.g. by :func:`build_method`).
      references: method -> plate -> ``(steps + 1, 9)`` desired trajectory, mm
        (:func:`build_references`).
      progress_fn: called as ``progress_fn(method, done, total)`` after each trial.

    Returns:
      The :class:`GraspTrialLog` of every trial, in job order (method, plate, object, repeat).

    Not jittable: runs physics on threads.
    """
    from koopjax.plants.sim import GripperSim

    missing = [m for m in runners if m not in references or any(p not in references[m] for p in config.plates)]
    if missing:
        raise ConfigError(f"run_grasp_trials: no desired trajectory for method(s) {missing} on plates "
                          f"{list(config.plates)}; build them with build_references(sim, config, methods)")
    params = sim_params(config)
    jobs = [(m, plate, int(obj), r) for m in runners for plate in config.plates
            for obj in config.objects for r in range(int(config.trials))]
    local = threading.local()
    lock = threading.Lock()
    done = {m: 0 for m in runners}
    per_method = {m: sum(1 for j in jobs if j[0] == m) for m in runners}

    def work(job):
        method, plate, obj, r = job
        if not hasattr(local, "sim"):
            local.sim = GripperSim(params)
        log = run_grasp_trial(local.sim, runners[method], config, plate, obj, r, references[method][plate])
        if progress_fn is not None:
            with lock:
                done[method] += 1
                progress_fn(method, done[method], per_method[method])
        return log

    threads = max(1, int(config.threads))
    if threads == 1:
        return [work(j) for j in jobs]
    with ThreadPoolExecutor(max_workers=threads) as pool:
        return list(pool.map(work, jobs))


def run_grasp_experiment(config, out_dir, *, progress_fn: Callable[[str, int, int], None] | None = None,
                         not_run: dict | None = None) -> dict:
    """Runs every method × plate × object × trial and writes the results under ``out_dir``.

    Writes ``table.md`` / ``table.json`` (success rates, paper beside ours, how sure they are,
    and the library versions that produced them), ``trials.json``
    (per-trial outcome, flags, controller latency), ``trials/<method>/`` datasets in the
    logged-dataset format, and ``plots/`` tracking figures (the first trial per object).

    Args:
      config: a grasp config (``configs/grasp.py``).
      out_dir: output directory (created).
      progress_fn: called as ``progress_fn(method, done, total)`` after each trial.
      not_run: method -> reason, for methods deliberately skipped (listed in the table).

    Returns:
      ``{"table": dict, "paths": {...}, "seconds": float}``.

    Not jittable: runs physics on threads and writes files.
    """
    from koopjax.plants.sim import GripperSim

    t_start = time.perf_counter()
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    methods = method_names(config)
    for m in methods:   # a bad controller setting fails here, not after the offline sets
        if m in CONTROLLER_METHODS:
            check_controller_config(config, m)
            warn_unused_settings(config, m, tuple(config.plates))
    params = sim_params(config)
    threads = max(1, int(config.threads))
    setup_sim = GripperSim(params)
    references = build_references(setup_sim, config, methods)
    offline = offline_fits(config, methods, gripper_model_dictionary(config), threads=threads)
    setup_sim.close()
    ref_len = int(config.steps) + 1
    runners = {m: build_method(config, m, ref_len, offline.get(m)) for m in methods}

    logs = run_grasp_trials(config, runners, references, progress_fn=progress_fn)

    table = success_table(logs, config)
    paths = {"table_md": out / "table.md", "table_json": out / "table.json", "trials_json": out / "trials.json"}
    paths["table_md"].write_text(table_markdown(table, not_run))
    table_out = dict(table, not_run=dict(not_run or {}), config=config.to_dict(), provenance=provenance())
    paths["table_json"].write_text(json.dumps(table_out, indent=1, default=str))
    summary = []
    for lg in logs:
        md = lg.trial.metadata
        ctrl_ms = lg.step_ms[~lg.flags["initial_phase"]] if lg.step_ms.any() else np.zeros(0)
        summary.append({"method": lg.method, "plate": md["plate"], "object": md["object"], "repeat": md["repeat"],
                        "seed": md["seed"], "success": bool(lg.outcome.success), "reason": lg.outcome.reason,
                        "lifted_mm": float(lg.outcome.lifted_mm), "final_duty": lg.trial.U[-2].tolist(),
                        "flags": md["flag_counts"],
                        "controller_ms_median": float(np.median(ctrl_ms)) if ctrl_ms.size else None})
    paths["trials_json"].write_text(json.dumps(summary, indent=1))
    for method in methods:
        mlogs = [lg for lg in logs if lg.method == method]
        ds = Dataset([lg.trial for lg in mlogs], STATE_NAMES, INPUT_NAMES, params.sample_time_s,
                     default_units(STATE_NAMES, INPUT_NAMES),
                     {"source": "simulator", "protocol": "grasp", "method": method,
                      "label": METHOD_LABELS[method], "seed": int(config.seed)})
        paths[f"trials_{method}"] = write_dataset(out / "trials" / method, ds, overwrite=True)
    if bool(config.get("plots", True)):
        plot_dir = out / "plots"
        for lg in logs:
            md = lg.trial.metadata
            if md["repeat"] == 0:
                plot_tracking(lg, plot_dir / f"{lg.method}_{lg.trial.name}.png")
        paths["plots"] = plot_dir
    seconds = time.perf_counter() - t_start
    return {"table": table, "paths": paths, "seconds": seconds, "logs": logs}
