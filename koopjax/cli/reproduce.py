"""``koopjax reproduce [--quick]``: the paper's experiments on the simulator, and ``REPORT.md``.

Steps (all outputs under ``--out``, default ``runs/reproduce``):

1. simulate the paper's datasets with the simulator protocols (``configs/unloaded_offline.py``,
   ``loaded_offline.py``, ``online_trials.py``): 32 unloaded constant-PWM sets (moving-average
   filtered), 8 loaded grasps of objects 1–3, 8 online grasps of object 1;
2. Table I: offline rows (fit on the unloaded / loaded sets, predict the online trials) and
   online rows (``N_T = 5``) — ``configs/table1.py``;
3. the error-bar figure: online MSE, mean ± 1σ over the 8 trials, ``N_T = 3, 5, 10`` —
   ``configs/errorbars.py``; beside the paper's methods, the adaptive rows of
   :data:`ADAPTIVE_ROWS` (prior fitted on the unloaded sets of step 1, settings the
   ``koopjax evaluate`` defaults), which also give Table I extra online rows;
4. Table II: training time per step (:mod:`koopjax.evaluation.timing`);
5. model selection over a design sweep (``configs/design_sweep.py``; a reduced grid with
   ``--quick``);
6. the grasp table (Table III) when :mod:`koopjax.evaluation.grasping` is available
   (``configs/grasp.py``: every method side by side on one seed — online ACD-EDMD MPC, open
   loop, offline-model MPC, online SINDy MPC and :data:`ADAPTIVE_GRASP` — 6 objects × 2 plates
   × 10 trials; ``--quick``: the grasp command's smoke size);
7. ``REPORT.md``: our numbers beside the paper's (read from the ``paper_reference.json``
   shipped in the package, :mod:`koopjax.data.paper`, or ``--paper-reference``).

``--quick`` shrinks the sizes (8 unloaded sets, fewer LSTM steps, a small design grid, a
smoke-size grasp run) to finish in minutes on 2 cores.
"""

from __future__ import annotations

import argparse

STEPS = ("simulate", "table1", "errorbars", "table2", "selection", "grasp")
# Adaptive online rows beside the paper's in Table I and the error-bar figure (the plain Alg. 1
# rows are unchanged); acd_edmd_prior is the project's default pick. Their settings are the
# evaluate defaults (koopjax.evaluation.runner.base_config), chosen by
# experiments/adaptive_study.py on simulator seeds 1-3; reproduce simulates seed 0.
ADAPTIVE_ROWS = ("acd_edmd_prior", "acd_edmd_gated", "acd_edmd_kalman")
# The adaptive grasp method added to Table III (settings: configs/grasp.py, `adaptive`).
ADAPTIVE_GRASP = "adaptive_acd_edmd"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="runs/reproduce", help="output directory")
    parser.add_argument("--quick", action="store_true", help="small sizes (minutes on 2 cores)")
    parser.add_argument("--paper-reference", default=None, help="path of paper_reference.json "
                        "(default: the one shipped in the package, koopjax/data/paper_reference.json)")
    parser.add_argument("--skip", default="", help=f"comma-separated steps to skip: {', '.join(STEPS)}")
    parser.add_argument("--threads", type=int, default=2, help="simulator threads")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def find_paper_reference(explicit=None):
    """``paper_reference.json``: ``explicit``, else the one shipped in the package.

    Returns:
      ``(path or None, message)``; None (and the reason) only when ``explicit`` does not exist.
    """
    from koopjax.data.paper import paper_reference_file
    from koopjax.errors import ConfigError

    try:
        path = paper_reference_file(explicit)
    except ConfigError as err:
        return None, f"--paper-reference: {err}"
    return path, str(path)


def _log(msg: str) -> None:
    import sys

    print(f"koopjax reproduce: {msg}", file=sys.stderr, flush=True)


def _simulate(name: str, out_dir, overrides: dict, threads: int):
    from koopjax.config import load_config
    from koopjax.plants.protocols import run_protocol

    config = load_config(name)
    for k, v in overrides.items():
        config[k] = v
    config.threads = threads
    res = run_protocol(config, out_dir)
    return res["filtered"] or res["raw"], res["raw"]


