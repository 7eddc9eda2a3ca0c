"""The safe run loop on the emulated rig: normal trials and every fault of the issue.

Each fault test checks, on the emulator side, that pumps are off and the boards vented; that
the log is a valid dataset holding every sample measured before the fault; and the message.
The rig runs on a simulated clock (``conftest.py``): a slow controller is one that sleeps on
``rig.clock``, and every deadline, watchdog and stall limit is judged in that clock's time.
"""

import json
import re
import warnings
import signal
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from koopjax.control.interface import Controller
from koopjax.data.dataset import read_dataset
from koopjax.errors import HardwareError
from koopjax.plants.interface import Plant
from koopjax.hardware.runloop import RunAborted, run_trial
from koopjax.hardware.clock import SimulatedClock
from koopjax.hardware.rig_plant import Ticker

from hw_fakes import REPLY_TIMEOUT, WAIT_S, constant_controller, proportional_controller, wait_until

STEPS = 12


def _rows(log_dir, trial="t0"):
    tr = read_dataset(log_dir).trial(trial)
    return tr


def _abort(plant, controller, tmp_path, steps=STEPS, **kw):
    with pytest.raises(RunAborted) as info:
        run_trial(plant, controller, steps=steps, log_dir=tmp_path, trial="t0", **kw)
    return info.value


def test_normal_trial_logs_every_step_and_ends_safe(rig, plant, tmp_path, fingers):
    assert isinstance(plant, Plant)
    res = run_trial(plant, proportional_controller(), steps=STEPS, log_dir=tmp_path, trial="t0", object_id=1)
    assert res.fault is None and res.steps == STEPS and res.rows == STEPS + 1 and res.traces == 1
    tr = _rows(tmp_path)
    assert tr.num_samples == STEPS + 1 and np.all(np.diff(tr.t) > 0)
    assert np.all(np.isfinite(tr.U[:-1])) and np.all((tr.U[:-1] >= 0.2) & (tr.U[:-1] <= 0.35))
    assert np.all(np.isnan(tr.U[-1]))
    # what the boards received is what was logged (board 1 <- u1, board 2 <- u2)
    wire = np.array(rig.boards[0].core.set_log[-STEPS:]) / 1000.0
    np.testing.assert_allclose(wire, tr.U[:-1, 0], atol=1e-3)
    # fingers bent under pressure: the logged tips moved like the physics (z rises from -90)
    assert np.nanmean(tr.X[-1, 2::3]) > np.nanmean(tr.X[0, 2::3]) + 5.0
    assert rig.all_safe
    # the controller was compiled and warmed up before any pump was armed
    arm_lines = [i for i, line in enumerate(rig.boards[0].core.wire_log) if b" ARM*" in line]
    assert arm_lines and res.warmup_s > 0
    records = [json.loads(line) for line in (tmp_path / "shell" / "t0.jsonl").read_text().splitlines()]
    assert [r["k"] for r in records if "k" in r] == list(range(STEPS)) and len(records) == STEPS + 1
    assert records[-1]["clamped_steps"] == 0 and "driver" in records[-1] and records[-1]["controller_traces"] == 1
    walls = [r["wall_s"] for r in records if "k" in r]
    assert np.all(np.diff(walls) >= 0) and abs(walls[-1] - time.time()) < 60
    # a step record's t ends its period: record k is at the CSV's row k + 1 (k = 0 at one period)
    np.testing.assert_array_equal([r["t"] for r in records if "k" in r], tr.t[1:])
    assert records[0]["t"] == pytest.approx(plant.sample_time) and tr.t[0] == 0.0


def test_warmup_happens_before_any_pump(rig, plant, tmp_path):
    seen = {}

    def step(state, x):
        # at trace time, record whether any board has already been armed
        seen.setdefault("armed_at_trace", any(b.core.armed for b in rig.boards))
        return state, jnp.full((2,), 0.25, x.dtype), ()

    run_trial(plant, Controller(lambda k: jnp.zeros(()), step), steps=3, log_dir=tmp_path, trial="t0")
    assert seen == {"armed_at_trace": False}


