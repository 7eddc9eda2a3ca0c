"""Sweep of the adaptive grasp controller's settings on training seeds (never the evaluation seed).

Every cell is a set of dotted config overrides (the cartesian product of the ``--sweep``
lists) applied to the grasp config; each cell runs ``--method`` (default
``adaptive_acd_edmd``) on every plate × object with ``--trials`` trials per seed, beside the
reference methods of ``--baselines`` (run once per seed, without the overrides). Per cell it
prints the successes per plate and object summed over the seeds, the total, and the worst
cell difference against each baseline, and writes everything to ``--out`` as JSON. Every cell
runs the same trials (seeds, placements, noise), so each is also compared, trial by trial, with
each baseline and with the sweep's first cell: ``+a/-b p=`` counts the trials only this cell held
(``a``) and only the other held (``b``), with the exact McNemar p-value
(:mod:`koopjax.evaluation.stats`): a difference of a few trials with p well above 0.05 is the
draw, not the setting.

A sweep over ``adaptive.reference.schedule_duties`` changes every plate but those with an
entry in ``adaptive.reference.plates`` (the asymmetric plate's, in ``configs/grasp.py``); add
``--set 'adaptive.reference.plates={}'`` to sweep both plates alike, or set the entry itself
(``--set 'adaptive.reference.plates.asymmetric.schedule_duties=((0.22,0.22),(0.22,0.22),(0.27,0.29))'``,
with ``--set 'plates=("asymmetric",)'`` to run that plate alone). Tuple values go through
``--set``, one run each: ``--sweep`` splits its values on commas.

The evaluation seed of the README's table is ``seed = 0``; this script refuses it, so a
choice made here cannot have seen the evaluation trials.

Usage::

    python experiments/grasp_study.py --seeds 1,2,3 --trials 3 \\
        --sweep adaptive.ridge=0.3,1,3 --sweep adaptive.mpc.trust_radius=0,0.1

Not a test: runs the simulator (minutes). Not jittable: physics, threads and files.
"""

from __future__ import annotations

import argparse
import itertools
import json
import pathlib
import sys
import time
import warnings


from koopjax.config import apply_overrides, load_config
from koopjax.control.factory import PRIOR_METHODS, gripper_model_dictionary
from koopjax.errors import RankWarning
from koopjax.evaluation import grasping, stats
from koopjax.plants.sim import GripperSim

EVALUATION_SEED = 0


def parse_sweep(items):
    """``["a.b=1,2", "c=x"]`` -> list of override lists, the cartesian product of the values."""
    axes = []
    for item in items:
        key, _, values = item.partition("=")
        if not key or not values:
            raise SystemExit(f"grasp_study: --sweep needs KEY=V1,V2,...; got {item!r}")
        axes.append([f"--config.{key.strip()}={v.strip()}" for v in values.split(",")])
    return [list(combo) for combo in itertools.product(*axes)] if axes else [[]]


def seed_references(config, method):
    """``{plate: desired trajectory}`` of ``method`` for ``config.seed`` (its own reference block)."""
    sim = GripperSim(grasping.sim_params(config))
    try:
        return grasping.build_references(sim, config, [method])[method]
    finally:
        sim.close()


