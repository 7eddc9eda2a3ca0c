"""Config-driven evaluation: read datasets, validate everything, sweep, select, write results.

This is what ``koopjax evaluate`` runs. The config (``configs/table1.py``,
``configs/errorbars.py``, ``configs/design_sweep.py``) names the mode, the methods and their
design grids, the ``N_T`` values and the outputs; see :func:`base_config` for every key.
All input is checked before any computation: unknown methods or dictionaries and bad values
raise :class:`~koopjax.errors.ConfigError`, datasets without the needed columns
:class:`~koopjax.errors.DatasetFormatError`, an ``N_T`` too long for a trial
:class:`~koopjax.errors.DataError`.

Not jittable: file I/O and orchestration.
"""

from __future__ import annotations

import pathlib
import sys
import time

import ml_collections
import numpy as np

from koopjax.config import CONFIG_KINDS
from koopjax.errors import ConfigError, DataError
from koopjax.evaluation import metrics as M
from koopjax.evaluation import report as R
from koopjax.evaluation.designs import ADAPTIVE_METHODS, designs_from_config
from koopjax.evaluation.selection import select_design
from koopjax.evaluation.sweep import (SweepInterrupted, check_windows, run_sweep, select_columns, split_short_trials,
                                      stack_trials)


def base_config() -> ml_collections.ConfigDict:
    """Every key an evaluation config may set, with defaults (configs start from this)."""
    c = ml_collections.ConfigDict()
    c.name = "evaluation"          # file stem of the result tables
    c.mode = "online"              # online | offline | both
    c.data = ""                    # evaluation dataset directory (--data overrides)
    c.train_data = ""              # offline training dataset directory (--train overrides)
    c.states = ()                  # state columns to use (empty: all of the dataset)
    c.inputs = ()                  # input columns to use (empty: all)
    c.n_t = (3, 5, 10)             # window lengths N_T of the online mode
    c.horizon = 1                  # k of the k-step rollout error (1: one-step only)
    c.methods = ("acd_edmd", "sindy", "lstm", "persistence")
    c.acd_edmd = ml_collections.ConfigDict(dict(dictionary=("gripper",), order=(1,), coordinate=("z",),
                                                cross_terms=(True,), degree=(2,), n_centers=(10,), seed=(0,),
                                                ridge=(0.0,), prior=("none",), rcond=(None,),
                                                solver=("auto",)))
    c.edmdc = ml_collections.ConfigDict(dict(dictionary=("polynomial",), degree=(2,), n_centers=(10,), seed=(0,),
                                             ridge=(1e-6,), rcond=(None,), solver=("auto",)))
    c.sindy = ml_collections.ConfigDict(dict(alpha=(1e-3,)))
    c.lstm = ml_collections.ConfigDict(dict(hidden=(20,), num_steps=(100,)))
    c.persistence = ml_collections.ConfigDict()
    # Adaptive methods (prior fitted on --train); defaults chosen by experiments/adaptive_study.py
    # on simulator seeds 1-3 (never the report seed 0).
    adaptive = dict(dictionary=("gripper",), order=(1,), coordinate=("z",), cross_terms=(True,), anchor=("prior",))
    c.acd_edmd_prior = ml_collections.ConfigDict(dict(adaptive, ridge=(0.5,), prior_weight=(0.0,)))
    c.acd_edmd_gated = ml_collections.ConfigDict(dict(adaptive, threshold=(0.01,), ridge=(0.3,)))
    c.acd_edmd_kalman = ml_collections.ConfigDict(dict(adaptive, ridge=(3.0,), prior_weight=(0.0,), process_noise=(0.1,),
                                                       noise=(0.0,), forgetting=(1.0,)))
    c.input_bounds = ()            # (lo, hi) in the inputs' units; empty: the data's range plus 10 %
    c.generic = False              # True: dataset-dependent keys (boxes, spaces, split) filled from the data
    c.state_bounds = ()            # (lo, hi) in the states' units; empty: the data's range plus 10 %
    c.skip_short_trials = False    # drop (and list) trials too short for max(N_T) instead of failing
    c.dtype = "float32"
    c.chunk_size = 0               # items per compiled call (0: a whole group at once)
    c.kernel = True                # kernel route for ACD-EDMD with ridge > 0 (online, horizon 1)
    c.common_rows = False          # score every N_T on steps t >= max(N_T) (fair across N_T)
    c.inner_batch = 16             # items vectorised together per device (speed only)
    c.selection = ml_collections.ConfigDict(dict(enabled=False, held_out=0.25, seed=0, methods=()))
    c.figures = True
    return c


def _names(value) -> tuple:
    from koopjax.evaluation.designs import _as_tuple

    return _as_tuple(value) if value not in (None, "") else ()


class NotAnEvaluationConfig(ConfigError):
    """The config was made for another command (a grasp, rig or simulator config)."""