def test_controller_that_raises(rig, plant, tmp_path):
    def boom(x):
        if float(x) > 0.5:  # only on a real step, once enough have passed
            raise RuntimeError("model diverged")
        return np.float32(0.0)

    def step(state, x):
        flag = jax.pure_callback(boom, jax.ShapeDtypeStruct((), jnp.float32), state)
        return state + 1.0 + flag, jnp.full((2,), 0.3, x.dtype), ()

    ctrl = Controller(lambda k: jnp.array(-1.0, jnp.float32), step)
    err = _abort(plant, ctrl, tmp_path)
    assert "controller raised" in str(err) and "model diverged" in str(err)
    assert "pumps stopped and vented" in str(err)
    tr = _rows(tmp_path)
    assert tr.num_samples == err.result.rows == err.result.steps  # every measured sample is there
    assert rig.all_safe


def test_controller_returning_nan_is_refused(rig, plant, tmp_path):
    def step(state, x):
        u = jnp.where(state > 3, jnp.nan, 0.3)
        return state + 1, jnp.full((2,), u, x.dtype), ()

    err = _abort(plant, Controller(lambda k: jnp.zeros(()), step), tmp_path)
    assert "must be finite" in str(err)
    assert err.result.rows == 4 and rig.all_safe
    assert all(200 <= d <= 350 for b in rig.boards for d in b.core.set_log)


def test_serial_unplugged_mid_trial(rig, plant, tmp_path):
    def progress(k, obs):
        if k == 4:
            rig.boards[1].unplug()

    err = _abort(plant, constant_controller(), tmp_path, progress=progress)
    assert "board 2" in str(err) and ("lost" in str(err) or "no reply" in str(err))
    assert err.result.rows == 6
    assert _rows(tmp_path).num_samples == 6
    assert rig.boards[1].core.watchdog_trips == 0  # no rig time has passed since the unplug
    rig.clock.sleep(0.5)  # board 2 cannot hear STOP any more: its own watchdog (400 ms) must act
    assert wait_until(lambda: rig.boards[1].core.watchdog_trips == 1)  # its thread notices
    assert rig.all_safe
    assert err.result.unconfirmed_stops and "watchdog" in err.result.unconfirmed_stops[0]


def test_garbage_and_partial_lines_mid_trial_are_survived(rig, plant, tmp_path):
    def progress(k, obs):
        if k == 2:
            rig.boards[0].garbage_every, rig.boards[0].partial_every = 2, 5

    res = run_trial(plant, constant_controller(), steps=STEPS, log_dir=tmp_path, trial="t0", progress=progress)
    assert res.fault is None and plant.bank.boards[0].stats["garbage"] > 0
    assert _rows(tmp_path).num_samples == STEPS + 1
    assert rig.all_safe


def test_replies_that_never_come(rig, plant, tmp_path):
    def progress(k, obs):
        if k == 3:
            rig.boards[0].mute = True

    err = _abort(plant, constant_controller(), tmp_path, progress=progress)
    assert "board 1" in str(err) and "no reply to SET" in str(err)
    assert _rows(tmp_path).num_samples == err.result.rows == 5
    # STOP reached the board (commands are obeyed, only the replies are lost)
    assert rig.all_safe
    assert rig.boards[0].core.watchdog_trips == 0


def test_wrong_board_identity_is_refused_before_anything_runs(rig):
    with pytest.raises(HardwareError, match="wrong board identity"):
        rig.make_plant(swap_ports=True, reply_timeout=REPLY_TIMEOUT)
    assert rig.all_safe and all(b.core.set_log == [] for b in rig.boards)


def test_mocap_packet_loss_is_tolerated(rig, plant, tmp_path):
    rig.natnet.drop_probability = 0.4
    res = run_trial(plant, constant_controller(), steps=STEPS, log_dir=tmp_path, trial="t0")
    assert res.fault is None and plant.mocap.stats.lost > 0
    assert np.all(np.isfinite(_rows(tmp_path).X))
    assert rig.all_safe


