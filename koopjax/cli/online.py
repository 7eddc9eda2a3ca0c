"""``koopjax online``: the online ACD-EDMD demo on a trajectory (paper Alg. 1, modelling part).

Fits the paper's 29-term dictionary at every step on the last N_T pairs of a trajectory — a
logged dataset trial when ``--data`` is given (a dataset, or a folder of them as ``koopjax
run`` writes, read as ``koopjax evaluate`` reads them: trials ``<run>/<trial>``), otherwise a
synthetic gripper-like trajectory — and writes the one-step error per N_T (mean and median
squared error, the worst step, beside persistence ``x_{t+1} = x_t`` on the same steps) as
JSON and CSV, and a prediction plot, under ``--out``. The plain refit at small ``N_T``
extrapolates far on the few steps where the motion changes, so its mean is far above its
median; the README's *Which online method to pick* says what to use instead.
"""

from __future__ import annotations

import argparse
import json
import pathlib


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="runs/online_demo", help="output directory")
    parser.add_argument("--n-t", default="3,5,10", help="comma-separated window lengths N_T")
    parser.add_argument("--data", default=None, help="a logged gripper dataset directory, or a folder of them (koopjax "
                        "run's out_dir): 9 tip columns and 2 inputs (default: synthetic data)")
    parser.add_argument("--trial", default=None, help="trial name in --data, <run>/<trial> in a folder of runs "
                        "(default: the first)")
    parser.add_argument("--steps", type=int, default=60, help="synthetic trajectory length")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-plot", action="store_true", help="skip the PNG figure")


def run(args) -> int:
    """Not jittable: reads arguments, writes files."""
    import numpy as np

    import koopjax as kj

    n_ts = [int(v) for v in str(args.n_t).split(",") if v]
    from koopjax.plants.synthetic import synthetic_gripper_trajectory

    from koopjax.errors import DataError

    if args.data:
        from koopjax.cli.evaluate import check_dataset_arguments
        from koopjax.data.dataset import read_datasets

        check_dataset_arguments(("--data", args.data))
        dataset = read_datasets(args.data, where="koopjax online --data")
        trials = {tr.name: tr for tr in dataset.trials}
        if args.trial is not None and args.trial not in trials:
            raise DataError(f"--trial {args.trial!r} is not in {args.data} (trials: {', '.join(trials)})")
        trial = trials[args.trial] if args.trial else dataset.trials[0]
        if len(dataset.state_names) != 9 or len(dataset.input_names) != 2:
            raise DataError(f"{args.data}: the gripper demo needs 9 tip columns and 2 inputs; the dataset has "
                            f"{len(dataset.state_names)} states and {len(dataset.input_names)} inputs")
        X, U = trial.pairs()
        print(f"trial {trial.name!r} of {args.data}: {len(U)} steps")
    else:
        X, U = synthetic_gripper_trajectory(np.random.default_rng(args.seed), args.steps, noise_mm=0.05, hold=4)
    d = kj.gripper_dictionary().with_bounds((-120, 120), (0.2, 0.35))
    P = np.asarray(kj.online_predictions(d, X.astype(np.float32), U.astype(np.float32), n_ts))
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for k, n_t in enumerate(n_ts):
        se = np.sum((P[k] - X)[n_t + 1:] ** 2, axis=-1) / X.shape[-1]          # per step, mm²
        se_persistence = np.sum((X[n_t:-1] - X[n_t + 1:]) ** 2, axis=-1) / X.shape[-1]
        ok = np.isfinite(se)
        worst = int(np.argmax(np.where(ok, se, -np.inf)))
        rows.append({"N_T": n_t, "mse_mm2": float(np.mean(se[ok])), "median_se_mm2": float(np.median(se[ok])),
                     "worst_step": worst + n_t + 1, "worst_se_mm2": float(se[worst]),
                     "persistence_mse_mm2": float(np.mean(se_persistence[ok])),
                     "persistence_median_se_mm2": float(np.median(se_persistence[ok])),
                     "predictions": int(ok.sum())})
    (out / "online_mse.json").write_text(json.dumps(rows, indent=2))
    keys = list(rows[0])
    with open(out / "online_mse.csv", "w") as f:
        f.write(",".join(keys) + "\n")
        for r in rows:
            f.write(",".join(f"{r[key]:.6g}" for key in keys) + "\n")
    for r in rows:
        print(f"N_T={r['N_T']:>2}: one-step MSE {r['mse_mm2']:.4g} mm², median {r['median_se_mm2']:.3g} "
              f"(worst: step {r['worst_step']}, {r['worst_se_mm2']:.4g}); persistence {r['persistence_mse_mm2']:.4g}, "
              f"median {r['persistence_median_se_mm2']:.3g} mm², on the same {r['predictions']} steps")
    print("The paper's plain refit (no prior, no ridge) extrapolates far where the motion changes, which the mean "
          "shows and the median hides; README, 'Which online method to pick', says what to use instead.")
    if not args.no_plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(3, 1, figsize=(7, 6), sharex=True)
        t = np.arange(len(X)) * 0.5
        for i, ax in enumerate(axes):
            ax.plot(t, X[:, 3 * i + 2], "k-", label="measured")
            for k, n_t in enumerate(n_ts):
                ax.plot(t, P[k, :, 3 * i + 2], ".", ms=3, label=f"online N_T={n_t}")
            ax.set_ylabel(f"z{i + 1} [mm]")
        axes[0].legend(fontsize=7, ncol=2)
        axes[-1].set_xlabel("time [s]")
        fig.tight_layout()
        fig.savefig(out / "online_predictions.png", dpi=120)
        plt.close(fig)
    print(f"wrote {out.resolve()}")
    return 0
