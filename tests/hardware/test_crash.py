"""A host process killed mid-trial (SIGKILL): the log keeps every row, the boards vent alone.

The emulated rig lives in this test process; ``koopjax run --plant hardware`` runs in a child
process against it through ``socket://`` ports and the NatNet emulator, exactly as it would
against the rig, and is killed without any chance to clean up.

Two processes share no simulated clock, so this runs on the wall clock; every limit in it is
generous (a 1.5 s watchdog, a 2 s stall limit against a 0.05 s sample period) and every wait is
a poll with a wall-clock bound reached only when something is broken, so load makes it slower,
not red.
"""

import os
import signal
import subprocess
import sys

import numpy as np

from hw_fakes import REPLY_TIMEOUT, WAIT_S, wait_until
from koopjax.data.dataset import read_dataset

WATCHDOG_MS = 1500


def test_sigkill_mid_trial_keeps_the_log_and_the_watchdog_vents(wall_rig, tmp_path):
    rig = wall_rig
    host, port = rig.natnet.address
    ports = tuple(b.url for b in rig.boards)
    cmd = [sys.executable, "-m", "koopjax.cli.main", "run", "--plant", "hardware", "--config", "configs/rig.py",
           f"--config.hardware.ports={ports!r}", f"--config.hardware.watchdog_ms={WATCHDOG_MS}",
           f"--config.hardware.reply_timeout={REPLY_TIMEOUT}",
           "--config.hardware.boot_timeout=0.5", f"--config.mocap.server_host={host}",
           f"--config.mocap.command_port={port}", "--config.mocap.stall_timeout=2.0",
           "--config.arm.backend=simulated", "--config.arm.settle_s=0.0", "--config.sample_time=0.05",
           "--config.steps=400", "--config.lift=false", f"--config.out_dir={tmp_path}"]
    env = dict(os.environ, PYTHONPATH=os.getcwd(), JAX_PLATFORMS="cpu")
    child = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env)
    def logged_8_rows():
        assert child.poll() is None, child.stdout.read().decode()  # the child must not have ended
        found = list(tmp_path.glob("run_*/trial_00.csv"))
        return bool(found) and found[0].read_text().count("\n") >= 9  # header + 8 rows

    try:
        # JAX start-up and the compile come first: give a loaded machine the long bound
        assert wait_until(logged_8_rows, timeout=4 * WAIT_S), "the run never logged 8 rows"
        csv = next(tmp_path.glob("run_*/trial_00.csv"))
        assert any(b.core.armed for b in rig.boards)
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=10)
    finally:
        if child.poll() is None:
            child.kill()
    trial = read_dataset(csv.parent).trial("trial_00")
    assert trial.num_samples >= 8
    # run.json still says "running": the killed trial reads as unfinished, not complete
    from koopjax.data.dataset import read_runs

    _, merged = read_runs(csv.parent)
    assert merged.faults == {"trial_00": "run left no end record (killed outright, or still running) "
                                         "before the trial's outcome was recorded"}
    assert np.all(np.isfinite(trial.U)) and np.all((trial.U >= 0.2) & (trial.U <= 0.35))
    # nobody sends STOP any more: the firmware watchdog must act on its own
    assert wait_until(lambda: rig.all_safe, timeout=WATCHDOG_MS / 1000 + WAIT_S)
    assert sum(b.core.watchdog_trips for b in rig.boards) >= 1
