"""Real-time checks: the run loop holds its sample rate on the wall clock.

Everything else in the hardware tests runs on a simulated clock. Here real timing is the point,
so these tests use the wall clock, with bounds chosen to hold on a loaded 2-core machine (a CPU
hog on both cores): a sample is never early (a hard property of the schedule), the median
period is within 20 % of nominal (a loaded kernel wakes a sleeper late by milliseconds, and a
late wake-up does not shift the ticks after it), and the fault limits (watchdog, stall) are
seconds against a 50 ms period.
"""

import os
import signal
import threading

import numpy as np
import pytest

from hw_fakes import REPLY_TIMEOUT, constant_controller
from koopjax.data.dataset import read_dataset
from koopjax.hardware.runloop import RunAborted, run_trial

pytestmark = pytest.mark.realtime

STEPS = 40
MEDIAN_TOLERANCE = 0.2  # of the period


@pytest.fixture
def wall_plant(wall_rig):
    p = wall_rig.make_plant(watchdog_ms=2000, stall_timeout=2.0, reply_timeout=REPLY_TIMEOUT)
    yield p
    p.close()


def test_wall_clock_trial_holds_the_sample_rate(wall_rig, wall_plant, tmp_path):
    T = wall_plant.sample_time
    res = run_trial(wall_plant, constant_controller(), steps=STEPS, log_dir=tmp_path, trial="t0")
    assert res.fault is None and res.rows == STEPS + 1 and wall_rig.all_safe
    t = read_dataset(tmp_path).trial("t0").t
    # the schedule t_k = t_0 + k T only ever re-anchors later: no sample comes early
    assert np.all(t >= np.arange(STEPS + 1) * T - 1e-6), t
    assert abs(np.median(np.diff(t)) - T) < MEDIAN_TOLERANCE * T, np.diff(t)
    # physics ran in real time alongside: about one advance per period (the physics thread
    # catches up after a late wake-up, so the count is bounded by elapsed time, not load)
    assert wall_rig.steps >= STEPS // 2


def test_sigint_from_another_thread_mid_sleep(wall_rig, wall_plant, tmp_path):
    # a signal that arrives while the loop sleeps on the wall clock (as Ctrl-C does)
    def progress(k, obs):
        if k == 3:
            threading.Timer(0.3 * wall_plant.sample_time, os.kill, (os.getpid(), signal.SIGINT)).start()

    with pytest.raises(RunAborted, match=r"interrupted \(SIGINT\)") as info:
        run_trial(wall_plant, constant_controller(), steps=10_000, log_dir=tmp_path, trial="t0",
                  progress=progress)
    assert wall_rig.all_safe
    assert read_dataset(tmp_path).trial("t0").num_samples == info.value.result.rows >= 4


def test_koopjax_run_emulated_on_the_wall_clock(tmp_path, capsys):
    pytest.importorskip("koopjax.plants.sim")
    from koopjax.cli.main import main

    code = main(["run", "--plant", "emulated", "--config", "configs/emulated.py", "--config.steps=4",
                 "--config.emulator.time_scale=10", "--config.emulator.clock=wall",
                 f"--config.hardware.reply_timeout={REPLY_TIMEOUT}",
                 f"--config.out_dir={tmp_path}", "--config.hold_s=1.0"])
    out = capsys.readouterr().out
    assert code == 0, out
    trial = read_dataset(next(tmp_path.glob("run_*"))).trial("trial_00")
    assert trial.num_samples == 5 and "lift:" in out
    assert np.all(trial.t >= np.arange(5) * 0.05 - 1e-6)  # 0.5 s periods at time_scale 10, never early


def test_a_second_trial_on_the_wall_clock_starts_at_rest_not_from_the_first_one_s_last_frame(fingers, tmp_path):
    # `koopjax run --plant emulated --config.trials=2` on the wall clock read trial 1's first row
    # from a frame sent before the simulator's reset: trial 0's last sample, to every decimal.
    # Frames 50 ms apart make such a frame the newest one at the reset nearly every time (the
    # test failed 5 runs of 5 before the reset waited for a newer frame).
    from koopjax.hardware.emulators.rig import EmulatedRig

    rig = EmulatedRig(fingers, time_scale=10.0, natnet_rate=20.0)
    plant = rig.make_plant(watchdog_ms=2000, stall_timeout=2.0, reply_timeout=REPLY_TIMEOUT)
    try:
        for trial in ("t0", "t1"):
            res = run_trial(plant, constant_controller((0.33, 0.33)), steps=6, log_dir=tmp_path, trial=trial)
            assert res.fault is None
        ds = read_dataset(tmp_path)
        t0, t1 = ds.trial("t0"), ds.trial("t1")
        rest = type(fingers)().tips()
        assert np.nanmax(np.abs(t0.X[-1] - rest)) > 5.0        # trial 0 ended bent
        np.testing.assert_allclose(t1.X[0], rest, atol=1e-3)   # trial 1 starts at rest
        assert rig.all_safe
    finally:
        plant.close()
        rig.close()
