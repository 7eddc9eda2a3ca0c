"""A sweep sharded over two JAX processes on localhost equals the single-process sweep.

Two worker processes join one JAX multi-controller runtime with ``jax.distributed.initialize``
(coordinator on ``127.0.0.1:<free port>``, CPU collectives over Gloo), build the same global
one-dimensional mesh (one CPU device per process), run :func:`run_sweep` with the item axis
sharded across both processes and gather the result on every host. Every process must end
with the result of a plain one-process sweep. Each worker has a bounded wall-clock limit and
the JAX runtime's own initialisation/shutdown timeouts are short, so a lost peer fails the
test instead of hanging it (the pytest-side limit kills both workers).
"""

import os
import pathlib
import socket
import subprocess
import sys

import numpy as np
import pytest

from koopjax.evaluation.designs import Design
from koopjax.evaluation.sweep import run_sweep, stack_trials

ROOT = pathlib.Path(__file__).resolve().parents[2]
WORKER_TIMEOUT_S = 240

DESIGNS = [Design("acd_edmd", "gripper", ridge=1e-3), Design("acd_edmd", "gripper", ridge=1e-2),
           Design("acd_edmd", "gripper"), Design("persistence")]
N_T = (3, 5)

WORKER = r"""
import sys
import jax
import numpy as np

coordinator, process_id, out = sys.argv[1], int(sys.argv[2]), sys.argv[3]
from koopjax.evaluation.sharding import initialize_distributed
initialize_distributed(coordinator, 2, process_id, timeout_s=120)
from tests.evaluation.conftest import synthetic_dataset
from tests.evaluation.test_distributed import DESIGNS, N_T
from koopjax.evaluation.sweep import run_sweep, stack_trials

assert jax.process_count() == 2 and len(jax.devices()) == 2 and len(jax.local_devices()) == 1, jax.devices()
res = run_sweep(DESIGNS, stack_trials(synthetic_dataset()), n_t=N_T, devices=jax.devices(), dtype=np.float64)
np.savez(out, sse=res.sse, count=res.count, skipped=res.skipped, predictions=res.predictions,
         processes=jax.process_count(), devices=len(jax.devices()))
jax.distributed.shutdown()
"""


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _run_both(commands, env, cwd) -> None:
    """Runs the two process commands concurrently; fails (killing both) past the time limit."""
    procs = [subprocess.Popen(cmd, env=env, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
             for cmd in commands]
    logs = []
    try:
        for p in procs:
            logs.append(p.communicate(timeout=WORKER_TIMEOUT_S)[0])
    except subprocess.TimeoutExpired:
        pytest.fail(f"the two processes did not finish within {WORKER_TIMEOUT_S} s (killed)")
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    for i, p in enumerate(procs):
        assert p.returncode == 0, f"process {i} failed:\n{logs[i][-3000:]}"


@pytest.mark.slow
def test_two_process_sweep_equals_single_process(tmp_path, synthetic, x64):
    env = dict(os.environ, JAX_PLATFORMS="cpu", JAX_ENABLE_X64="1", PYTHONPATH=str(ROOT),
               XLA_FLAGS="--xla_force_host_platform_device_count=1")
    coordinator = f"127.0.0.1:{_free_port()}"
    outs = [tmp_path / f"process{i}.npz" for i in range(2)]
    _run_both([[sys.executable, "-c", WORKER, coordinator, str(i), str(outs[i])] for i in range(2)], env, ROOT)
    ref = run_sweep(DESIGNS, stack_trials(synthetic), n_t=N_T, dtype=np.float64)
    for path in outs:
        got = np.load(path)
        assert int(got["processes"]) == 2 and int(got["devices"]) == 2
        np.testing.assert_array_equal(got["count"], ref.count)
        np.testing.assert_array_equal(got["skipped"], ref.skipped)
        np.testing.assert_allclose(got["sse"], ref.sse, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(got["predictions"], ref.predictions, rtol=1e-9, atol=1e-8, equal_nan=True)


CONFIG = """
from koopjax.evaluation.runner import base_config


def get_config():
    c = base_config()
    c.name = "dist"
    c.methods = ("acd_edmd", "persistence")
    c.acd_edmd.ridge = (1e-3,)
    c.n_t = (3, 5)
    c.figures = False
    return c
"""


@pytest.mark.slow
def test_two_process_cli_evaluate_equals_single_process(tmp_path, synthetic):
    """``koopjax evaluate --distributed`` on two local processes writes process 0's tables, equal
    to a one-process ``koopjax evaluate``."""
    import json

    from koopjax.data.dataset import write_dataset

    write_dataset(tmp_path / "data", synthetic)
    (tmp_path / "dist.py").write_text(CONFIG)
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT), XLA_FLAGS="--xla_force_host_platform_device_count=1")
    base = [sys.executable, "-m", "koopjax.cli.main", "evaluate", "--data", str(tmp_path / "data"),
            "--config", str(tmp_path / "dist.py"), "--quiet"]
    coordinator = f"127.0.0.1:{_free_port()}"
    _run_both([base + ["--out", str(tmp_path / f"out{i}"), "--distributed", "--coordinator", coordinator,
                       "--num-processes", "2", "--process-id", str(i)] for i in range(2)], env, tmp_path)
    single = subprocess.run(base + ["--out", str(tmp_path / "single")], env=env, cwd=tmp_path, capture_output=True,
                            text=True, timeout=WORKER_TIMEOUT_S)
    assert single.returncode == 0, single.stderr[-3000:]
    assert not (tmp_path / "out1").exists()  # only process 0 writes under --out
    got = json.loads((tmp_path / "out0" / "dist_online.json").read_text())
    ref = json.loads((tmp_path / "single" / "dist_online.json").read_text())
    assert got["meta"]["devices"] != ref["meta"]["devices"] and len(got["meta"]["devices"]) == 2
    assert len(got["rows"]) == len(ref["rows"]) == 4
    for a, b in zip(got["rows"], ref["rows"]):
        assert (a["design"], a["n_t"], a["rows"], a["skipped"]) == (b["design"], b["n_t"], b["rows"], b["skipped"])
        for g in b["mse_mean"]:
            np.testing.assert_allclose(a["mse_mean"][g], b["mse_mean"][g], rtol=1e-5)
            np.testing.assert_allclose(a["mse_pooled"][g], b["mse_pooled"][g], rtol=1e-5)