# The command that runs a config made for another job, by a key only that job's configs have.
OTHER_JOBS = tuple(kind for kind in CONFIG_KINDS if kind[0] != "mode") + (
    ("sim", "koopjax run --plant sim or koopjax grasp (simulator parameters)"),)


def _check_keys(config) -> None:
    known = base_config()
    unknown = sorted(set(config.keys()) - set(known.keys()))
    if unknown and len(set(config.keys()) & set(known.keys())) < len(known) / 2:
        job = next((cmd for key, cmd in OTHER_JOBS if key in config), None)
        raise NotAnEvaluationConfig(
            "this is not an evaluation config: it has " + str(len(set(config.keys()) & set(known.keys())))
            + f" of the {len(known)} keys of koopjax.evaluation.runner.base_config(), which every evaluation "
            "config builds on (shipped: adaptive, design_sweep, errorbars, generic, table1)"
            + (f"; it is run by {job}" if job else ""))
    if unknown:
        raise ConfigError(f"unknown config key(s) {unknown}; known keys: {sorted(known.keys())}")
    if config.mode not in ("online", "offline", "both"):
        raise ConfigError(f"config.mode must be 'online', 'offline' or 'both'; got {config.mode!r}")
    if config.dtype not in ("float32", "float64"):
        raise ConfigError(f"config.dtype must be 'float32' or 'float64'; got {config.dtype!r}")
    if int(config.horizon) < 1:
        raise ConfigError(f"config.horizon must be >= 1; got {config.horizon}")
    for key in ("input_bounds", "state_bounds"):
        value = tuple(config[key])
        if value and len(value) != 2:
            raise ConfigError(f"config.{key} must be empty (the data's range) or (lo, hi); got {value!r}")
        if value:
            try:
                lo, hi = (np.asarray(v, float) for v in value)
            except (TypeError, ValueError):
                raise ConfigError(f"config.{key} must hold numbers; got {value!r}") from None
            if np.any(~np.isfinite(lo)) or np.any(~np.isfinite(hi)) or np.any(hi <= lo):
                raise ConfigError(f"config.{key} needs finite lo < hi; got {value!r}")


class Prepared:
    """Everything validated and loaded, before any computation (see :func:`prepare`)."""

    def __init__(self, config, designs, data, train, data_dir, train_dir, skipped_trials=()):
        self.config, self.designs, self.data, self.train = config, designs, data, train
        self.data_dir, self.train_dir = data_dir, train_dir
        self.skipped_trials = list(skipped_trials)  # evaluation trials too short for max(N_T)


def prepare(config, data_dir=None, train_dir=None) -> Prepared:
    """Validates the config and reads the datasets; raises before any computation.

    Raises:
      ConfigError, DatasetFormatError, DataError: naming the culprit.
    """
    from koopjax.data.dataset import read_datasets

    _check_keys(config)
    designs = designs_from_config(config)
    skipped: list = []
    data_dir = data_dir or config.data
    if not data_dir:
        raise ConfigError("no evaluation dataset: pass --data DIR (or set config.data)")
    data_ds = select_columns(read_datasets(data_dir, where="koopjax evaluate --data"), _names(config.states),
                             _names(config.inputs), where=f"dataset {data_dir}")
    data = stack_trials(data_ds)
    train = None
    adaptive = any(d.method in ADAPTIVE_METHODS for d in designs)
    if config.mode in ("offline", "both") or adaptive:
        train_dir = train_dir or config.train_data
        if not train_dir:
            why = f"mode {config.mode!r} fits" if config.mode != "online" else "the adaptive methods fit their prior"
            raise ConfigError(f"{why} on a training dataset: pass --train DIR (or set config.train_data)")
        train = stack_trials(select_columns(read_datasets(train_dir, where="koopjax evaluate --train"),
                                            data.state_names, data.input_names, where=f"training dataset {train_dir}"))
    if config.mode in ("online", "both"):
        n_t = _names(config.n_t) if isinstance(config.n_t, str) else tuple(config.n_t)
        try:
            n_t = tuple(int(v) for v in n_t)
        except (TypeError, ValueError):
            raise ConfigError(f"config.n_t must be integers; got {config.n_t!r}") from None
        if bool(config.skip_short_trials):
            data, skipped = split_short_trials(data, n_t)
            if skipped:
                print(f"koopjax evaluate: skipping {len(skipped)} trial(s) shorter than max(N_T) + 2 = "
                      f"{max(n_t) + 2} samples: {', '.join(skipped)}", file=sys.stderr)
        check_windows(data, n_t)
    if config.selection.enabled and len(data.names) < 2:
        raise DataError(f"model selection needs at least 2 evaluation trials (train and held-out); {data_dir} "
                        f"holds {len(data.names)}: set --config.selection.enabled=false, or import the log as several "
                        "trials (koopjax import --trial-column, or one file per trial)")
    if config.selection.enabled:  # the split itself, checked now rather than after the sweeps
        from koopjax.evaluation.selection import split_trials

        split_trials(data.names, config.selection.held_out, int(config.selection.seed))
    return Prepared(config, designs, data, train, data_dir, train_dir, skipped)


