"""Tables (JSON, CSV, Markdown) and PNG figures of evaluation results.

Not jittable: writes files; matplotlib is imported inside the figure functions only.
"""

from __future__ import annotations

import csv
import json
import math
import os
import pathlib
from typing import Sequence

import numpy as np

from koopjax.data.dataset import to_jsonable
from koopjax.evaluation.metrics import (MIN_COVERAGE, SummaryRow, common_unit, coverage, finger_groups, mse_units,
                                        score)


def _num(v):
    v = float(v)
    return v if math.isfinite(v) else None


def numerics_by_design(groups: Sequence[dict]) -> dict:
    """``{design label: {"dtype", "features", "ridge", "rcond", "rcond_rule", "solver", "route"}}`` from a
    sweep's group records (:attr:`~koopjax.evaluation.sweep.SweepResult.groups`); baselines
    have only ``dtype``. A design recomputed on another route keeps its last record's."""
    out = {}
    for g in groups:
        for label in g.get("designs", ()):
            out[label] = {"dtype": g.get("dtype"), **(g.get("numerics") or {}).get(label, {})}
    return out


def numerics_sentence(numerics: dict, dtype: str) -> str:
    """A summary's note on the precision and, one item per setting, each EDMD design's ridge and tolerance."""
    parts = {}
    for label, how in numerics.items():
        if "rcond" not in how:
            continue
        tolerance = ("no rcond (ridge > 0)" if how["rcond"] is None
                     else f"rcond {how['rcond']:.3g} ({how['rcond_rule']}, N = {how['features']})")
        key = f"ridge {how['ridge']:g}, {tolerance}, solver {how['solver']} ({how['route']} route)"
        parts.setdefault(key, []).append(f"`{label}`")
    text = f"Computed in {dtype}."
    if parts:
        text += " EDMD least squares:\n\n" + "\n".join(f"- {k}: {_first_names(v)}" for k, v in parts.items())
    return text


def _first_names(names: list, shown: int = 3) -> str:
    """``a, b, c and 9 more`` (all of them up to one more than ``shown``)."""
    if len(names) <= shown + 1:
        return ", ".join(names)
    return f"{', '.join(names[:shown])} and {len(names) - shown} more"


def window_length(n_t: int) -> int | None:
    """``N_T`` as the JSON and CSV files write it: ``None`` (an empty cell) for a model fitted
    once offline, which the sweep runs as ``N_T = 0``."""
    return None if int(n_t) == 0 else int(n_t)


def rows_to_records(rows: Sequence[SummaryRow], state_names: Sequence[str], numerics: dict | None = None) -> list[dict]:
    """JSON-ready records: one per (design, ``N_T``; ``None`` for a model fitted once offline)
    with the mean/std over trials, the pooled
    MSE and every trial's MSE per column group (per finger ``[x, y, z]`` for a gripper, else
    per state), and with ``numerics`` (:func:`numerics_by_design`) how each design was solved."""
    groups = finger_groups(state_names)
    out = []
    for r in rows:
        pooled = r.pooled if r.pooled is not None else np.full(len(state_names), np.nan)
        rec = {"design": r.design, "method": r.method, "n_t": window_length(r.n_t),
               "overall_mse": _num(r.overall),
               "pooled_overall_mse": _num(r.pooled_overall),
               "trials": r.trials, "rows": r.rows, "skipped": r.skipped,
               "mse_mean": {g: [_num(r.mean[i]) for i in idx] for g, idx in groups},
               "mse_std": {g: [_num(r.std[i]) for i in idx] for g, idx in groups},
               "mse_pooled": {g: [_num(pooled[i]) for i in idx] for g, idx in groups},
               "mse_per_trial": {name: {g: [_num(v[i]) for i in idx] for g, idx in groups}
                                 for name, v in (r.per_trial or {}).items()}}
        if r.rollout is not None:
            rec["rollout_mse"] = [_num(v) for v in r.rollout]
        if numerics and r.design in numerics:
            rec["numerics"] = numerics[r.design]
        out.append(rec)
    return out


def save_figure(fig, path, dpi: int = 110) -> pathlib.Path:
    """Lays out, writes (creating folders) and closes a matplotlib figure. Not jittable: I/O."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def write_json(path, obj) -> pathlib.Path:
    """Writes ``obj`` as indented JSON (NaN as null), atomically: the text goes to a temporary
    file in the same folder, which then replaces ``path``, so a reader (or a run killed
    mid-write) sees the old file or the new one, never half of one. Not jittable: writes a file."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(to_jsonable(obj), indent=1, allow_nan=False) + "\n"
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


