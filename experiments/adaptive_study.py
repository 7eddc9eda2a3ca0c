"""Chooses the adaptive estimators' settings on training seeds and reports them on unseen ones.

Every adaptive design (``acd_edmd_prior``/``gated``/``kalman`` over a grid of ``λ, β, τ, q, ρ``
and anchors) runs online at ``N_T ∈ {3, 5, 10}`` beside persistence, the plain Alg. 1 refit and
the offline model (the prior alone: a gated design whose threshold no window reaches), each
on identical samples. The score of a (design, ``N_T``) is its MSE divided by persistence's on
the same samples, averaged over the training seeds; the best per method and overall are
chosen there. Only then (``--report``) are the chosen rows, and nothing else, scored on the
report seeds.

Run (simulated data; see the README)::

    python experiments/adaptive_study.py --prior /tmp/adaptive/unloaded/filtered \\
        --train /tmp/adaptive/online_seed1/raw /tmp/adaptive/online_seed2/raw /tmp/adaptive/online_seed3/raw \\
        --out /tmp/adaptive/study [--report /tmp/adaptive/online_seed0/raw]
    python experiments/adaptive_study.py --faster /work/shared/data/faster/faster.csv --out /tmp/adaptive/faster

Not jittable: experiment orchestration and file output.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import pathlib
import time

import numpy as np

from koopjax.evaluation.designs import Design
from koopjax.evaluation.metrics import summarize

N_T = (3, 5, 10)
OFFLINE = 1e30  # a gate no window reaches: the prior's readout, unchanged


def grid(dictionary: dict) -> list[Design]:
    """The candidate designs (plus the references) on one dictionary."""
    g = dictionary
    out = [Design("persistence"), Design("acd_edmd", **g), Design("acd_edmd_gated", threshold=OFFLINE, **g)]
    for lam, beta, anchor in itertools.product((0.03, 0.1, 0.2, 0.3, 0.5, 1.0, 3.0), (0.0, 1e-4, 1e-3), ("prior", "previous")):
        out.append(Design("acd_edmd_prior", ridge=lam, prior_weight=beta, anchor=anchor, **g))
    for tau, lam, anchor in itertools.product((0.01, 0.03, 0.1, 0.3, 1.0, 3.0), (0.0, 0.1, 0.3, 1.0), ("prior", "previous")):
        out.append(Design("acd_edmd_gated", threshold=tau, ridge=lam, anchor=anchor, **g))
    for q, rho, lam in itertools.product((1e-3, 1e-2, 3e-2, 0.1, 0.3, 1.0), (1.0, 0.95, 0.8), (1.0, 3.0, 10.0)):
        out.append(Design("acd_edmd_kalman", ridge=lam, process_noise=q, forgetting=rho, **g))
    for q, rho, lam in itertools.product((1e-2, 0.1, 0.3, 1.0, 3.0), (1.0, 0.95), (1.0, 3.0, 10.0)):
        out.append(Design("acd_edmd_kalman", ridge=lam, process_noise=q, forgetting=rho, directional=1.0, **g))
    return out


DICTIONARY_VARIANTS = [dict(dictionary="gripper", coordinate=c, order=o, cross_terms=x)
                       for c in ("x", "y", "z") for o in (1, 2) for x in (True, False)]


def dictionary_stage(chosen: list[Design]) -> list[Design]:
    """The references and every chosen design on each gripper-dictionary variant."""
    out = []
    for g in DICTIONARY_VARIANTS:
        out += [Design("persistence"), Design("acd_edmd", **g), Design("acd_edmd_gated", threshold=OFFLINE, **g)]
        out += [dataclasses.replace(d, **g) for d in chosen]
    return list(dict.fromkeys(out))


def score(designs, data, prior, n_t=N_T, state_bounds=None, **kw):
    """MSE per (design, ``N_T``) and its ratio to persistence and to the offline model."""
    from koopjax.evaluation.sweep import run_sweep

    r = run_sweep(designs, data, n_t=n_t, prior_data=prior, state_bounds=state_bounds, **kw)
    rows = summarize(r)
    K = len(n_t)
    mse = np.array([row.overall for row in rows]).reshape(len(designs), K)
    # identical samples: a design that skipped a row persistence scored (a non-finite
    # prediction: the fit blew up) is marked failed (NaN), never compared on fewer rows
    failed = (r.count != r.count[:1]).any(axis=(1, 2)) | (r.skipped > 0).any(axis=(1, 2))
    for i in np.flatnonzero(failed):
        print(f"adaptive_study: {designs[i].label}: non-finite predictions; marked failed")
    mse[failed] = np.nan
    return mse


def _label(d: Design) -> str:
    return d.label


def choose(mse_by_seed: list[np.ndarray], designs) -> dict:
    """Best (design, ``N_T``) per method by mean ratio to persistence over the training seeds."""
    ratio = np.mean([m / m[0:1] for m in mse_by_seed], axis=0)      # (D, K)
    chosen = {}
    for method in ("acd_edmd_prior", "acd_edmd_gated", "acd_edmd_kalman"):
        idx = [i for i, d in enumerate(designs) if d.method == method and d.threshold != OFFLINE]
        sub = ratio[idx]
        i, k = np.unravel_index(np.nanargmin(sub), sub.shape)
        chosen[method] = (idx[i], int(k))
    best = min(chosen.values(), key=lambda ik: ratio[ik])
    return {"per_method": chosen, "best": best, "ratio": ratio}


def faster_batch(path: str, split: float = 0.7, tune: float = 0.85, decimate: int = 1):
    """The FASTER log as (prior, tuning, report) :class:`TrialBatch` es.

    The first ``split`` of the log fits the prior; the online rest is cut at ``tune``: the
    settings are chosen on ``[split, tune)`` and reported once on ``[tune, 1)``.
    """
    from koopjax.evaluation.sweep import TrialBatch
    import csv

    with open(path) as f:
        rows = list(csv.DictReader(f))
    X = np.array([[float(r["y"]), float(r["d"])] for r in rows])[::decimate]
    U = np.array([[float(r["u"])] for r in rows])[::decimate]
    a, b = int(split * len(X)), int(tune * len(X))
    mk = lambda x, u, name: TrialBatch((name,), x[None], u[None, :-1], np.array([len(x)]), ("y", "d"), ("u",))
    return mk(X[:a], U[:a], "faster_prior"), mk(X[a:b], U[a:b], "faster_tune"), mk(X[b:], U[b:], "faster_report")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--prior", help="offline (unloaded) dataset the prior is fitted on")
    p.add_argument("--train", nargs="*", default=(), help="online datasets of the training seeds (choice)")
    p.add_argument("--report", nargs="*", default=(), help="online datasets of the report seeds (scored once)")
    p.add_argument("--faster", help="the FASTER csv (first 70 %% prior, rest online)")
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    from koopjax.data.dataset import read_dataset
    from koopjax.evaluation.sweep import stack_trials, workspace_bounds

    out = pathlib.Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    result = {}
    if a.faster:
        prior, tune, report = faster_batch(a.faster)
        kw = dict(state_bounds=workspace_bounds(prior), input_bounds=(float(np.nanmin(prior.U)), float(np.nanmax(prior.U))))
        designs = grid(dict(dictionary="polynomial", degree=2))
        mse = score(designs, tune, prior, **kw)
        sel = choose([mse], designs)
        result["faster_tune"] = {"chosen": {m: _row(designs, [mse], i, k) for m, (i, k) in sel["per_method"].items()}}
        picked = sorted({i for i, _ in sel["per_method"].values()})
        rep = [designs[i] for i in (0, 1, 2)] + [designs[i] for i in picked]
        result["faster"] = {"table": _table(rep, [score(rep, report, prior, **kw)])}
    if a.train:
        prior = stack_trials(read_dataset(a.prior))
        designs = grid(dict(dictionary="gripper"))
        mses = [score(designs, stack_trials(read_dataset(d)), prior) for d in a.train]
        sel = choose(mses, designs)
        result["train"] = {"datasets": list(a.train), "chosen": {m: _row(designs, mses, i, k)
                                                                  for m, (i, k) in sel["per_method"].items()},
                           "best": _row(designs, mses, *sel["best"]), "table": _table(designs, mses)}
        # stage 2: the chosen settings on other dictionaries (tip coordinate, order, cross terms)
        picked = [designs[i] for i in sorted({i for i, _ in sel["per_method"].values()})]
        variants = dictionary_stage(picked)
        vm = [score(variants, stack_trials(read_dataset(d)), prior) for d in a.train]
        vratio = np.nanmean([m / m[0:1] for m in vm], axis=0)   # persistence is the same row 0 for all
        cand = [i for i, d in enumerate(variants) if d.method.startswith("acd_edmd_") and d.threshold != OFFLINE]
        best_v = min(cand, key=lambda i: np.nanmin(vratio[i]))
        result["train"]["dictionaries"] = [{"design": variants[i].label, "ratio_persistence": vratio[i].tolist()}
                                           for i in range(len(variants))]
        result["train"]["best_dictionary"] = {"design": variants[best_v].label,
                                              "ratio_persistence": vratio[best_v].tolist()}
        print(f"== train, dictionary stage: best {variants[best_v].label} "
              f"ratio to persistence per N_T {np.round(vratio[best_v], 3).tolist()}")
        if a.report:
            rep = [designs[i] for i in (0, 1, 2)] + picked
            if variants[best_v] not in rep:
                rep.append(variants[best_v])
            rmses = [score(rep, stack_trials(read_dataset(d)), prior) for d in a.report]
            result["report"] = {"datasets": list(a.report), "table": _table(rep, rmses)}
    result["seconds"] = time.perf_counter() - t0
    (out / "adaptive_study.json").write_text(json.dumps(result, indent=1, default=float))
    _print(result)
    print(f"adaptive_study: {out / 'adaptive_study.json'} ({result['seconds']:.0f} s)")


def _row(designs, mses, i, k):
    m = np.mean(mses, axis=0)
    ratio_p = np.mean([x[i, k] / x[0, k] for x in mses])
    ratio_o = np.mean([x[i, k] / x[2, k] for x in mses])
    return {"design": designs[i].label, "fields": dataclasses.asdict(designs[i]), "n_t": N_T[k],
            "mse": float(m[i, k]), "ratio_persistence": float(ratio_p), "ratio_offline": float(ratio_o)}


def _table(designs, mses):
    m = np.mean(mses, axis=0)
    return {"n_t": list(N_T), "rows": [{"design": d.label, "mse": m[i].tolist(),
                                        "ratio_persistence": np.mean([x[i] / x[0] for x in mses], 0).tolist(),
                                        "ratio_offline": np.mean([x[i] / x[2] for x in mses], 0).tolist(),
                                        "per_seed_mse": [x[i].tolist() for x in mses]}
                                       for i, d in enumerate(designs)]}


def _print(result):
    for key in ("train", "faster_tune"):
        if key in result and "chosen" in result[key]:
            print(f"== {key}: chosen (mean ratio to persistence over seeds)")
            for m, r in result[key]["chosen"].items():
                print(f"  {m:16s} N_T={r['n_t']:2d} mse={r['mse']:.4g} /pers={r['ratio_persistence']:.3f} "
                      f"/offline={r['ratio_offline']:.3f}  {r['design']}")
    for key in ("report", "faster"):
        if key in result:
            t = result[key]["table"]
            rows = t["rows"]
            print(f"== {key}: MSE per N_T {t['n_t']} (ratio to persistence, to offline)")
            for r in rows:
                cells = "  ".join(f"{m:.4g} ({p:.2f}, {o:.2f})" for m, p, o in
                                  zip(r["mse"], r["ratio_persistence"], r["ratio_offline"]))
                print(f"  {r['design'][:70]:70s} {cells}")


if __name__ == "__main__":
    main()
