"""Least-squares routes and tolerances on real data: rank kept, float32 vs float64, MSE.

Measures, for an offline EDMD fit on the FASTER rig log (``../shared/data/faster``, states
``y, d``, input ``u``; first 70 % of the rows to fit, the rest to score) with a degree-4
polynomial dictionary (``N = 30``) normalised from the training data:

* the rank kept and the one-step MSE relative to persistence, in float32 and float64, for
  each route (``primal`` eigh of the Gram, ``svd`` of ``Ψ``, and ``auto``) under the default
  tolerance, and under the former default ``10 · max(M, N) · eps`` (``--legacy-rcond``);
* the N_T = 5 online MSE at window capacity 5 / 50 / 200 on a slice of the same log.

Run it with the package of interest first on the path, e.g. ``PYTHONPATH=. python
experiments/bench_lstsq_routes.py`` (and with another checkout's path to compare versions;
only the API common to both is used unless ``--routes`` names ``svd``). Prints JSON lines.

Not jittable: I/O and host orchestration.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import koopjax as kj  # noqa: E402

FASTER = os.environ.get("KOOPJAX_FASTER", os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data",
                                                      "faster", "faster.csv"))


def load_faster(path=FASTER):
    a = np.genfromtxt(path, delimiter=",", names=True)
    X = np.stack([a["y"], a["d"]], axis=1)
    U = a["u"][:-1, None]
    return X, U


def offline(X, U, dtype, solver, rcond, degree=4, train=0.7):
    T = U.shape[0]
    cut = int(train * T)
    d = kj.polynomial_dictionary(2, degree, input_dim=1).with_statistics(X[:cut], U[:cut])
    Xc, Uc, Xn = (jnp.asarray(a, dtype) for a in (X[:cut - 1], U[:cut - 1], X[1:cut]))
    t0 = time.perf_counter()
    model = kj.fit_edmd(d, Xc, Uc, Xn, rcond=rcond, solver=solver)
    jax.block_until_ready(model.readout)
    seconds = time.perf_counter() - t0
    Xe, Ue, Xe_next = (jnp.asarray(a, dtype) for a in (X[cut:-1], U[cut:], X[cut + 1:]))
    P = np.asarray(jax.vmap(lambda x, u: kj.predict(model, x, u))(Xe, Ue), np.float64)
    Xe_next = np.asarray(Xe_next, np.float64)
    mse = float(np.mean((P - Xe_next) ** 2))
    persistence = float(np.mean((np.asarray(Xe, np.float64) - Xe_next) ** 2))
    return {"pairs": cut - 1, "features": d.dim, "rank": int(model.rank), "mse": mse,
            "mse_over_persistence": mse / persistence, "seconds": round(seconds, 3)}, P


def online(X, U, capacity, dtype, rows=2000, n_t=5, degree=2):
    X, U = X[:rows + 1], U[:rows]
    d = kj.polynomial_dictionary(2, degree, input_dim=1).with_statistics(X[:-1], U)
    P = np.asarray(kj.online_predictions(d, jnp.asarray(X, dtype), jnp.asarray(U, dtype), n_t,
                                         capacity=capacity), np.float64)
    ok = np.isfinite(P).all(axis=1)
    return float(np.mean((P[ok] - X[ok]) ** 2))


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--label", default="this checkout")
    ap.add_argument("--data", default=FASTER, help="faster.csv (default: $KOOPJAX_FASTER or ../shared/data/faster)")
    ap.add_argument("--routes", default="primal,auto")
    ap.add_argument("--degrees", default="2,4")
    ap.add_argument("--legacy-rcond", action="store_true",
                    help="also run with rcond = 10·max(M, N)·eps (the former default)")
    args = ap.parse_args()
    X, U = load_faster(args.data)
    M = int(0.7 * U.shape[0]) - 1
    for degree in (int(v) for v in args.degrees.split(",")):
        N = kj.polynomial_dictionary(2, degree, input_dim=1).dim
        f32_rcond = 10 * N * float(jnp.finfo(jnp.float32).eps)
        rconds = [("default", None)]
        if args.legacy_rcond:
            rconds.append(("legacy", "legacy"))
        for solver in args.routes.split(","):
            # float64 with float32's tolerance: the same truncated problem without float32 rounding
            _, P_ref = offline(X, U, jnp.float64, solver if solver != "svd" else "primal", f32_rcond, degree)
            for name, dtype in (("float64", jnp.float64), ("float32", jnp.float32)):
                for rname, rcond in rconds:
                    if rcond == "legacy":
                        rcond = 10 * max(M, N) * float(jnp.finfo(dtype).eps)
                    r, P = offline(X, U, dtype, solver, rcond, degree)
                    if name == "float32" and rname == "default":
                        r["pred_rel_diff_vs_float64_same_rcond"] = float(np.linalg.norm(P - P_ref) / np.linalg.norm(P_ref))
                    print(json.dumps({"label": args.label, "case": f"faster offline, degree {degree}",
                                      "solver": solver, "dtype": name, "rcond": rname, **r}), flush=True)
    for capacity in (5, 50, 200):
        for name, dtype in (("float32", jnp.float32), ("float64", jnp.float64)):
            print(json.dumps({"label": args.label, "case": "faster online N_T=5 (2000 rows, degree 2)",
                              "capacity": capacity, "dtype": name, "mse": online(X, U, capacity, dtype)}), flush=True)


if __name__ == "__main__":
    main()
