"""Sharded sweeps equal unsharded ones (two host devices in a subprocess)."""

import json
import os
import pathlib
import subprocess
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[2]

SCRIPT = r"""
import json, sys
import jax, numpy as np
sys.path.insert(0, {tests!r})
from tests.evaluation.conftest import synthetic_dataset
from koopjax.evaluation.designs import Design
from koopjax.evaluation.sweep import run_sweep, stack_trials
from koopjax.evaluation import sharding as S

assert len(jax.devices()) == 2, jax.devices()
batch = stack_trials(synthetic_dataset())
designs = [Design("acd_edmd", "gripper", ridge=1e-3), Design("acd_edmd", "gripper", ridge=1e-2),
           Design("acd_edmd", "gripper"), Design("persistence")]
one = run_sweep(designs, batch, n_t=(3, 5), devices=jax.devices()[:1], dtype=np.float64)
two = run_sweep(designs, batch, n_t=(3, 5), devices=jax.devices(), dtype=np.float64)
mesh = S.batch_mesh()
placed = S.shard_batch(np.arange(5), mesh)
shards = sorted((s.device.id, s.data.shape[0]) for s in placed.addressable_shards)
print(json.dumps({{"sse_diff": float(np.max(np.abs(one.sse - two.sse) / (1 + np.abs(one.sse)))),
                  "pred_diff": float(np.nanmax(np.abs(one.predictions - two.predictions))),
                  "nan_equal": bool((np.isnan(one.predictions) == np.isnan(two.predictions)).all()),
                  "count_equal": bool((one.count == two.count).all() and (one.skipped == two.skipped).all()),
                  "shards": shards, "padded": int(placed.shape[0])}}))
"""


def test_sharded_sweep_equals_single_device():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu", JAX_ENABLE_X64="1",
               PYTHONPATH=str(ROOT))
    code = SCRIPT.format(tests=str(ROOT / "tests" / "evaluation"))
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["shards"] == [[0, 3], [1, 3]] and res["padded"] == 6  # 5 items padded to 6, 3 per device
    assert res["count_equal"] and res["nan_equal"]
    assert res["sse_diff"] < 1e-9 and res["pred_diff"] < 1e-8  # float64: partitioning changes no result