def _progress(label: str, enabled: bool):
    """A sweep's progress: a tqdm bar on a terminal, a line per tenth of the items in a log."""
    if not enabled:
        return None
    from koopjax.progress import Progress, is_terminal

    tqdm = None
    if is_terminal(sys.stderr):
        try:
            from tqdm import tqdm
        except ImportError:  # pragma: no cover - tqdm is a dependency
            pass
    lines = Progress("items", stream=sys.stderr)
    state = {}

    def fn(done, total, group):
        if tqdm is None:
            lines(label, done, total)
            return
        bar = state.get("bar")
        if bar is None:
            bar = state["bar"] = tqdm(total=total, desc=f"  {label}", unit="item", file=sys.stderr, leave=False)
        bar.set_postfix_str(group[:40])
        bar.update(done - bar.n)
        if done >= total:
            bar.close()

    return fn


def _bounds(value):
    return tuple(np.asarray(b, float) for b in value) if len(value) else None


def evaluate(prepared: Prepared, out_dir, *, progress: bool = True) -> dict:
    """Runs the sweeps of a prepared evaluation and writes tables and figures under ``out_dir``.

    Writes ``<name>_<mode>.{json,csv,md}``, ``<name>_<mode>_errorbars.png`` (online),
    ``<name>_selection.json`` (when selection is enabled) and ``<name>_summary.md``. Column
    names and units come from the dataset; every table has the mean of per-trial MSEs and the
    pooled MSE. If a sweep is interrupted (an exception or Ctrl-C) after some design groups
    finished, their tables are written with ``"partial": true`` in the JSON meta, the summary
    says which designs are missing, and the exception is re-raised.

    Returns:
      ``{"online": rows, "offline": rows, "results": {mode: SweepResult}, "paths": [...],
      "selection": Selection or None, "seconds": float, "partial": bool, "units": str}``.
    """
    import jax
    import jax.numpy as jnp

    c = prepared.config
    data = prepared.data
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if c.dtype == "float64" and not jax.config.jax_enable_x64:
        raise ConfigError("config.dtype='float64' needs JAX_ENABLE_X64=1 in the environment")
    dtype = jnp.float64 if c.dtype == "float64" else jnp.float32
    units = data.units
    unit = R.unit_phrase(data.state_names, units) if units is not None else "state units²"
    common = dict(horizon=int(c.horizon), input_bounds=_bounds(c.input_bounds), state_bounds=_bounds(c.state_bounds),
                  dtype=dtype, chunk_size=int(c.chunk_size) or None, kernel=bool(c.kernel),
                  inner_batch=int(c.inner_batch))
    modes = ["offline", "online"] if c.mode == "both" else [c.mode]
    # columns of different units are ranked relative to persistence (unit-free), not by a raw sum
    scale = M.persistence_scale(data.X, data.state_names, units)
    out = {"results": {}, "paths": [], "selection": None, "partial": False, "units": unit, "scale": scale}
    t0 = time.perf_counter()
    md = [f"# {c.name}\n", f"evaluation data: `{prepared.data_dir}` ({len(data.names)} trials)"]
    if prepared.train is not None:
        md.append(f"; offline training data: `{prepared.train_dir}` ({len(prepared.train.names)} trials)")
    md.append("\n\n")
    if prepared.skipped_trials:
        md.append(f"Skipped {len(prepared.skipped_trials)} trial(s) shorter than the largest N_T + 2 samples: "
                  f"{', '.join(prepared.skipped_trials)}.\n\n")
    summary = out_dir / f"{c.name}_summary.md"
    try:
        for mode in modes:
            kw = dict(common, mode=mode, progress_fn=_progress(f"{c.name} {mode}", progress))
            if mode == "online":
                kw["common_rows"] = bool(c.common_rows)
                kw["n_t"] = tuple(int(v) for v in (_names(c.n_t) if isinstance(c.n_t, str) else c.n_t))
                kw["prior_data"] = prepared.train
            else:
                kw["train"] = prepared.train
            designs = prepared.designs
            if mode == "offline":   # fitted once on --train, an adaptive method is its prior: the plain fit's row
                designs = [d for d in prepared.designs if d.method not in ADAPTIVE_METHODS]
                if len(designs) < len(prepared.designs):
                    md.append("The adaptive methods are online only (fitted once, each is its prior, the plain "
                              "ACD-EDMD fit): they are not in the offline table.\n\n")
                if not designs:
                    continue
            try:
                result = run_sweep(designs, data, **kw)
            except SweepInterrupted as stop:
                result = stop.partial
                out["partial"] = True
                md.append(f"**PARTIAL RESULTS** ({mode} mode): the evaluation stopped "
                          f"({_describe(stop.cause)}) before these designs were evaluated: "
                          f"{', '.join(stop.missing)}.\n\n")
                _write_mode(out, md, prepared, out_dir, mode, result, units, unit, figures=False)
                raise stop.cause from None
            _write_mode(out, md, prepared, out_dir, mode, result, units, unit, figures=bool(c.figures))
            if c.selection.enabled and mode == "online":
                _write_selection(out, md, prepared, out_dir, result, unit)
    except BaseException as err:
        if not out["partial"]:
            out["partial"] = True
            md.append(f"**PARTIAL RESULTS**: the evaluation stopped ({_describe(err)}); only the "
                      f"tables listed above were written.\n\n")
        summary.write_text("".join(md))
        raise
    summary.write_text("".join(md))
    out["paths"].append(summary)
    out["seconds"] = time.perf_counter() - t0
    return out