NUMERICS_COLUMNS = ("dtype", "ridge", "rcond", "solver", "route")


def write_csv(path, rows: Sequence[SummaryRow], state_names: Sequence[str], extra: dict | None = None,
              units: dict | None = None, numerics: dict | None = None) -> pathlib.Path:
    """Long-format CSV: one line per (design, ``N_T``, coordinate; ``N_T`` empty for a model
    fitted once offline) with the mean and std over
    trials, the pooled MSE, the MSE's unit (from the dataset's ``units``) and counts; with
    ``numerics`` (:func:`numerics_by_design`) also the dtype, ridge, rcond as applied and solver
    of each design (empty where a design has none: the baselines)."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    extra = dict(extra or {})
    unit = mse_units(state_names, units)
    tail = NUMERICS_COLUMNS if numerics else ()
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow([*extra, "method", "design", "n_t", "coordinate", "mse_mean", "mse_std", "mse_pooled", "unit",
                    "trials", "rows", "skipped", *tail])
        for r in rows:
            pooled = r.pooled if r.pooled is not None else np.full(len(state_names), np.nan)
            how = (numerics or {}).get(r.design, {})
            cells = ["" if how.get(k) is None else (f"{how[k]:.3g}" if isinstance(how[k], float) else how[k])
                     for k in tail]
            for i, name in enumerate(state_names):
                w.writerow([*extra.values(), r.method, r.design, "" if r.n_t == 0 else r.n_t, name, f"{r.mean[i]:.6g}", f"{r.std[i]:.6g}",
                            f"{pooled[i]:.6g}", unit[i], r.trials, r.rows, r.skipped, *cells])
    return path


def unit_phrase(state_names: Sequence[str], units: dict | None) -> str:
    """``"mm²"`` when every state column shares a unit, else ``"each column's unit squared"``."""
    shared = common_unit(state_names, units)
    return shared if shared is not None else "each column's unit squared"


def _group_header(name: str, idx, state_names, units) -> str:
    if units is None:
        return f"MSE {name}"
    unit = mse_units(state_names, units)
    if len(idx) == 1:
        return f"MSE {name} [{unit[idx[0]]}]"
    found = {unit[i] for i in idx}
    return f"MSE {name} [{found.pop()}]" if len(found) == 1 else f"MSE {name}"


def fmt_triple(values, scale: float | None = None) -> str:
    """``[a, b, c]`` with 3 significant digits, optionally divided by ``scale``."""
    vals = [v / scale if scale else v for v in values]
    return "[" + ", ".join("nan" if not np.isfinite(v) else f"{v:.3g}" for v in vals) + "]"


def markdown_table(rows: Sequence[SummaryRow], state_names: Sequence[str], *, label: str = "",
                   with_std: bool = True, units: dict | None = None, scale=None) -> str:
    """Table I layout: method, design, ``N_T``, MSE per column group (``[x, y, z]`` per finger
    for a gripper, one column per state otherwise) as mean ± 1σ over trials, the pooled MSE
    averaged over coordinates, trials and skipped rows (a row that scored fewer than
    :data:`~koopjax.evaluation.metrics.MIN_COVERAGE` of the samples is marked not ranked).
    Units come from ``units`` (the dataset's column -> unit map). With ``scale`` (columns of
    different units, :func:`~koopjax.evaluation.metrics.persistence_scale`) the averaged
    column is the ranking score, the mean over columns of MSE / persistence MSE, instead of a
    mean of MSEs in different units."""
    groups = finger_groups(state_names)
    last = "pooled MSE (mean over columns)" if scale is None else "score: MSE / persistence, mean over columns"
    head = (["method", "design", "N_T"] + [_group_header(g, idx, state_names, units) for g, idx in groups]
            + [last, "trials", "skipped"])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r, cover in zip(rows, coverage(rows)):
        cells = [r.method, r.design, "offline" if r.n_t == 0 else str(r.n_t)]
        for _, idx in groups:
            cell = fmt_triple(r.mean[idx])
            if with_std and r.trials > 1:      # a spread over one trial is undefined, not 0
                cell += " ± " + fmt_triple(r.std[idx])
            cells.append(cell)
        skipped = str(r.skipped)
        if cover < MIN_COVERAGE:
            skipped += f" (scored {cover:.0%} of the samples: not ranked)"
        average = r.pooled_overall if scale is None else score(r, scale)
        cells += [fmt_triple([average])[1:-1], str(r.trials), skipped]
        lines.append("| " + " | ".join(cells) + " |")
    tail = ("the pooled MSE over all evaluated rows" if scale is None else
            "the ranking score, unit-free, as the columns' units differ")
    title = (f"**{label}** (MSE in {unit_phrase(state_names, units)}; mean ± 1σ of the per-trial MSEs, "
             f"and {tail})\n\n" if label else "")
    return title + "\n".join(lines) + "\n"


def error_bar_figure(rows: Sequence[SummaryRow], state_names: Sequence[str], path, *,
                     title: str = "One-step prediction MSE, mean ± 1σ over trials",
                     units: dict | None = None) -> pathlib.Path:
    """The paper's error-bar figure: one row of panels per method, one panel per finger,
    MSE of ``x, y, z`` against ``N_T`` with 1-σ error bars (log scale).

    Not jittable: draws and writes a PNG.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = finger_groups(state_names)
    unit = unit_phrase(state_names, units) if common_unit(state_names, units) else "unit²"
    methods = list(dict.fromkeys(r.design for r in rows))
    fig, axes = plt.subplots(len(methods), len(groups), figsize=(3.2 * len(groups), 2.4 * len(methods)),
                             squeeze=False, sharex=True)
    colors = ["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple"]
    for i, design in enumerate(methods):
        mine = sorted([r for r in rows if r.design == design], key=lambda r: r.n_t)
        nts = np.array([r.n_t for r in mine], float)
        for j, (g, idx) in enumerate(groups):
            ax = axes[i, j]
            for c, k in enumerate(idx):
                mean = np.array([r.mean[k] for r in mine])
                std = np.array([r.std[k] for r in mine])
                off = (c - (len(idx) - 1) / 2) * 0.15
                lower = np.minimum(std, mean * 0.999)  # keep the bar inside a log axis
                ax.errorbar(nts + off, mean, yerr=[lower, std], fmt="o", ms=3, capsize=2,
                            color=colors[c % len(colors)], label=state_names[k])
            ax.set_yscale("log")
            if i == 0:
                ax.set_title(g)
            if j == 0:
                ax.set_ylabel(f"{design}\nMSE ({unit})", fontsize=8)
            if i == len(methods) - 1:
                ax.set_xlabel("N_T")
            ax.legend(fontsize=6, loc="best")
            ax.grid(True, alpha=0.3)
    fig.suptitle(title, fontsize=10)
    return save_figure(fig, path)