def test_short_occlusion_bursts_become_nan_long_ones_abort(rig, plant, tmp_path):
    def progress(k, obs):
        if k == 2:
            rig.natnet.occlude([2], duration=2.5 * plant.sample_time)

    res = run_trial(plant, proportional_controller(), steps=STEPS, log_dir=tmp_path, trial="t0", progress=progress)
    X = _rows(tmp_path).X.reshape(-1, 3, 3)
    hidden = np.isnan(X[:, 2]).all(axis=1)
    assert 1 <= hidden.sum() <= 4 and np.isfinite(X[:, :2]).all()
    assert res.fault is None and rig.all_safe

    def progress_long(k, obs):
        if k == 1:
            rig.natnet.occlude([0])

    plant.max_occluded_steps = 3
    with pytest.raises(RunAborted, match=r"tip 1 occluded for 4 consecutive samples \(limit 3\)") as info:
        run_trial(plant, constant_controller(), steps=STEPS, log_dir=tmp_path, trial="t1", progress=progress_long)
    assert rig.all_safe
    assert read_dataset(tmp_path).trial("t1").num_samples == info.value.result.rows


def test_a_lost_plate_body_aborts_on_the_second_sample_and_names_it(rig, plant, tmp_path):
    from koopjax.hardware.emulators.natnet_server import PLATE_BODY_ID

    def blink(k, obs):  # one sample without the plate: every tip NaN once, no fault
        if k == 2:
            rig.natnet.lose_body(PLATE_BODY_ID, duration=1.5 * plant.sample_time)

    res = run_trial(plant, constant_controller(), steps=STEPS, log_dir=tmp_path, trial="t0", progress=blink)
    X = _rows(tmp_path).X
    assert res.fault is None and np.isnan(X).all(axis=1).sum() == 1

    def lose(k, obs):
        if k == 2:
            rig.natnet.lose_body(PLATE_BODY_ID)

    with pytest.raises(RunAborted, match=rf"plate rigid body \(id {PLATE_BODY_ID}\) is not tracked for 2 "
                                         r"consecutive samples \(limit 1\)") as info:
        run_trial(plant, constant_controller(), steps=STEPS, log_dir=tmp_path, trial="t1", progress=lose)
    # lost from sample 4 on: samples 0-4 logged (4 as NaN, its input held), the fault with sample 5
    assert info.value.result.rows == 5
    assert np.isnan(_rows(tmp_path, "t1").X[4]).all() and np.isfinite(_rows(tmp_path, "t1").X[:4]).all()
    assert rig.all_safe


def test_stalled_stream(rig, plant, tmp_path):
    def progress(k, obs):
        if k == 3:
            rig.natnet.stall()

    err = _abort(plant, constant_controller(), tmp_path, progress=progress, steps=30)
    assert "mocap stream stalled" in str(err)
    # detected within the stall limit (0.25 s = 5 periods here) of the last frame
    assert _rows(tmp_path).num_samples == err.result.rows
    assert 5 <= err.result.rows <= 5 + 6
    assert rig.all_safe


def test_watchdog_expiry_when_the_loop_is_too_slow(rig, plant, tmp_path):
    def slow(x):
        if float(x) >= 3:
            rig.clock.sleep(0.6)  # longer than the 400 ms firmware watchdog
        return np.float32(0.0)

    def step(state, x):
        pad = jax.pure_callback(slow, jax.ShapeDtypeStruct((), jnp.float32), state)
        return state + 1.0 + pad, jnp.full((2,), 0.3, x.dtype), ()

    err = _abort(plant, Controller(lambda k: jnp.array(-2.0, jnp.float32), step), tmp_path)
    assert "watchdog" in str(err) and rig.all_safe
    # both boards went silent for the same 0.6 s: both watchdogs fired. The state counts up from
    # -2, so step 5 stalls; its row is logged before the SET that finds the boards disarmed.
    assert [b.core.watchdog_trips for b in rig.boards] == [1, 1]
    assert "at step 5" in str(err) and err.result.rows == 6


def test_sigint_stops_safely(rig, plant, tmp_path):
    def progress(k, obs):
        if k == 3:
            signal.raise_signal(signal.SIGINT)  # to this thread: handled before progress returns

    err = _abort(plant, constant_controller(), tmp_path, progress=progress)
    assert "interrupted (SIGINT) at step 3" in str(err) and rig.all_safe
    assert _rows(tmp_path).num_samples == err.result.rows == 4



