"""koopjax.runtime.low_latency: pins the process and makes dispatch synchronous, only before JAX
starts; afterwards it refuses (strict) or reports that it did nothing."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import jax.numpy as jnp
import pytest

from koopjax.errors import ConfigError
from koopjax.runtime import backend_started, low_latency

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
needs_affinity = pytest.mark.skipif(not hasattr(os, "sched_getaffinity"),
                                    reason="no CPU affinity API on this OS")


def _fresh_python(code: str) -> dict:
    """Runs ``code`` in a new interpreter (JAX not started) and returns its JSON output."""
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], cwd=ROOT,
                         capture_output=True, text=True, timeout=120,
                         env={**os.environ, "PYTHONPATH": ROOT})
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


@needs_affinity
def test_pins_and_dispatches_synchronously_before_jax_starts():
    res = _fresh_python("""
        import json, os
        from koopjax.runtime import backend_started, low_latency
        before = backend_started()
        s = low_latency()
        import jax, jax.numpy as jnp
        y = jax.jit(lambda a: (a * 2.0).sum())(jnp.arange(4.0))
        print(json.dumps(dict(before=before, applied=s.applied, cpus=list(s.cpus),
                              affinity=sorted(os.sched_getaffinity(0)),
                              asynchronous=bool(jax.config.values["jax_cpu_enable_async_dispatch"]),
                              y=float(y), note=s.note)))
    """)
    assert res["before"] is False and res["applied"] is True
    assert len(res["cpus"]) == 1 and res["affinity"] == res["cpus"]
    assert res["asynchronous"] is False
    assert res["y"] == 12.0
    assert "pinned to CPU" in res["note"]


@needs_affinity
def test_rejects_a_cpu_the_process_may_not_use():
    res = _fresh_python("""
        import json
        from koopjax.errors import ConfigError
        from koopjax.runtime import low_latency
        try:
            low_latency(cpu=10_000)
            print(json.dumps(dict(raised=False)))
        except ConfigError as err:
            print(json.dumps(dict(raised=True, msg=str(err))))
    """)
    assert res["raised"] and "cpu=10000" in res["msg"]


def test_after_jax_started_refuses_or_reports():
    jnp.zeros(1).block_until_ready()  # make sure this process's backend is up
    assert backend_started()
    before = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    with pytest.raises(ConfigError, match="before the first JAX computation"):
        low_latency()
    s = low_latency(strict=False)
    assert s.applied is False and "already started" in s.note
    if before is not None:
        assert sorted(os.sched_getaffinity(0)) == before  # nothing was changed
