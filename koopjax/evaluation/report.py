"""Tables (JSON, CSV, Markdown) and PNG figures of evaluation results.

Not jittable: writes files; matplotlib is imported inside the figure functions only.
"""

from __future__ import annotations

import csv
import json
import math
import pathlib
from typing import Sequence

import numpy as np

from koopjax.data.dataset import to_jsonable
from koopjax.evaluation.metrics import SummaryRow, finger_groups


def _num(v):
    v = float(v)
    return v if math.isfinite(v) else None


def rows_to_records(rows: Sequence[SummaryRow], state_names: Sequence[str]) -> list[dict]:
    """JSON-ready records: one per (design, ``N_T``) with per-finger ``[x, y, z]`` mean/std."""
    out = []
    for r in rows:
        rec = {"design": r.design, "method": r.method, "n_t": r.n_t, "overall_mse": _num(r.overall),
               "trials": r.trials, "rows": r.rows, "skipped": r.skipped,
               "mse_mean": {g: [_num(r.mean[i]) for i in idx] for g, idx in finger_groups(state_names)},
               "mse_std": {g: [_num(r.std[i]) for i in idx] for g, idx in finger_groups(state_names)}}
        if r.rollout is not None:
            rec["rollout_mse"] = [_num(v) for v in r.rollout]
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
    """Writes ``obj`` as indented JSON (NaN as null). Not jittable: writes a file."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)

    path.write_text(json.dumps(to_jsonable(obj), indent=1, allow_nan=False) + "\n")
    return path


def write_csv(path, rows: Sequence[SummaryRow], state_names: Sequence[str], extra: dict | None = None) -> pathlib.Path:
    """Long-format CSV: one line per (design, ``N_T``, coordinate) with mean, std, counts."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    extra = dict(extra or {})
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow([*extra, "method", "design", "n_t", "coordinate", "mse_mean", "mse_std", "trials", "rows", "skipped"])
        for r in rows:
            for i, name in enumerate(state_names):
                w.writerow([*extra.values(), r.method, r.design, r.n_t, name, f"{r.mean[i]:.6g}", f"{r.std[i]:.6g}",
                            r.trials, r.rows, r.skipped])
    return path


def fmt_triple(values, scale: float | None = None) -> str:
    """``[a, b, c]`` with 3 significant digits, optionally divided by ``scale``."""
    vals = [v / scale if scale else v for v in values]
    return "[" + ", ".join("nan" if not np.isfinite(v) else f"{v:.3g}" for v in vals) + "]"


def markdown_table(rows: Sequence[SummaryRow], state_names: Sequence[str], *, label: str = "",
                   with_std: bool = True) -> str:
    """Table I layout: method, design, ``N_T``, ``[x, y, z]`` MSE per finger, skipped rows."""
    groups = finger_groups(state_names)
    head = ["method", "design", "N_T"] + [f"MSE {g}" for g, _ in groups] + ["trials", "skipped"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r.method, r.design, "offline" if r.n_t == 0 else str(r.n_t)]
        for _, idx in groups:
            cell = fmt_triple(r.mean[idx])
            if with_std:
                cell += " ± " + fmt_triple(r.std[idx])
            cells.append(cell)
        cells += [str(r.trials), str(r.skipped)]
        lines.append("| " + " | ".join(cells) + " |")
    title = f"**{label}** (MSE in mm², mean ± 1σ over trials)\n\n" if label else ""
    return title + "\n".join(lines) + "\n"


def error_bar_figure(rows: Sequence[SummaryRow], state_names: Sequence[str], path, *,
                     title: str = "One-step prediction MSE, mean ± 1σ over trials") -> pathlib.Path:
    """The paper's error-bar figure: one row of panels per method, one panel per finger,
    MSE of ``x, y, z`` against ``N_T`` with 1-σ error bars (log scale).

    Not jittable: draws and writes a PNG.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = finger_groups(state_names)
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
                ax.set_ylabel(f"{design}\nMSE (mm²)", fontsize=8)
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
                 label: str = "", meta: dict | None = None) -> dict:
    """Writes ``name.json``, ``name.csv`` and ``name.md`` under ``out_dir``; returns the paths."""
    out_dir = pathlib.Path(out_dir)
    paths = {
        "json": write_json(out_dir / f"{name}.json", {"meta": meta or {}, "rows": rows_to_records(rows, state_names)}),
        "csv": write_csv(out_dir / f"{name}.csv", rows, state_names),
    }
    md = out_dir / f"{name}.md"
    md.write_text(markdown_table(rows, state_names, label=label))
    paths["md"] = md
    return paths