def test_a_sigint_that_code_in_the_step_swallowed_still_stops_the_trial(rig, plant, tmp_path, monkeypatch):
    step = plant.step
    calls = []

    def step_with_a_swallowing_callback(u):
        calls.append(1)
        if len(calls) == 4:
            try:   # as a garbage-collection callback does: the handler's exception is dropped
                signal.raise_signal(signal.SIGINT)
            except KeyboardInterrupt:
                pass
        return step(u)

    monkeypatch.setattr(plant, "step", step_with_a_swallowing_callback)
    err = _abort(plant, constant_controller(), tmp_path)
    assert "interrupted (SIGINT) at step 3" in str(err) and rig.all_safe
    assert _rows(tmp_path).num_samples == err.result.rows == 4

def test_a_second_sigint_during_the_stop_is_held_off_until_both_boards_are_stopped(rig, plant, tmp_path, monkeypatch):
    stop = plant.safe_stop

    def impatient_stop():
        signal.raise_signal(signal.SIGINT)          # the operator presses Ctrl-C again
        return stop()

    monkeypatch.setattr(plant, "safe_stop", impatient_stop)

    def progress(k, obs):
        if k == 3:
            signal.raise_signal(signal.SIGINT)

    err = _abort(plant, constant_controller(), tmp_path, progress=progress)
    assert "interrupted (SIGINT) at step 3 (SIGINT during the stop held off" in str(err) and rig.all_safe
    shell_log = (tmp_path / "shell" / "t0.jsonl").read_text().splitlines()
    assert "held off" in json.loads(shell_log[-1])["fault"]
    assert _rows(tmp_path).num_samples == err.result.rows == 4


def test_lift_test_judged_from_mocap(rig, plant, tmp_path):
    res = run_trial(plant, constant_controller((0.33, 0.33)), steps=STEPS, log_dir=tmp_path, trial="t0",
                    lift=True, hold_s=0.3)
    assert res.outcome.success and res.outcome.lifted_mm == pytest.approx(80.0, abs=1.0)
    assert rig.all_safe
    res = run_trial(plant, constant_controller((0.20, 0.20)), steps=2, log_dir=tmp_path, trial="t1",
                    lift=True, hold_s=0.3)
    assert not res.outcome.success and "slipped" in res.outcome.reason


def test_every_lift_and_hold_sample_and_the_outcome_are_logged(rig, plant, tmp_path):
    res = run_trial(plant, constant_controller((0.33, 0.33)), steps=STEPS, log_dir=tmp_path, trial="t0",
                    lift=True, hold_s=0.3)
    records = [json.loads(line) for line in (tmp_path / "shell" / "t0.jsonl").read_text().splitlines()]
    lift = [r for r in records if "lift" in r]
    phases = [r["lift"] for r in lift]
    assert phases.count("settle") == 1 and phases[-1] == "hold"      # "lift" samples while the arm moves
    assert phases == sorted(phases, key=["lift", "settle", "hold"].index)
    assert all(len(r["tips"]) == 9 and r["duty"] == pytest.approx([0.33, 0.33], abs=1e-3) for r in lift)
    times = [r["t"] for r in lift]
    assert times == sorted(times) and times[0] > [r for r in records if "k" in r][-1]["t"]
    outcome = [r["lift_outcome"] for r in records if "lift_outcome" in r]
    assert outcome == [{"success": res.outcome.success, "lifted_mm": res.outcome.lifted_mm,
                        "held_s": res.outcome.held_s, "reason": res.outcome.reason}]
    assert "driver" in records[-1]                    # the link counters close the log
    assert rig.all_safe


def test_out_of_box_controller_outputs_are_clamped_and_logged_as_applied(rig, plant, tmp_path):
    def step(state, x):
        u = jnp.stack([jnp.where(state % 2 == 0, 7.0, -3.0), 0.31 + 0.0 * state])
        return state + 1, u.astype(x.dtype), ()

    res = run_trial(plant, Controller(lambda k: jnp.zeros(()), step), steps=6, log_dir=tmp_path, trial="t0")
    tr = _rows(tmp_path)
    np.testing.assert_allclose(tr.U[:-1, 0], [0.35, 0.20] * 3)
    np.testing.assert_allclose(tr.U[:-1, 1], 0.31)
    assert rig.boards[0].core.set_log[-6:] == [350, 200] * 3 and rig.all_safe
    assert res.clamped_steps == 6
    last = json.loads((tmp_path / "shell" / "t0.jsonl").read_text().splitlines()[-1])
    assert last["clamped_steps"] == 6 and set(last["driver"]) == {b.name for b in plant.bank.boards}
    assert all(stats["commands"] > 6 and stats["timeouts"] == 0 for stats in last["driver"].values())


