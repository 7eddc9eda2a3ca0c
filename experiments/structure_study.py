"""Does the rig's input structure help online prediction? Chosen on training seeds, reported on an unseen one.

For every seed: the offline model is fitted on the simulator's unloaded sets of the plate
(as the grasp experiment fits it, ``koopjax/configs/grasp.py``), with and without the input
structure (board 1 moves fingers 1 and 3, board 2 finger 2); the online trials of that seed
(``configs/online_trials.py``: 8 grasps of object 1) are then predicted one step ahead by

* the plain Alg. 1 refit, unstructured and structured;
* the refit anchored to the offline model (ridge ``λ``, per mean-squared residual, as
  ``adaptive_acd_edmd``), unstructured and structured, for each ``λ`` of ``--ridges``;

at ``N_T = 3, 5, 10``. Scores are MSE over persistence's on identical samples (every method
finite). ``λ`` is chosen per variant and ``N_T`` on the mean over ``--train`` seeds; only the
chosen rows are then scored on ``--report`` (default seed 0).

Run::

    python experiments/structure_study.py --train 1,2,3 --report 0

Not jittable: runs the simulator and prints a table.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

N_T = (3, 5, 10)


def seed_data(seed: int, plate: str = "symmetric", overrides=()):
    """``(grasp config, offline pairs, list of (X, U) online trials)`` of one seed."""
    from koopjax.config import apply_overrides, load_config
    from koopjax.evaluation.grasping import offline_pairs
    from koopjax.plants.batch import run_trials
    from koopjax.plants.protocols import build_specs, sim_params_from_config

    c = load_config("grasp")
    apply_overrides(c, [f"--config.{kv}" for kv in overrides], source="structure_study --set")
    c.seed = seed
    pairs = offline_pairs(c, plate, threads=int(c.threads))
    oc = load_config("online_trials")
    oc.seed, oc.plate = seed, plate
    params = sim_params_from_config(oc)
    results = run_trials(build_specs(oc, params), threads=int(oc.threads), params=params)
    return c, pairs, [res.trial.pairs() for res in results]


def predictions(config, pairs, trials, ridges):
    """``{(variant, λ): (B, K, T+1, 9) predictions}`` and the ``(B, T+1, 9)`` truth."""
    import koopjax as kj
    from koopjax.control import offline
    from koopjax.control.factory import gripper_model_dictionary
    from koopjax.dictionaries.structure import finger_structure

    d = gripper_model_dictionary(config)
    rig = finger_structure(((1, 3), (2,)))
    X = np.stack([x for x, _ in trials])
    U = np.stack([u for _, u in trials])
    out = {}
    for structured in (False, True):
        st = rig if structured else None
        tag = "structured" if structured else "unstructured"
        plain = kj.edmd_estimator(d, rcond=config.edmd.rcond, ridge=float(config.edmd.ridge), structure=st)
        out[(f"plain refit, {tag}", 0.0)] = np.asarray(kj.online_predictions(plain, X, U, list(N_T), method="vmap"))
        prior = offline.fit_offline_model(config, pairs, d, structure=st).model
        for lam in ridges:
            est = kj.edmd_estimator(d, rcond=config.edmd.rcond, ridge=float(lam), prior=prior, structure=st)
            out[(f"prior-anchored, {tag}", lam)] = np.asarray(kj.online_predictions(est, X, U, list(N_T),
                                                                                   method="vmap"))
    return out, X


def scores(preds, X):
    """``{key: (len(N_T),) MSE / persistence}`` on the samples where every method is finite, and persistence's MSE."""
    truth = X[:, 1:]
    persist = X[:, :-1]
    ok = np.isfinite(truth).all(-1) & np.isfinite(persist).all(-1)
    for P in preds.values():
        ok &= np.isfinite(P[:, :, 1:]).all(-1).all(1)  # P (B, K, T+1, n): finite for every N_T
    base = np.array([np.mean((persist - truth)[ok] ** 2)] * len(N_T))
    out = {k: np.array([np.mean((P[:, i, 1:] - truth)[ok] ** 2) for i in range(len(N_T))]) / base
           for k, P in preds.items()}
    return out, base


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--train", default="1,2,3")
    ap.add_argument("--report", default="0")
    ap.add_argument("--ridges", default="0.001,0.01,0.1,1,10")
    ap.add_argument("--set", action="append", default=[], help="KEY=V override of the grasp config; repeatable")
    args = ap.parse_args(argv)
    train = [int(s) for s in args.train.split(",")]
    report = [int(s) for s in args.report.split(",")]
    if set(train) & set(report):
        raise SystemExit("structure_study: a seed cannot be both a training and a report seed")
    ridges = [float(r) for r in args.ridges.split(",")]
    t0 = time.perf_counter()
    per_seed = []
    for seed in train:
        c, pairs, trials = seed_data(seed, overrides=args.set)
        preds, X = predictions(c, pairs, trials, ridges)
        per_seed.append(scores(preds, X)[0])
    mean = {k: np.mean([s[k] for s in per_seed], axis=0) for k in per_seed[0]}
    variants = sorted({v for v, _ in mean})
    chosen = {}  # (variant, N_T index) -> λ
    for v in variants:
        for i in range(len(N_T)):
            lam = min((k[1] for k in mean if k[0] == v), key=lambda lam: mean[(v, lam)][i])
            chosen[(v, i)] = lam
    print(f"training seeds {train}: MSE / persistence, mean over seeds (λ chosen here)")
    for v in variants:
        print(f"  {v:32s} " + "  ".join(f"N_T={n}: {mean[(v, chosen[(v, i)])][i]:.3f} (λ={chosen[(v, i)]:g})"
                                         for i, n in enumerate(N_T)))
    for seed in report:
        c, pairs, trials = seed_data(seed, overrides=args.set)
        preds, X = predictions(c, pairs, trials, ridges)
        s, base = scores(preds, X)
        print(f"report seed {seed} (persistence MSE {base[0]:.3f} mm²): MSE / persistence with the λ chosen above")
        for v in variants:
            print(f"  {v:32s} " + "  ".join(f"N_T={n}: {s[(v, chosen[(v, i)])][i]:.3f}" for i, n in enumerate(N_T)))
    print(f"{time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
