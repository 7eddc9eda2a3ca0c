"""The design-sweep-shaped EDMDc online sweep finishes in a fresh process on all cores.

jaxlib 0.10.x deadlocked this sweep on a 2-core machine (issue 14 §1) when a compiled loop
body held two independent batched LAPACK factorisations (EDMDc's ``[A B]`` and ``C`` solves):
each call blocks an intra-op pool thread while waiting for chunks that only the pool's other,
equally blocked thread could run. The sweep now issues one factorisation per fit
(``tests/core/test_lapack_hlo.py`` checks the HLO); this test runs the real thing the way a
user does — a fresh interpreter, every core of the machine, no affinity pinning — under a
timeout, so a regression shows up as a failure instead of a hung CI job.
"""

import json
import os
import subprocess
import sys
import textwrap

import pytest

TIMEOUT_S = 240

SCRIPT = textwrap.dedent(r"""
    import json, os, sys
    if hasattr(os, "sched_setaffinity"):      # undo any pinning inherited from the parent
        os.sched_setaffinity(0, set(range(os.cpu_count())))
    import numpy as np
    from koopjax.config import load_config
    from koopjax.evaluation.designs import designs_from_config
    from koopjax.evaluation.sweep import TrialBatch, run_sweep

    rng = np.random.default_rng(0)
    trials, rows = 4, 48
    X = np.zeros((trials, rows, 9))
    U = rng.uniform(0.2, 0.35, (trials, rows - 1, 2))
    for b in range(trials):                   # gripper-like: tips relax toward a duty-set bend
        bend = rng.uniform(0.15, 0.3, 3)
        for t in range(rows):
            X[b, t] = np.concatenate([[40 * np.cos(1.5 * q), 40 * np.sin(1.5 * q), -80 + 30 * q] for q in bend])
            if t < rows - 1:
                bend = bend + 0.4 * (np.array([U[b, t, 0], U[b, t, 1], U[b, t, 0]]) * 2.5 - bend)
    X += 0.05 * rng.normal(size=X.shape)
    batch = TrialBatch(tuple(f"trial{i}" for i in range(trials)), X, U, np.full(trials, rows),
                       tuple(f"x{i}" for i in range(9)), ("u1", "u2"))
    config = load_config("design_sweep")
    config.methods = ("edmdc",)
    designs = designs_from_config(config)
    res = run_sweep(designs, batch, n_t=tuple(config.n_t), common_rows=True)
    print(json.dumps({"designs": len(designs), "cores": len(os.sched_getaffinity(0)),
                      "finite": bool(np.isfinite(res.sse).all()), "count": int(res.count.sum())}))
""")


@pytest.mark.slow
def test_edmdc_design_sweep_finishes_unpinned_on_all_cores(tmp_path):
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env.pop("XLA_FLAGS", None)
    script = tmp_path / "sweep_edmdc.py"
    script.write_text(SCRIPT)
    try:
        out = subprocess.run([sys.executable, str(script)], env=env, capture_output=True, text=True,
                             timeout=TIMEOUT_S)
    except subprocess.TimeoutExpired:
        pytest.fail(f"the EDMDc design sweep did not finish within {TIMEOUT_S} s on all cores (deadlock?)")
    assert out.returncode == 0, out.stderr[-3000:]
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["finite"] and result["count"] > 0 and result["designs"] >= 2
    assert result["cores"] == os.cpu_count()