def _earlier_dataset(folder):
    """The filtered (else raw) dataset an earlier ``reproduce`` wrote under ``folder``."""
    from koopjax.errors import ConfigError

    for sub in ("filtered", "raw"):
        if (folder / sub / "dataset.json").is_file():
            return folder / sub
    raise ConfigError(f"--skip simulate: no dataset of an earlier run at {folder}/filtered or {folder}/raw; "
                      "run without --skip simulate once (with the same --out) first")


def _eval(config_name: str, out_dir, data, train=None, *, overrides=(), quiet=False):
    from koopjax.config import load_config
    from koopjax.evaluation.runner import evaluate, prepare

    config = load_config(config_name, list(overrides))
    return evaluate(prepare(config, str(data), str(train) if train else None), out_dir, progress=not quiet)


def _triple(values, scale=1.0) -> str:
    import numpy as np

    return "[" + ", ".join("nan" if not np.isfinite(v) else f"{v / scale:.3g}" for v in values) + "]"


def _table1_markdown(offline: dict, online_rows, state_names, paper) -> str:
    """Paper Table I rows beside ours (ours in mm², paper in its units × its magnitude)."""
    from koopjax.evaluation.metrics import finger_groups

    groups = finger_groups(state_names)
    lines = ["| method | dataset | ours: MSE finger 1 / 2 / 3 [x, y, z] (mm²) | paper: finger 1 / 2 / 3 (× magnitude) |",
             "|---|---|---|---|"]

    def ours(row):
        return " / ".join(_triple(row.mean[idx]) for _, idx in groups)

    def paper_cell(method, dataset):
        if paper is None:
            return "n/a"
        for p in paper["table_I_prediction_mse"]["rows"]:
            if p["method"] == method and p["dataset"] == dataset:
                return " / ".join(_triple(p[f"finger{i}"]) for i in (1, 2, 3)) + f" (×{p['scale']:g})"
        return "—"

    for dataset, rows in offline.items():
        for r in rows:
            lines.append(f"| {r.method} ({r.design}) | {dataset} | {ours(r)} | {paper_cell(r.method, dataset)} |")
    for r in online_rows:
        lines.append(f"| {r.method} ({r.design}) | online, N_T = {r.n_t} | {ours(r)} | {paper_cell(r.method, 'online')} |")
    return "\n".join(lines) + "\n"


# The report's heading of each step that has its own section (the grasp step's note says why it did not run).
SECTION_TITLES = {"table1": "Table I: one-step prediction MSE per finger",
                  "errorbars": "Prediction accuracy against N_T (the paper's error-bar figure)",
                  "table2": "Table II: training time per step",
                  "selection": "Model selection over a design sweep"}


def _skipped(step: str) -> list:
    """The report's lines for a step left out with ``--skip``."""
    return [f"## {SECTION_TITLES[step]}", "", "Not run: skipped (--skip).", ""]


def grasp_methods(available, configured) -> tuple:
    """The grasp methods of Table III: every ``configured`` method, plus :data:`ADAPTIVE_GRASP`.

    The full and the quick run alike score every row side by side on the same seed (the
    grasp config's default ``methods`` are the paper's online controller, the open-loop floor,
    the offline-model MPC, online SINDy and the adaptive MPC).

    Args:
      available: the methods :mod:`koopjax.evaluation.grasping` offers.
      configured: ``methods`` of the grasp config.

    Raises:
      ConfigError: when ``available`` lacks :data:`ADAPTIVE_GRASP` (the table would silently
        miss its adaptive row).
    """
    from koopjax.errors import ConfigError

    if ADAPTIVE_GRASP not in available:
        raise ConfigError(f"reproduce: Table III needs the grasp method {ADAPTIVE_GRASP!r}, which "
                          f"koopjax.evaluation.grasping does not offer (it has {', '.join(available)}); "
                          "install a version that has it, or pass --skip grasp")
    methods = tuple(configured)
    return methods if ADAPTIVE_GRASP in methods else methods + (ADAPTIVE_GRASP,)