def test_deadline_misses_are_counted(rig, plant, tmp_path):
    def slow(x):
        if float(x) in (2.0, 5.0):
            rig.clock.sleep(2.0 * plant.sample_time)  # late, yet inside the 400 ms watchdog
        return np.float32(0.0)

    def step(state, x):
        pad = jax.pure_callback(slow, jax.ShapeDtypeStruct((), jnp.float32), state)
        return state + 1.0 + pad, jnp.full((2,), 0.3, x.dtype), ()

    res = run_trial(plant, Controller(lambda k: jnp.array(-2.0, jnp.float32), step), steps=10,
                    log_dir=tmp_path, trial="t0")
    assert res.deadline_misses == 2 and res.fault is None and rig.all_safe
    t = _rows(tmp_path).t
    assert np.all(np.diff(t) > 0) and np.max(np.diff(t)) > 1.5 * plant.sample_time


def test_pty_transport_runs_a_trial(fingers, tmp_path):
    from koopjax.hardware.emulators.rig import EmulatedRig

    rig = EmulatedRig(fingers, transport="pty", time_scale=10.0, natnet_rate=100.0, clock=SimulatedClock())
    try:
        plant = rig.make_plant(watchdog_ms=400, reply_timeout=REPLY_TIMEOUT)
        assert plant.bank.boards[0].url.startswith("/dev/")
        res = run_trial(plant, constant_controller(), steps=6, log_dir=tmp_path, trial="t0")
        assert res.rows == 7 and rig.boards[1].core.set_log[-1] == 300
        plant.close()
        assert rig.all_safe
    finally:
        rig.close()


def test_a_pty_board_unplugged_mid_trial_is_a_lost_link_and_its_watchdog_stops_it(fingers, tmp_path):
    from koopjax.hardware.emulators.rig import EmulatedRig

    rig = EmulatedRig(fingers, transport="pty", time_scale=10.0, natnet_rate=100.0, clock=SimulatedClock())
    try:
        plant = rig.make_plant(watchdog_ms=400, reply_timeout=REPLY_TIMEOUT)

        def progress(k, obs):
            if k == 3:
                rig.boards[1].unplug()

        err = _abort(plant, constant_controller(), tmp_path, progress=progress)
        assert "board 2" in str(err) and ("lost" in str(err) or "no reply" in str(err))
        assert _rows(tmp_path).num_samples == err.result.rows == 5
        rig.clock.sleep(0.5)
        assert wait_until(lambda: rig.boards[1].core.watchdog_trips == 1)
        assert rig.all_safe
        with pytest.raises(HardwareError, match="cannot be plugged back in"):
            rig.boards[1].replug()
        plant.close()
    finally:
        rig.close()


def test_ticker_counts_misses_and_reanchors():
    now = [0.0]
    slept = []
    t = Ticker(0.5, clock=lambda: now[0], sleep=lambda s: (slept.append(s), now.__setitem__(0, now[0] + s)))
    now[0] = 0.1
    assert t.wait() == (pytest.approx(0.5), False) and slept[-1] == pytest.approx(0.4)
    now[0] = 1.3  # tick 2 was due at 1.0
    assert t.wait() == (pytest.approx(1.3), True) and t.misses == 1 and t.worst_late == pytest.approx(0.3)
    now[0] = 1.4
    assert t.wait() == (pytest.approx(1.8), False)  # next tick one period after the late one
    assert now[0] == pytest.approx(1.8)


