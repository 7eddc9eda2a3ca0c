"""The simulated clock, and the emulated rig on it: deterministic whatever the machine load."""

import numpy as np
import pytest

from hw_fakes import REPLY_TIMEOUT, TIME_SCALE, FirstOrderFingers, constant_controller
from koopjax.data.dataset import read_dataset
from koopjax.errors import ConfigError, HardwareError
from koopjax.hardware.arm import SimulatedArm
from koopjax.hardware.clock import WALL_CLOCK, Clock, SimulatedClock
from koopjax.hardware.emulators.firmware import FirmwareEmulator
from koopjax.hardware.emulators.rig import EmulatedRig
from koopjax.hardware.programmable_air import ProgrammableAirBoard
from koopjax.hardware.rig_plant import Ticker
from koopjax.hardware.runloop import RunAborted, run_trial


def test_both_clocks_satisfy_the_protocol():
    assert isinstance(WALL_CLOCK, Clock) and isinstance(SimulatedClock(), Clock)
    t0 = WALL_CLOCK.now()
    WALL_CLOCK.sleep(0.001)
    assert WALL_CLOCK.now() > t0


def test_jobs_run_in_due_order_at_their_exact_times():
    clock = SimulatedClock(start=8.0)  # binary fractions below: every due time is exact
    seen = []
    clock.every(0.375, lambda: seen.append(("a", clock.now())))
    clock.every(0.25, lambda: seen.append(("b", clock.now())))
    clock.every(1.0, lambda: seen.append(("c", clock.now())), first=8.75)
    clock.sleep(0.5)
    assert clock.now() == 8.5
    clock.advance(0.25)
    # oracle: every due time of each job up to 8.75, by time, ties in registration order
    due = sorted([(8.0 + k * 0.375, 0, "a") for k in (1, 2)] + [(8.0 + k * 0.25, 1, "b") for k in (1, 2, 3)]
                 + [(8.75, 2, "c")])
    assert seen == [(name, t) for t, _, name in due]


def test_due_times_do_not_drift():
    clock = SimulatedClock()
    times = []
    clock.every(0.01, lambda: times.append(clock.now()))
    for _ in range(1000):
        clock.sleep(0.0123)
    due = 0.01 + np.arange(2000) * 0.01  # first + k * period, not a running sum
    np.testing.assert_array_equal(times, due[due <= clock.now()])


def test_cancel_zero_sleep_and_bad_steps():
    clock = SimulatedClock()
    calls = []
    timer = clock.every(0.1, lambda: calls.append(clock.now()))
    clock.sleep(0.25)
    timer.cancel()
    clock.sleep(1.0)
    assert len(calls) == 2 and timer.calls == 2
    clock.sleep(0.0)
    clock.sleep(-1.0)  # as time.sleep(0): returns at once
    assert clock.now() == pytest.approx(1.25)
    with pytest.raises(ConfigError, match="only moves forward"):
        clock.advance(-0.1)
    with pytest.raises(ConfigError, match="positive number of seconds"):
        clock.every(0.0, lambda: None)


def test_ticker_on_a_simulated_clock_never_misses_and_counts_a_late_start():
    clock = SimulatedClock()
    ticker = Ticker(0.5, clock=clock.now, sleep=clock.sleep)
    assert [ticker.wait() for _ in range(3)] == [(0.5, False), (1.0, False), (1.5, False)]
    clock.sleep(0.7)  # the caller overran tick 4 (due at 2.0) by 0.2 s
    assert ticker.wait() == (pytest.approx(2.2), True) and ticker.misses == 1
    assert ticker.wait() == (pytest.approx(2.7), False)


def test_simulated_arm_lift_takes_its_time_on_the_clock():
    clock = SimulatedClock()
    seen = []
    arm = SimulatedArm(on_move=lambda phase, mm: seen.append((phase, mm, clock.now())), moving_time=1.0,
                       clock=clock)
    with pytest.raises(HardwareError, match="pre-grasp first"):
        arm.start_lift(10.0)
    arm.pre_grasp()  # blocking move: sleeps 1 s on the clock
    assert seen == [("pre_grasp", 0.0, 1.0)]
    finished = arm.start_lift(50.0)
    clock.sleep(0.9)
    assert not finished() and arm.phase == "pre_grasp"
    clock.sleep(0.1)
    assert finished() and finished() and seen[-1] == ("lifted", 50.0, 2.0) and len(seen) == 2
    down = arm.start_lower(50.0)
    clock.sleep(0.5)
    assert not down() and arm.phase == "lifted"
    clock.sleep(0.5)
    assert down() and seen[-1] == ("lowered", 0.0, 3.0)


