"""Float32 against float64 for the kernel route's two pseudo-inverse solvers, same ``rcond``.

For N_T = 3, 5, 10 and the paper's 29-term gripper dictionary, on synthetic gripper
trajectories (every other one with a 30-step stall, i.e. exactly repeated samples), each
solver's float32 predictions are compared with its own float64 predictions at the float32
default ``rcond = 10 N eps32``, and both with the float64 Jacobi answer:

* ``jacobi``: the eigenvalue rule of ``numpy.linalg.pinv`` (the default exact route);
* ``rank_revealing``: the opt-in rank-revealing Cholesky (pivots ``<= rcond max S_ii`` skipped).

What it shows: how far a float32 run can be from the float64 run of the same method, the
property a user relies on when switching precision. Usage::

    python experiments/pinv_stability.py [--trials 8] [--steps 200]
"""

from __future__ import annotations

import argparse

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import koopjax as kj  # noqa: E402
from koopjax.estimators.linalg import default_rcond  # noqa: E402
from koopjax.online.kernel import kernel_online_fit  # noqa: E402
from koopjax.plants.synthetic import synthetic_gripper_trajectory  # noqa: E402

SOLVERS = ("jacobi", "rank_revealing")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=8)
    ap.add_argument("--steps", type=int, default=200)
    args = ap.parse_args()
    d = kj.gripper_dictionary().with_bounds((-100, 100), (0.2, 0.35))
    rcond = default_rcond(np.float32, d.dim)
    print(f"{args.trials} synthetic trajectories x {args.steps} steps, rcond = {rcond:.2e} for both precisions; "
          "errors in mm, max over every prediction and tip coordinate")
    head = (f"{'N_T':>4} | " + " | ".join(f"{s + ' f32-f64':>22}" for s in SOLVERS) + " | "
            + " | ".join(f"{s + ' f64-jacobi64':>27}" for s in SOLVERS[1:]) + f" | {'rank differs':>12}")
    print(head)
    print("-" * len(head))
    for n_t in (3, 5, 10):
        err = {s: [] for s in SOLVERS}
        vs_jacobi, rank_diff, total = [], 0, 0
        for seed in range(args.trials):
            X, U = synthetic_gripper_trajectory(np.random.default_rng(500 + seed), args.steps, noise_mm=0.05, hold=2)
            if seed % 2:
                X[50:80], U[50:80] = X[50], U[50]
            out = {}
            for s in SOLVERS:
                for dt in (jnp.float64, jnp.float32):
                    out[s, dt] = kernel_online_fit(d, jnp.asarray(X, dt), jnp.asarray(U, dt), n_t, capacity=n_t,
                                                   rcond=rcond, solver=s)
                err[s].append(np.nanmax(np.abs(np.asarray(out[s, jnp.float32].predictions, np.float64)
                                               - np.asarray(out[s, jnp.float64].predictions))))
            vs_jacobi.append(np.nanmax(np.abs(np.asarray(out["rank_revealing", jnp.float64].predictions)
                                              - np.asarray(out["jacobi", jnp.float64].predictions))))
            ok = np.isfinite(np.asarray(out["jacobi", jnp.float64].predictions)[:, 0])
            rank_diff += int(np.sum(np.asarray(out["rank_revealing", jnp.float64].rank)[ok]
                                    != np.asarray(out["jacobi", jnp.float64].rank)[ok]))
            total += int(ok.sum())
        print(f"{n_t:>4} | " + " | ".join(f"{max(err[s]):>22.3g}" for s in SOLVERS) + " | "
              + f"{max(vs_jacobi):>27.3g} | {rank_diff / total:>11.1%}", flush=True)
    print("\nf32-f64: a solver's float32 answer against its own float64 answer (same rcond). "
          "f64-jacobi64: the rank-revealing rule against the eigenvalue rule, both float64. "
          "rank differs: share of windows whose kept rank differs between the two rules (float64).")


if __name__ == "__main__":
    main()