def test_a_wrong_tip_or_plate_id_is_refused_before_any_pump_starts(rig, plant):
    from koopjax.errors import HardwareError
    from koopjax.hardware.emulators.rig import OBJECT_BODY_ID, PLATE_BODY_ID
    from koopjax.hardware.natnet import TipTracker

    good = rig.tip_ids()
    plant.tracker = TipTracker([good[0], 99999, good[2]], plate_body_id=PLATE_BODY_ID, object_body_id=OBJECT_BODY_ID)
    with pytest.raises(HardwareError, match=r"pre-flight \(no pump started\): tip 2: labeled marker id 99999"):
        plant.reset()
    assert rig.all_safe and not any(b.core.armed for b in rig.boards)
    plant.tracker = TipTracker(good, plate_body_id=42, object_body_id=OBJECT_BODY_ID)
    with pytest.raises(HardwareError, match=r"plate rigid body id 42 is not in the stream \(bodies seen: \["):
        plant.reset()
    plant.tracker = TipTracker(good, plate_body_id=PLATE_BODY_ID, object_body_id=77)
    with pytest.warns(RuntimeWarning, match="object rigid body id 77"):
        plant.reset(object_id=3)                        # the lift is then judged by eye; the run may go on
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        plant.reset()                                   # no object (an unloaded set): nothing to look for


def test_a_pre_flight_fault_is_in_the_shell_log_and_the_message_says_nothing_was_logged(rig, plant, tmp_path):
    from koopjax.hardware.emulators.rig import OBJECT_BODY_ID, PLATE_BODY_ID
    from koopjax.hardware.natnet import TipTracker

    good = rig.tip_ids()
    plant.tracker = TipTracker([good[0], 99999, good[2]], plate_body_id=PLATE_BODY_ID, object_body_id=OBJECT_BODY_ID)
    with pytest.raises(RunAborted, match=r"no sample was logged \(the fault came before the first\); the fault is in "
                                         r".*shell/t0\.jsonl") as info:
        run_trial(plant, constant_controller(), steps=3, log_dir=tmp_path, trial="t0")
    assert info.value.result.rows == 0 and not (tmp_path / "t0.csv").exists()
    records = [json.loads(line) for line in (tmp_path / "shell" / "t0.jsonl").read_text().splitlines()]
    fault = records[-1]
    assert "labeled marker id 99999" in fault["fault"] and fault["phase"] == "reset" and fault["rows"] == 0
    assert abs(fault["wall_s"] - time.time()) < 60


def test_each_trial_s_driver_counters_are_its_own(plant, tmp_path):
    for trial in ("t0", "t1"):
        run_trial(plant, constant_controller(), steps=3, log_dir=tmp_path, trial=trial)
    counts = []
    for trial in ("t0", "t1"):
        records = [json.loads(line) for line in (tmp_path / "shell" / f"{trial}.jsonl").read_text().splitlines()]
        counts.append({b: c["commands"] for b, c in records[-1]["driver"].items()})
    total = {b: c["commands"] for b, c in plant.driver_stats().items()}
    # The boards' counters span both trials; each log holds its own share of them.
    assert all(counts[0][b] > 0 and counts[1][b] > 0 for b in total)
    assert all(counts[0][b] + counts[1][b] <= total[b] for b in total)
    assert all(counts[1][b] < total[b] for b in total)


def test_an_unconfirmed_stop_after_a_normal_trial_is_logged_and_raised(rig, plant, tmp_path, monkeypatch):
    real = plant.safe_stop
    monkeypatch.setattr(plant, "safe_stop", lambda: real() + ["board 2 (finger 2): STOP not confirmed"])
    with pytest.raises(RunAborted, match=r"trial t0 ended, but STOP NOT CONFIRMED on: board 2") as info:
        run_trial(plant, constant_controller(), steps=3, log_dir=tmp_path, trial="t0")
    assert info.value.result.fault is None and info.value.result.rows == 4
    records = [json.loads(line) for line in (tmp_path / "shell" / "t0.jsonl").read_text().splitlines()]
    assert records[-1] == {"unconfirmed_stops": ["board 2 (finger 2): STOP not confirmed"]}


def _after_pre_grasp(rig, monkeypatch, then=None):
    """Records the newest frame the mocap emulator had sent when each pre-grasp move ended
    (and runs ``then()`` there); returns that list."""
    sent = []
    move = rig.arm.pre_grasp

    def pre_grasp():
        move()
        sent.append(rig.natnet.last_sent)
        if then is not None:
            then()

    monkeypatch.setattr(rig.arm, "pre_grasp", pre_grasp)
    return sent