def test_simulated_arm_moves_last_until_the_physics_reports_them_done():
    clock = SimulatedClock()
    started, seen = [], []
    plate = {"mm": 0.0, "to": 0.0}

    def on_start(phase, from_mm, to_mm):
        started.append((phase, from_mm, to_mm, clock.now()))
        plate["to"] = to_mm

    def step():  # a "physics" carrying the plate 10 mm per 0.1 s of the clock
        plate["mm"] += float(np.clip(plate["to"] - plate["mm"], -10.0, 10.0))

    clock.every(0.1, step)
    arm = SimulatedArm(on_move=lambda phase, mm: seen.append((phase, mm, clock.now())), clock=clock,
                       on_start=on_start, moving=lambda: plate["mm"] != plate["to"], poll_s=0.05)
    arm.pre_grasp()
    assert seen == [("pre_grasp", 0.0, 0.0)] and started == [("pre_grasp", 0.0, 0.0, 0.0)]
    finished = arm.start_lift(45.0)
    assert started[-1] == ("lifted", 0.0, 45.0, 0.0) and not finished()
    clock.sleep(0.4)
    assert not finished() and arm.phase == "pre_grasp" and plate["mm"] == 40.0
    clock.sleep(0.1)
    assert finished() and seen[-1] == ("lifted", 45.0, pytest.approx(0.5)) and len(seen) == 2
    arm.lower(45.0)          # a blocking move sleeps on the clock, poll_s at a time, until the plate is down
    assert started[-1][:3] == ("lowered", 45.0, 0.0) and plate["mm"] == 0.0
    assert seen[-1] == ("lowered", 0.0, pytest.approx(1.0))
    with pytest.raises(ConfigError, match="poll_s"):
        SimulatedArm(poll_s=0.0)


def test_a_physics_failure_during_the_lift_aborts_the_trial_instead_of_waiting_forever(tmp_path):
    class Stuck(FirstOrderFingers):  # starts the arm move, then breaks: the move would never end
        moving = False

        def start_arm_move(self, phase, from_mm, to_mm):
            self.moving = phase == "lifted"

        def arm_moving(self):
            return self.moving

        def advance(self, duty, valves):
            if self.moving:
                raise RuntimeError("physics blew up")
            return super().advance(duty, valves)

    rig = EmulatedRig(Stuck(), time_scale=TIME_SCALE, natnet_rate=100.0, clock=SimulatedClock())
    try:
        plant = rig.make_plant(watchdog_ms=400, reply_timeout=REPLY_TIMEOUT)
        with pytest.raises(RunAborted, match=r"lift test.*the physics failed during the arm move.*physics blew up"):
            run_trial(plant, constant_controller((0.33, 0.33)), steps=3, log_dir=tmp_path, trial="t0",
                      lift=True, hold_s=0.3)
        assert rig.arm.phase == "pre_grasp" and rig.all_safe
        plant.close()
    finally:
        rig.close()


def test_a_late_command_finds_the_watchdog_already_expired():
    # the board's thread may not have run since the clock passed the deadline: the command
    # that arrives late must still be refused, every time
    clock = SimulatedClock()
    emu = FirmwareEmulator(1, clock=clock.now)
    try:
        board = ProgrammableAirBoard(emu.url, 1, duty_min=0.2, duty_max=0.35, boot_timeout=2.0,
                                     reply_timeout=2.0, watchdog_ms=300)
        for _ in range(20):
            board.arm()
            board.set_duty(0.3)
            clock.sleep(0.299)
            board.set_duty(0.3)  # inside the limit: feeds the watchdog
            clock.sleep(0.301)
            with pytest.raises(HardwareError, match="NOT_ARMED"):
                board.set_duty(0.3)
            assert board.watchdog_tripped and emu.core.is_safe
        assert emu.core.watchdog_trips == 20
        board.close()
    finally:
        emu.close()


def _trial(tmp_path, name):
    rig = EmulatedRig(FirstOrderFingers(), time_scale=TIME_SCALE, natnet_rate=100.0, seed=4,
                      clock=SimulatedClock())
    plant = rig.make_plant(watchdog_ms=400, reply_timeout=REPLY_TIMEOUT)
    try:
        rig.natnet.drop_probability = 0.3

        def progress(k, obs):
            if k == 3:
                rig.natnet.occlude([1], duration=3 * plant.sample_time)

        res = run_trial(plant, constant_controller(), steps=16, log_dir=tmp_path, trial=name, progress=progress)
        return res, rig.natnet.dropped, plant.mocap.stats
    finally:
        plant.close()
        rig.close()


def test_a_trial_on_a_simulated_clock_repeats_exactly(tmp_path):
    (res_a, dropped_a, stats_a), (res_b, dropped_b, stats_b) = _trial(tmp_path, "a"), _trial(tmp_path, "b")
    assert res_a.fault is None and res_b.fault is None
    ds = read_dataset(tmp_path)
    a, b = ds.trial("a"), ds.trial("b")
    np.testing.assert_array_equal(a.t, b.t)
    np.testing.assert_array_equal(a.X, b.X)  # NaN where occluded, in the same samples
    np.testing.assert_array_equal(a.U, b.U)
    assert np.isnan(a.X).any() and dropped_a > 0
    assert (dropped_a, stats_a) == (dropped_b, stats_b)
    np.testing.assert_array_equal(a.t, np.arange(17) * 0.05)  # the schedule, to the float