def successes(logs, method, plates, objects):
    """``{plate: [successes per object]}`` of ``method``'s logs."""
    return {p: [int(sum(lg.outcome.success for lg in logs if lg.method == method
                        and lg.trial.metadata["plate"] == p and lg.trial.metadata["object"] == o))
                for o in objects] for p in plates}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="grasp")
    ap.add_argument("--seeds", default="1,2,3", help="training seeds (0, the evaluation seed, is refused)")
    ap.add_argument("--trials", type=int, default=3, help="trials per plate, object and seed")
    ap.add_argument("--method", default="adaptive_acd_edmd")
    ap.add_argument("--baselines", default="offline_acd_edmd", help="comma-separated; '' for none")
    ap.add_argument("--sweep", action="append", default=[], help="KEY=V1,V2 (dotted config key); repeatable")
    ap.add_argument("--set", action="append", default=[], help="KEY=V fixed override for every method")
    ap.add_argument("--out", default="runs/grasp_study.json")
    args = ap.parse_args(argv)
    # Every seed refits the offline model and warns of the same rank: each message once.
    warnings.filterwarnings("once", category=RankWarning)
    seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    if EVALUATION_SEED in seeds:
        raise SystemExit("grasp_study: seed 0 is the evaluation seed; choose settings on other seeds")
    base = load_config(args.config)
    apply_overrides(base, [f"--config.{kv}" for kv in args.set], source=args.config)
    base.trials, base.plots = int(args.trials), False
    baselines = [b for b in args.baselines.split(",") if b.strip()]
    cells = parse_sweep(args.sweep)
    plates, objects = list(base.plates), [int(o) for o in base.objects]
    t0 = time.perf_counter()

    setups = {}
    for seed in seeds:
        cfg = base.copy_and_resolve_references()
        cfg.seed = seed
        setups[seed] = cfg
    reference_cache = {}  # (seed, reference block) -> {plate: desired trajectory}

    def references_of(cfg, method):
        key = (int(cfg.seed), grasping.reference_key(cfg, method))
        if key not in reference_cache:
            reference_cache[key] = seed_references(cfg, method)
        return {method: reference_cache[key]}
    ref_len = int(base.steps) + 1
    pairs_cache = {}  # simulated offline sets, per seed, plate and offline block

    def fits_of(cfg, method):
        return grasping.offline_fits(cfg, [method], gripper_model_dictionary(cfg), threads=int(cfg.threads),
                                     pairs_cache=pairs_cache).get(method)

    def run(method, overrides):
        cfg0 = setups[seeds[0]].copy_and_resolve_references()
        apply_overrides(cfg0, overrides, source="sweep")
        # Compiled once; later seeds swap the offline models (arrays) only.
        runner = grasping.build_method(cfg0, method, ref_len, fits_of(cfg0, method))
        total = {p: [0] * len(objects) for p in plates}
        outcomes = {}   # trial (plate, object, trial seed, repeat) -> held: the same trials in every cell
        for seed in seeds:
            cfg = setups[seed].copy_and_resolve_references()
            apply_overrides(cfg, overrides, source="sweep")
            references = references_of(cfg, method)
            if method in PRIOR_METHODS:
                runner = runner._replace(plate_params=grasping.offline_plate_params(cfg, method, fits_of(cfg, method)))
            logs = grasping.run_grasp_trials(cfg, {method: runner}, references)
            for p, row in successes(logs, method, plates, objects).items():
                total[p] = [a + b for a, b in zip(total[p], row)]
            outcomes.update(grasping.trial_outcomes(logs, method))
        return total, outcomes


    results = {"seeds": seeds, "trials_per_seed": int(args.trials), "objects": objects, "plates": plates,
               "baselines": {}, "cells": []}
    baseline_outcomes, first = {}, None
    for b in baselines:
        results["baselines"][b], baseline_outcomes[b] = run(b, [])
        print(f"{b:>40}: {_row(results['baselines'][b], plates)}", flush=True)
    for overrides in cells:
        table, outcomes = run(args.method, overrides)
        diffs = {b: min(x - y for p in plates for x, y in zip(table[p], results["baselines"][b][p]))
                 for b in baselines}
        # Paired on the same trials: against each baseline and against the sweep's first cell.
        others = dict(baseline_outcomes, **({"first cell": first} if first is not None else {}))
        against = {k: t for k, o in others.items()
                   if (t := stats.paired_by_trial(outcomes, o, where="grasp_study")) is not None}
        first = outcomes if first is None else first
        cell = {"overrides": overrides, "successes": table, "total": _total(table), "worst_cell_vs": diffs,
                "paired": {k: t._asdict() for k, t in against.items()}}
        results["cells"].append(cell)
        label = " ".join(o.replace("--config.", "") for o in overrides) or "(config defaults)"
        tests = "; ".join(f"vs {k} +{t.a_only}/-{t.b_only} p={t.p_value:.2g}" for k, t in against.items())
        print(f"{label:>40}: {_row(table, plates)}  worst vs {diffs}" + (f"  [{tests}]" if tests else ""), flush=True)
    n = len(seeds) * int(args.trials)
    results["seconds"] = time.perf_counter() - t0
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=1))
    print(f"{n} trials per cell (seeds {seeds}); {results['seconds']:.0f} s; wrote {out}", file=sys.stderr)
    return 0


def _total(table):
    return int(sum(sum(r) for r in table.values()))


def _row(table, plates):
    return " | ".join(f"{p[:4]} " + " ".join(f"{v:2d}" for v in table[p]) for p in plates) + f" | total {_total(table)}"


if __name__ == "__main__":
    raise SystemExit(main())