def test_the_first_sample_of_a_trial_is_a_frame_taken_after_the_pre_grasp_move(rig, plant, tmp_path,
                                                                                 fingers, monkeypatch):
    sent = _after_pre_grasp(rig, monkeypatch)
    rest = fingers.tips()                              # the fingers at rest, as the pre-grasp leaves them
    for trial in ("t0", "t1"):
        run_trial(plant, constant_controller((0.33, 0.33)), steps=6, log_dir=tmp_path, trial=trial)
    ds = read_dataset(tmp_path)
    t0, t1 = ds.trial("t0"), ds.trial("t1")
    assert len(sent) == 2
    # trial t1 starts at rest, not from trial t0's last (bent) sample
    assert np.nanmax(np.abs(t0.X[-1] - rest)) > 5.0
    np.testing.assert_allclose(t1.X[0], rest, atol=1e-3)
    np.testing.assert_allclose(t0.X[0], rest, atol=1e-3)
    obs = plant.reset()
    assert obs.info["frame"] > sent[-1] and obs.info["arm"] == "pre_grasp"
    np.testing.assert_allclose(obs.tips, rest, atol=1e-3)


@pytest.mark.parametrize("frame_timeout_s, cause", [
    (1.0, r"mocap stream stalled: no NatNet frame .* \(limit 0\.25 s\)"),   # the client's stall limit first
    (0.05, r"none in 0\.05\d* s \(limit frame_timeout_s = 0\.05 s\); the stream stalled")])
def test_a_stream_that_stalls_after_the_pre_grasp_move_is_a_named_fault_before_any_pump(
        rig, plant, monkeypatch, frame_timeout_s, cause):
    sent = _after_pre_grasp(rig, monkeypatch, then=rig.natnet.stall)
    plant.frame_timeout_s = frame_timeout_s
    t0 = rig.clock.now()
    with pytest.raises(HardwareError) as info:
        plant.reset()
    assert type(info.value) is HardwareError, type(info.value)
    assert re.match(rf"mocap: no frame after the pre-grasp move, before the trial's first sample \(the newest, "
                    rf"frame {sent[0]}, came before the move and settle ended\): {cause}", str(info.value)), \
        str(info.value)
    assert rig.clock.now() - t0 < min(frame_timeout_s, 0.25) + 0.05   # the shorter limit ended the wait
    assert rig.all_safe and not any(b.core.armed for b in rig.boards)


class _BlockingArm:
    """The Interbotix arm's interface: blocking moves, no ``phase`` and no ``start_lift``. The lift
    lasts until ``release`` is set (the plant steps in the meantime, from its own thread)."""

    def __init__(self, arm, release):
        self.arm, self.release = arm, release

    def pre_grasp(self):
        self.arm.pre_grasp()

    def lift(self, height_mm):
        assert self.release.wait(WAIT_S)
        self.arm.lift(height_mm)

    def lower(self, height_mm):
        self.arm.lower(height_mm)

    def close(self):
        pass


def test_samples_taken_while_a_blocking_arm_moves_say_so(rig, plant, tmp_path):
    import threading

    release = threading.Event()
    plant.arm = _BlockingArm(rig.arm, release)
    seen = []

    def record(phase, obs):
        seen.append((phase, obs.info["arm"]))
        if phase == "lift" and len(seen) == 2:
            release.set()                              # the arm arrives after two lift samples

    assert plant.reset(object_id=1).info["arm"] == "pre_grasp"  # an arm without a phase of its own
    for _ in range(4):
        assert plant.step([0.33, 0.33]).info["arm"] == "pre_grasp"
    plant.lift_test(np.array([0.33, 0.33]), hold_s=0.1, record=record)
    lifting = [where for phase, where in seen if phase == "lift"]
    assert len(lifting) >= 2 and set(lifting) == {"lifting"}
    assert {where for phase, where in seen if phase in ("settle", "hold")} == {"lifted"}
    assert {where for phase, where in seen if phase == "lower"} <= {"lowering"}
    assert plant.arm_phase == "lowered" and rig.arm.phase == "lowered"
    plant.safe_stop()
    assert rig.all_safe