def _describe(err: BaseException) -> str:
    """``"ValueError: message"``, or the bare name for an exception without one (Ctrl-C)."""
    return f"{type(err).__name__}: {err}" if str(err) else type(err).__name__


def _write_mode(out, md, prepared, out_dir, mode, result, units, unit, *, figures: bool) -> None:
    """Writes one mode's tables (and error-bar figure) and records them in ``out`` and ``md``."""
    import jax

    c = prepared.config
    rows = M.summarize(result)
    out["results"][mode], out[mode] = result, rows
    meta = {"mode": mode, "data": str(prepared.data_dir), "train": str(prepared.train_dir or ""),
            "trials": list(result.trials), "skipped_trials": list(prepared.skipped_trials),
            "n_t": [R.window_length(n) for n in result.n_t], "train_pairs": result.train,
            "units": dict(units) if units is not None else None, "normalisation": result.normalisation,
            "partial": bool(result.partial), "groups": result.groups,
            "ranking_scale": (None if out.get("scale") is None else
                              {n: float(v) for n, v in zip(result.state_names, out["scale"])}),
            "devices": [str(d) for d in jax.devices()], "dtype": c.dtype}
    numerics = R.numerics_by_design(result.groups)
    paths = R.write_tables(out_dir, f"{c.name}_{mode}", rows, result.state_names,
                           label=f"{c.name}, {mode}" + (" (PARTIAL)" if result.partial else ""), meta=meta,
                           units=units, numerics=numerics, scale=out.get("scale"))
    out["paths"] += list(paths.values())
    md.append(R.markdown_table(rows, result.state_names, label=f"{mode} mode", units=units,
                               scale=out.get("scale")) + "\n")
    md.append(R.numerics_sentence(numerics, c.dtype) + "\n\n")
    if out.get("scale") is not None:
        md.append("The columns' units differ, so rows are ranked (best, selection) by the mean over columns "
                  "of MSE / persistence MSE, the table's score column (persistence over every step of the "
                  "evaluation data: " + ", ".join(
                      f"{n} {v:.3g}" for n, v in zip(result.state_names, out["scale"])) + ").\n\n")
    if figures and mode == "online":
        fig = R.error_bar_figure(rows, result.state_names, out_dir / f"{c.name}_online_errorbars.png", units=units)
        out["paths"].append(fig)
        md.append(f"![error bars]({fig.name})\n\n")


def _write_selection(out, md, prepared, out_dir, result, unit) -> None:
    c = prepared.config
    sel = select_design(result, held_out=c.selection.held_out, seed=int(c.selection.seed),
                        methods=_names(c.selection.methods) or None, scale=out["scale"])
    out["selection"] = sel
    p = R.write_json(out_dir / f"{c.name}_selection.json", {
        "train_trials": sel.train_trials, "held_out_trials": sel.test_trials,
        "chosen": {"design": sel.chosen.design, "n_t": R.window_length(sel.chosen.n_t),
                   "design_fields": prepared.designs[sel.chosen.design_index].to_dict(),
                   "train_mse": sel.chosen.overall},
        "held_out": R.rows_to_records([sel.held_out], result.state_names)[0],
        "ranking": [{"design": r.design, "n_t": R.window_length(r.n_t), "train_mse": r.overall} for r in sel.ranking[:20]]})
    out["paths"].append(p)
    md.append(f"**Model selection** on {len(sel.train_trials)} training trials: `{sel.chosen.design}`, "
              f"N_T = {sel.chosen.n_t} (train MSE {sel.chosen.overall:.4g} {unit}); on "
              f"{len(sel.test_trials)} held-out trials: {sel.held_out.overall:.4g} {unit}.\n\n")