def _adaptive_note(online_rows) -> str:
    """REPORT.md paragraph naming Table I's adaptive online rows and where their settings come from."""
    from koopjax.evaluation.designs import Design

    names = {Design(method=m).display_method for m in ADAPTIVE_ROWS}
    shown = [r for r in online_rows if r.method in names]
    if not shown:
        return "Adaptive rows: none (the error-bar sweep ran without them)."
    return ("Adaptive online rows (beyond the paper; the plain Alg. 1 rows above are unchanged): "
            + ", ".join(f"{r.method} (`{r.design}`)" for r in shown)
            + ". Each refits on the same last N_T = 5 pairs but anchors the fit to a prior fitted once on the "
            "unloaded offline sets of this run: prior-anchored ridge toward it, an information-gated update "
            "that moves it only along directions the window excites, and a Kalman tracker started from it. "
            "Their settings are `koopjax evaluate`'s defaults, chosen by `experiments/adaptive_study.py` on "
            "simulator seeds 1–3 (MSE relative to persistence on identical samples), never on this report's "
            "seed 0. `ACD-EDMD prior` is the project's default pick.")


def run(args) -> int:
    """Not jittable: simulates, evaluates and writes files."""
    import json
    import pathlib
    import shutil
    import time

    from koopjax.evaluation import report as R
    from koopjax.evaluation import timing

    skip = {s.strip() for s in args.skip.split(",") if s.strip()}
    bad = skip - set(STEPS)
    if bad:
        from koopjax.errors import ConfigError

        raise ConfigError(f"--skip: unknown step(s) {sorted(bad)}; steps are {', '.join(STEPS)}")
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    quick = bool(args.quick)
    ref_path, ref_msg = find_paper_reference(args.paper_reference)
    paper = json.loads(ref_path.read_text()) if ref_path is not None else None
    if paper is None:
        _log(ref_msg)
    t_start = time.perf_counter()
    seconds = {}
    lstm_steps = 30 if quick else 100

    # 1. datasets -----------------------------------------------------------------------
    t0 = time.perf_counter()
    data = out / "data"
    if "simulate" in skip:
        unloaded, loaded, online = (_earlier_dataset(data / name) for name in ("unloaded", "loaded", "online"))
        _log(f"reusing the datasets of an earlier run under {data} (--skip simulate)")
    else:
        _log("simulating the paper's datasets (unloaded offline, loaded offline, online)")
        unloaded, _ = _simulate("unloaded_offline", data / "unloaded", {"n_sets": 8 if quick else 32}, args.threads)
        loaded, _ = _simulate("loaded_offline", data / "loaded", {}, args.threads)
        online, _ = _simulate("online_trials", data / "online", {}, args.threads)
        seconds["simulate"] = time.perf_counter() - t0

    # 2–3. error bars (online rows of Table I come from its N_T = 5) and offline Table I ---
    lstm_override = [f"--config.lstm.num_steps={lstm_steps}"]
    eb = None
    if "errorbars" not in skip or "table1" not in skip:
        t0 = time.perf_counter()
        _log("online sweep for the error-bar figure (N_T = 3, 5, 10), adaptive rows' prior fitted on " + str(unloaded))
        from koopjax.config import load_config

        eb_methods = tuple(load_config("errorbars").methods) + ADAPTIVE_ROWS
        eb = _eval("errorbars", out / "errorbars", online, unloaded, quiet=args.quiet,
                   overrides=lstm_override + ["--config.methods=" + ",".join(eb_methods)])
        seconds["errorbars"] = time.perf_counter() - t0
    offline = {}
    if "table1" not in skip:
        t0 = time.perf_counter()
        for label, train in (("offline_unloaded", unloaded), ("offline_loaded", loaded)):
            _log(f"Table I, {label}: fit on {train}, predict the online trials")
            res = _eval("table1", out / "table1" / label, online, train,
                        overrides=["--config.mode=offline", "--config.methods=acd_edmd,sindy,edmdc,persistence",
                                   f"--config.name={label}"], quiet=args.quiet)
            offline[label] = res["offline"]
        seconds["table1"] = time.perf_counter() - t0
    # 4. Table II ----------------------------------------------------------------------------
    timing_rows = None
    if "table2" not in skip:
        t0 = time.perf_counter()
        _log("Table II: training time per step")
        from koopjax.data.dataset import read_dataset

        tr = read_dataset(online).trials[0]
        Xo, Uo = tr.pairs()
        timing_rows = timing.training_time_per_step(Xo, Uo, repeats=1 if quick else 3, lstm_steps=100)
        R.write_json(out / "table2.json", {"machine": timing.machine_description(),
                                           "rows": [r._asdict() for r in timing_rows]})
        seconds["table2"] = time.perf_counter() - t0
    # 5. model selection ------------------------------------------------------------------
    sel = None
    if "selection" not in skip:
        t0 = time.perf_counter()
        _log("design sweep with model selection" + (" (reduced grid)" if quick else ""))
        ov = ["--config.selection.enabled=true"]
        if quick:
            ov += ["--config.n_t=3,5,10", "--config.methods=acd_edmd,persistence",
                   "--config.acd_edmd.dictionary=gripper,rbf", "--config.acd_edmd.order=1",
                   "--config.acd_edmd.coordinate=z", "--config.acd_edmd.seed=0",
                   "--config.acd_edmd.ridge=0.0,0.001", "--config.acd_edmd.prior=none",
                   "--config.acd_edmd.cross_terms=true,false"]
        sw = _eval("design_sweep", out / "design_sweep", online, overrides=ov, quiet=args.quiet)
        sel = sw["selection"]
        seconds["selection"] = time.perf_counter() - t0
    # 6. grasp table -------------------------------------------------------------------------
    grasp_md, grasp_note = None, None
    if "grasp" not in skip:
        import importlib.util

        if importlib.util.find_spec("koopjax.evaluation.grasping") is None:
            grasp_note = "the grasping experiment (koopjax.evaluation.grasping) is not in this version"
        else:
            t0 = time.perf_counter()
            _log("grasp experiment (Table III)" + (" at smoke size" if quick else ""))
            from koopjax.config import load_config
            from koopjax.evaluation.grasping import METHODS as GRASP_METHODS
            from koopjax.evaluation.grasping import run_grasp_experiment

            gconf = load_config("grasp")
            if quick:
                from koopjax.cli.grasp import quick_overrides

                quick_overrides(gconf)
            gconf.methods = grasp_methods(GRASP_METHODS, gconf.methods)
            gconf.threads = args.threads
            if args.paper_reference and ref_path is not None and "paper_reference" in gconf:
                gconf.paper_reference = str(ref_path)
            res = run_grasp_experiment(gconf, out / "grasp")
            grasp_md = pathlib.Path(res["paths"]["table_md"]).read_text()
            seconds["grasp"] = time.perf_counter() - t0
    total = time.perf_counter() - t_start

    # 7. REPORT.md ---------------------------------------------------------------------------
    figs = out / "figures"
    figs.mkdir(exist_ok=True)
    md = ["# koopjax reproduction report", "",
          f"Run: `koopjax reproduce{' --quick' if quick else ''}"
          f"{' --skip ' + ','.join(s.strip() for s in args.skip.split(',') if s.strip()) if skip else ''}` "
          f"in {total / 60:.1f} min on "
          f"{timing.machine_description()}.",
          "All data come from the MuJoCo simulator of this repository (`koopjax simulate` protocols), "
          "not from the authors' rig: our numbers are the simulator's; the paper's are the real rig's. "
          "Tip positions are in millimetres in the plate frame, so our MSE is in mm²; the paper does not "
          "state its units, so compare orders of magnitude and rankings, not values.", ""]
    md.append(f"Paper reference: {ref_msg}." if paper is not None else f"**Paper reference missing**: {ref_msg}.")
    md.append("")
    md.append("Steps and wall time: " + (", ".join(f"{k} {v:.0f} s" for k, v in seconds.items()) or "none run") + "."
              + (f" The datasets are an earlier run's, under {data} (--skip simulate)." if "simulate" in skip else ""))
    md.append("")
    if eb is not None and "table1" not in skip:
        state_names = eb["results"]["online"].state_names
        online_rows = [r for r in eb["online"] if r.n_t == 5]
        md += [f"## {SECTION_TITLES['table1']}", "",
               "Offline rows: fit once on all pairs of the unloaded (32 filtered constant-PWM sets"
               + (", 8 with --quick" if quick else "") + ") or loaded (8 grasps) data, predict every step of "
               "the 8 online trials. Online rows: refit on the last N_T = 5 pairs at every step "
               "(the paper does not state N_T for Table I). Ours: mean over the 8 trials. "
               "Persistence (x_{t+1} = x_t) and EDMDc are extra rows, not in the paper.", "",
               _adaptive_note(online_rows), "",
               _table1_markdown(offline, online_rows, state_names, paper), ""]
        worst = {r.method: r.overall for r in online_rows}
        if "persistence" in worst:
            beat = [m for m, v in worst.items() if m != "persistence" and v < worst["persistence"]]
            md.append("Online, N_T = 5, mean over coordinates: " + ", ".join(f"{m} {v:.3g} mm²" for m, v in worst.items())
                      + f". Methods beating the persistence floor: {', '.join(beat) if beat else 'none'}.")
            md.append("")
    if eb is not None and "errorbars" not in skip:
        fig = pathlib.Path([p for p in eb["paths"] if str(p).endswith("errorbars.png")][0])
        shutil.copy(fig, figs / "errorbars.png")
        md += [f"## {SECTION_TITLES['errorbars']}", "",
               "Online one-step MSE, mean ± 1σ over the 8 online trials. The ACD-EDMD prior / gated / Kalman "
               "rows are the adaptive methods of Table I (not in the paper).", "",
               "![error bars](figures/errorbars.png)", "",
               R.markdown_table(eb["online"], eb["results"]["online"].state_names), ""]
    for step in ("table1", "errorbars", "table2"):
        if step in skip:
            md += _skipped(step)
    if timing_rows is not None:
        md += [f"## {SECTION_TITLES['table2']}", "",
               "Ours: median wall time of one jitted refit call on one window (dispatch included) / per-step time "
               "of the whole jitted online loop (refit + predict, one `lax.scan`). ACD-EDMD: the 29-term "
               "dictionary, exact pseudo-inverse; SINDy: 60 ADMM iterations; LSTM: 100 Adam steps. "
               "The paper's times are MATLAB on their machine. Wall-clock times: other jobs running at the same "
               "time make them longer.", "",
               timing.timing_markdown(timing_rows, paper.get("table_II_training_time_per_step_s") if paper else None), ""]
    if sel is not None:
        md += [f"## {SECTION_TITLES['selection']}", "",
               f"Chosen on {len(sel.train_trials)} training trials ({', '.join(sel.train_trials)}), "
               f"reported on {len(sel.test_trials)} held-out trials ({', '.join(sel.test_trials)}):", "",
               f"- chosen: `{sel.chosen.design}`, N_T = {sel.chosen.n_t}; training MSE {sel.chosen.overall:.4g} mm²",
               f"- held-out MSE (mean over coordinates): {sel.held_out.overall:.4g} mm²",
               "- top of the ranking: " + "; ".join(f"`{r.design}` N_T={r.n_t}: {r.overall:.3g}" for r in sel.ranking[:5]),
               ""]
    if "selection" in skip:
        md += _skipped("selection")
    md += ["## Table III: grasp success", ""]
    if grasp_md:
        md += [f"`{ADAPTIVE_GRASP}` (not in the paper) is the Alg. 1 MPC on ACD-EDMD refit on the last N_T pairs "
               "and anchored to the offline model fitted on each plate's unloaded sets (as `offline_acd_edmd`'s); "
               "its estimator and MPC settings (`configs/grasp.py`, key `adaptive`) were chosen by "
               "`experiments/grasp_study.py` on simulator seeds 1–3, never on this table's seed "
               f"{gconf.seed}. The paper's rows keep the paper's settings.", ""]
    md += [grasp_md.replace("\n## ", "\n### ").replace("# Grasp success", "Grasp success")] if grasp_md else [f"Not run: {grasp_note or 'skipped'}.", ""]
    report = out / "REPORT.md"
    report.write_text("\n".join(md) + "\n")
    print(f"koopjax reproduce: wrote {report} ({total:.0f} s); results under {out}")
    return 0
