"""A host process killed mid-trial (SIGKILL): the log keeps every row, the boards vent alone.

The emulated rig lives in this test process; ``koopjax run --plant hardware`` runs in a child
process against it through ``socket://`` ports and the NatNet emulator, exactly as it would
against the rig, and is killed without any chance to clean up.
"""

import os
import signal
import subprocess
import sys
import time

import numpy as np

from koopjax.data.dataset import read_dataset


def test_sigkill_mid_trial_keeps_the_log_and_the_watchdog_vents(rig, tmp_path):
    host, port = rig.natnet.address
    ports = tuple(b.url for b in rig.boards)
    cmd = [sys.executable, "-m", "koopjax.cli.main", "run", "--plant", "hardware", "--config", "configs/rig.py",
           f"--config.hardware.ports={ports!r}", "--config.hardware.watchdog_ms=300",
           "--config.hardware.boot_timeout=0.5", f"--config.mocap.server_host={host}",
           f"--config.mocap.command_port={port}", "--config.mocap.stall_timeout=0.5",
           "--config.arm.backend=simulated", "--config.arm.settle_s=0.0", "--config.sample_time=0.05",
           "--config.steps=400", "--config.lift=false", f"--config.out_dir={tmp_path}"]
    env = dict(os.environ, PYTHONPATH=os.getcwd(), JAX_PLATFORMS="cpu")
    child = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env)
    try:
        deadline = time.monotonic() + 60
        csv = None
        while time.monotonic() < deadline:
            found = list(tmp_path.glob("run_*/trial_00.csv"))
            if found and found[0].read_text().count("\n") >= 9:  # header + 8 rows
                csv = found[0]
                break
            assert child.poll() is None, child.stdout.read().decode()
            time.sleep(0.02)
        assert csv is not None, "the run never logged 8 rows"
        assert any(b.core.armed for b in rig.boards)
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=10)
    finally:
        if child.poll() is None:
            child.kill()
    trial = read_dataset(csv.parent).trial("trial_00")
    assert trial.num_samples >= 8
    assert np.all(np.isfinite(trial.U)) and np.all((trial.U >= 0.2) & (trial.U <= 0.35))
    time.sleep(0.5)  # nobody sends STOP any more: the firmware watchdog (300 ms) must
    assert rig.all_safe and sum(b.core.watchdog_trips for b in rig.boards) >= 1
