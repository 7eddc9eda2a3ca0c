"""``koopjax online``: the online ACD-EDMD demo on a trajectory (paper Alg. 1, modelling part).

Fits the paper's 29-term dictionary at every step on the last N_T pairs of a trajectory — a
logged dataset trial when ``--data`` is given, otherwise a synthetic gripper-like trajectory
— and writes the one-step MSE per N_T as JSON and CSV, and a prediction plot, under ``--out``.
"""

from __future__ import annotations

import argparse
import json
import pathlib


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="runs/online", help="output directory")
    parser.add_argument("--n-t", default="3,5,10", help="comma-separated window lengths N_T")
    parser.add_argument("--steps", type=int, default=60, help="synthetic trajectory length")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-plot", action="store_true", help="skip the PNG figure")


def synthetic_trajectory(seed: int, steps: int):
    """A smooth gripper-like trajectory (tips in mm, duties 0.20–0.35); NumPy, float64."""
    import numpy as np

    rng = np.random.default_rng(seed)
    U = np.repeat(rng.uniform(0.2, 0.35, (steps // 4 + 1, 2)), 4, axis=0)[:steps]
    X = np.zeros((steps + 1, 9))
    bend = np.array([0.2, 0.3, 0.25])
    for t in range(steps + 1):
        X[t] = np.concatenate([[40 * np.cos(1.5 * b), 40 * np.sin(1.5 * b), -80 + 30 * b] for b in bend])
        if t < steps:
            target = np.array([U[t, 0], U[t, 1], U[t, 0]]) * 2.5
            bend = bend + 0.4 * (target - bend) + 0.05 * bend * (target - bend)
    return X + 0.05 * rng.normal(size=X.shape), U


def run(args) -> int:
    """Not jittable: reads arguments, writes files."""
    import numpy as np

    import koopjax as kj

    n_ts = [int(v) for v in str(args.n_t).split(",") if v]
    X, U = synthetic_trajectory(args.seed, args.steps)
    d = kj.gripper_dictionary().with_bounds((-100, 100), (0.2, 0.35))
    P = np.asarray(kj.online_predictions(d, X.astype(np.float32), U.astype(np.float32), n_ts))
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    persistence = float(np.mean((X[1:] - X[:-1]) ** 2))
    for k, n_t in enumerate(n_ts):
        err = (P[k] - X)[n_t + 1:]
        rows.append({"N_T": n_t, "mse_mm2": float(np.mean(err ** 2)),
                     "persistence_mse_mm2": persistence, "predictions": int(len(err))})
    (out / "online_mse.json").write_text(json.dumps(rows, indent=2))
    with open(out / "online_mse.csv", "w") as f:
        f.write("N_T,mse_mm2,persistence_mse_mm2,predictions\n")
        for r in rows:
            f.write(f"{r['N_T']},{r['mse_mm2']:.6g},{r['persistence_mse_mm2']:.6g},{r['predictions']}\n")
    for r in rows:
        print(f"N_T={r['N_T']:>2}: one-step MSE {r['mse_mm2']:.4g} mm² (persistence {persistence:.4g} mm²)")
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