def prediction_figure(result, X, path, *, design: int = 0, n_t: int = 0, trial: int = 0) -> pathlib.Path:
    """Truth ``X (L, n)`` and one-step predictions of one trial, one panel per state coordinate.

    Not jittable: draws and writes a PNG.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    P = result.predictions[design, n_t, trial]
    n = P.shape[-1]
    cols = 3
    fig, axes = plt.subplots(-(-n // cols), cols, figsize=(10, 2.2 * -(-n // cols)), squeeze=False, sharex=True)
    for i in range(n):
        ax = axes[i // cols, i % cols]
        ax.plot(X[:, i], "k-", lw=1, label="truth")
        ax.plot(P[:, i], "o", ms=3, label="prediction")
        ax.set_title(result.state_names[i], fontsize=8)
    fig.tight_layout()
    path = pathlib.Path(path)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def write_tables(out_dir, name: str, rows: Sequence[SummaryRow], state_names: Sequence[str], *,
                 label: str = "", meta: dict | None = None, units: dict | None = None,
                 numerics: dict | None = None, scale=None) -> dict:
    """Writes ``name.json``, ``name.csv`` and ``name.md`` under ``out_dir``; returns the paths.

    The JSON's ``meta`` gains ``units`` (state column -> unit of its MSE) when ``units`` is given;
    ``numerics`` (:func:`numerics_by_design`) goes into the JSON records and the CSV's columns;
    ``scale`` (see :func:`markdown_table`) sets the Markdown table's averaged column.
    """
    out_dir = pathlib.Path(out_dir)
    meta = dict(meta or {})
    if units is not None:
        meta.setdefault("mse_units", dict(zip(state_names, mse_units(state_names, units))))
    paths = {
        "json": write_json(out_dir / f"{name}.json",
                           {"meta": meta, "rows": rows_to_records(rows, state_names, numerics)}),
        "csv": write_csv(out_dir / f"{name}.csv", rows, state_names, units=units, numerics=numerics),
    }
    md = out_dir / f"{name}.md"
    md.write_text(markdown_table(rows, state_names, label=label, units=units, scale=scale))
    paths["md"] = md
    return paths
