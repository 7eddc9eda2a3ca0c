"""Grasps of one object at its off-centre placements, by controllers and by fixed duty schedules.

Selects, over training seeds (never the held-out 0, 4, 5 and 6), every trial of ``--plate``
and ``--object`` whose placement (:func:`koopjax.plants.sim.object_placement`, the draw the
simulator itself makes) lies more than ``--beyond-mm`` off centre along ``--axis``, then
grasps each one

* with each of ``--methods``, exactly as ``koopjax grasp`` would on that seed (its trial
  seed, its reference, that seed's offline fit for the offline-prior methods), with the
  overrides of ``--set``;
* with each fixed schedule of ``--schedules``: a JSON list of schedules, each a list of
  ``[board 1 duty, board 2 duty, samples]`` segments played from the first sample
  (``[[[0.35, 0.35, 20]]]`` is both boards at the top of the PWM box throughout),

and counts the grasps held through the lift and the hold. This is what the README's
*What still fails* numbers for the asymmetric plate's larger box come from.

Usage::

    python experiments/placement_probe.py --plate asymmetric --object 3 --seeds 1-119 \\
        --methods adaptive_acd_edmd,offline_acd_edmd --schedules '[[[0.35, 0.35, 20]]]'

Not a test: runs the simulator (minutes). Not jittable: physics and files.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
import types

import numpy as np

from koopjax.config import apply_overrides, load_config
from koopjax.control.factory import PRIOR_METHODS, gripper_model_dictionary
from koopjax.errors import RankWarning
from koopjax.evaluation import grasping
from koopjax.plants.sim import GripperSim, object_placement

HELD_OUT_SEEDS = (0, 4, 5, 6)   # the README's evaluation seeds: never used for a choice


def parse_seeds(text: str) -> list[int]:
    """``"1-3,7"`` -> ``[1, 2, 3, 7]``."""
    seeds = []
    for part in text.split(","):
        lo, _, hi = part.strip().partition("-")
        seeds += list(range(int(lo), int(hi or lo) + 1))
    return seeds


def off_centre_trials(config, plate: str, object_id: int, seeds, beyond_mm: float, axis: int) -> list:
    """``[(seed, repeat, offset_mm)]`` of every trial placed more than ``beyond_mm`` off centre."""
    params = grasping.sim_params(config)
    out = []
    for seed in seeds:
        for repeat in range(int(config.trials)):
            ts = grasping.trial_seed(types.SimpleNamespace(seed=seed), plate, object_id, repeat)
            offset = 1000.0 * object_placement(ts, params)[0][axis]
            if abs(offset) > beyond_mm:
                out.append((seed, repeat, float(offset)))
    return out


def run_method(base, method: str, trials, plate: str, object_id: int) -> list[bool]:
    """Held (True) per trial of ``method``, each on its own seed's reference and offline fit."""
    sim = GripperSim(grasping.sim_params(base))
    runner, held = None, []
    try:
        for seed in sorted({t[0] for t in trials}):
            cfg = base.copy_and_resolve_references()
            cfg.seed = seed
            fits = (grasping.offline_fits(cfg, [method], gripper_model_dictionary(cfg)).get(method)
                    if method in PRIOR_METHODS else None)
            if runner is None:     # compiled once; later seeds swap the offline models (arrays)
                runner = grasping.build_method(cfg, method, int(cfg.steps) + 1, fits)
            elif fits is not None:
                runner = runner._replace(plate_params=grasping.offline_plate_params(cfg, method, fits))
            reference = grasping.build_references(sim, cfg, [method])[method][plate]
            for s, repeat, _ in trials:
                if s == seed:
                    log = grasping.run_grasp_trial(sim, runner, cfg, plate, object_id, repeat, reference)
                    held.append(bool(log.outcome.success))
    finally:
        sim.close()
    return held


def run_schedule(base, segments, trials, plate: str, object_id: int) -> list[bool]:
    """Held per trial of a fixed duty schedule ``[[b1, b2, samples], ...]``, then the lift test."""
    sim = GripperSim(grasping.sim_params(base))
    held = []
    try:
        for seed, repeat, _ in trials:
            sim.reset(object_id=object_id, plate=plate,
                      seed=grasping.trial_seed(types.SimpleNamespace(seed=seed), plate, object_id, repeat))
            u = None
            for b1, b2, samples in segments:
                u = np.asarray([b1, b2], float)
                for _ in range(int(samples)):
                    sim.step(u)
            held.append(bool(sim.lift_test(u, hold_s=float(base.hold_s)).success))
    finally:
        sim.close()
    return held


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="grasp")
    ap.add_argument("--plate", default="asymmetric")
    ap.add_argument("--object", type=int, default=3)
    ap.add_argument("--seeds", default="1-119", help="training seeds, e.g. 1-3,7-18 (held-out seeds are skipped)")
    ap.add_argument("--beyond-mm", type=float, default=4.0)
    ap.add_argument("--axis", choices=("x", "y"), default="x")
    ap.add_argument("--methods", default="adaptive_acd_edmd,offline_acd_edmd", help="comma-separated; '' for none")
    ap.add_argument("--schedules", default="[]", help="JSON list of [[b1, b2, samples], ...] schedules")
    ap.add_argument("--set", action="append", default=[], help="KEY=V config override for the methods")
    ap.add_argument("--out", default="", help="write the per-trial results as JSON here")
    args = ap.parse_args(argv)
    # Every seed refits the offline model and warns of the same rank: each message once.
    warnings.filterwarnings("once", category=RankWarning)
    seeds = [s for s in parse_seeds(args.seeds) if s not in HELD_OUT_SEEDS]
    base = load_config(args.config)
    apply_overrides(base, [f"--config.{kv}" for kv in args.set], source=args.config)
    trials = off_centre_trials(base, args.plate, args.object, seeds, args.beyond_mm, "xy".index(args.axis))
    print(f"{len(trials)} placements of object {args.object} on the {args.plate} plate more than "
          f"{args.beyond_mm:g} mm off centre in {args.axis} (training seeds {args.seeds}, "
          f"{int(base.trials)} trials each)", flush=True)
    results = {"trials": trials, "held": {}}
    t0 = time.perf_counter()
    for method in [m for m in args.methods.split(",") if m.strip()]:
        held = run_method(base, method, trials, args.plate, args.object)
        results["held"][method] = held
        print(f"{method:>40}: held {sum(held)} of {len(held)}", flush=True)
    for segments in json.loads(args.schedules):
        held = run_schedule(base, segments, trials, args.plate, args.object)
        results["held"][json.dumps(segments)] = held
        print(f"{json.dumps(segments):>40}: held {sum(held)} of {len(held)}", flush=True)
    print(f"{time.perf_counter() - t0:.0f} s", file=sys.stderr)
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(results, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
