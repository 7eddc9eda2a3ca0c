"""The host driver against the firmware emulator over socket:// and a pty.

The emulated boards' watchdogs run on a :class:`SimulatedClock` that moves only when a test
moves it: a loaded machine can delay a command by seconds without tripping a watchdog, and the
watchdog tests trip it by advancing the clock past the limit, not by waiting for real time.
Replies still travel over real sockets and ptys, so their timeouts are wall-clock and generous.
"""

import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hw_fakes import REPLY_TIMEOUT, wait_until
from koopjax.errors import HardwareError, SafetyError
from koopjax.hardware.clock import SimulatedClock
from koopjax.hardware import protocol as P
from koopjax.hardware.emulators.firmware import FirmwareEmulator
from koopjax.hardware.programmable_air import PneumaticBank, ProgrammableAirBoard

LO, HI = 0.20, 0.35


def _board(emu, board_id, **kw):
    kw.setdefault("reply_timeout", REPLY_TIMEOUT)
    return ProgrammableAirBoard(emu.url, board_id, duty_min=LO, duty_max=HI, boot_timeout=0.5, **kw)


def _emulator(board_id, **kw):
    """A board whose watchdog reads its own simulated clock (``emu.sim_clock``), standing still."""
    clock = SimulatedClock()
    e = FirmwareEmulator(board_id, clock=clock.now, **kw)
    e.sim_clock = clock
    return e


@pytest.fixture(params=["socket", "pty"])
def emu(request):
    e = _emulator(1, transport=request.param)
    yield e
    e.close()


def test_handshake_sets_limits_and_watchdog(emu):
    b = _board(emu, 1, watchdog_ms=700)
    assert b.firmware_version == "0.1.0"
    assert (emu.core.lo_pm, emu.core.hi_pm, emu.core.wdog_ms) == (200, 350, 700)
    b.arm()
    emu.core.pressure_kpa = 7.25
    assert b.set_duty(0.3) == pytest.approx(7.2, abs=0.051)
    assert emu.core.duty == 0.3 and emu.core.valve == "BLOW"
    b.stop()
    assert emu.core.is_safe
    b.close()


def test_valve_modes(emu):
    b = _board(emu, 1)
    with pytest.raises(HardwareError, match="NOT_ARMED"):
        b.set_valve("BLOW")
    b.set_valve("VENT")  # venting is always allowed
    b.arm()
    for mode in ("SUCK", "HOLD", "BLOW"):
        b.set_valve(mode)
        assert emu.core.valve == mode
    with pytest.raises(HardwareError, match="not one of"):
        b.set_valve("OPEN")
    b.stop()
    assert emu.core.is_safe
    b.close()


def test_wrong_identity_is_refused_with_advice(emu):
    with pytest.raises(HardwareError, match=r"wrong board identity: .* answered board id 1, expected 2.*swap"):
        _board(emu, 2)
    assert emu.core.is_safe and emu.core.set_log == []


def test_garbage_and_partial_lines_are_survived(emu):
    b = _board(emu, 1)
    b.arm()
    emu.garbage_every, emu.partial_every = 2, 3
    for _ in range(10):
        b.set_duty(0.25)
    assert b.stats["garbage"] > 0 and b.stats["retries"] > 0
    assert emu.core.set_log[-1] == 250
    emu.garbage_every = emu.partial_every = 0
    b.stop()
    assert emu.core.is_safe
    b.close()


def test_reply_that_never_comes_is_a_clear_error_and_watchdog_vents(emu):
    b = _board(emu, 1, watchdog_ms=200, reply_timeout=0.1)
    b.arm()
    b.set_duty(0.3)
    emu.mute = True
    t0 = time.monotonic()
    with pytest.raises(HardwareError, match=r"no reply to SET within 0.100 s .*after 3 attempts"):
        b.set_duty(0.3)
    assert time.monotonic() - t0 < 3.0  # gave up after its 3 x 0.1 s, not hung (slack for load)
    emu.sim_clock.advance(0.199)
    time.sleep(0.05)  # give the board's thread turns: inside the limit nothing may happen
    assert emu.core.armed and emu.core.watchdog_trips == 0
    emu.sim_clock.advance(0.002)  # the host is silent past 200 ms: the firmware watchdog must act
    assert wait_until(lambda: emu.core.is_safe)
    assert emu.core.watchdog_trips == 1
    b.close()


def test_unplug_then_reconnect():
    emu = _emulator(2)
    try:
        b = _board(emu, 2, watchdog_ms=200)
        b.arm()
        b.set_duty(0.3)
        emu.unplug()
        with pytest.raises(HardwareError, match="lost|no reply"):
            for _ in range(5):
                b.set_duty(0.3)
        assert emu.core.armed  # unplugged, but its watchdog has not run out yet (no time passed)
        emu.sim_clock.advance(0.201)
        assert wait_until(lambda: emu.core.is_safe)  # watchdog on the board side
        emu.replug()
        b.reconnect()
        assert emu.connections == 2 and b.read_pressure() == 0.0
        b.close()
    finally:
        emu.close()


def test_stale_replies_are_dropped():
    emu = _emulator(1)
    try:
        b = _board(emu, 1)
        seq = b.send("PING")       # never read: its reply is stale for the next command
        assert b.command("READ").seq == seq + 1
        assert b.stats["stale"] == 1
        b.close()
    finally:
        emu.close()


def test_a_timeout_after_only_late_replies_says_the_board_is_slow():
    """Replies that belong to earlier commands are not "nothing": a board slower than
    ``reply_timeout`` shows up as late replies, and the message says so."""
    emu = _emulator(1)
    try:
        b = _board(emu, 1)
        sent = emu._replies
        b.send("PING"), b.send("PING")    # answered, but read only while waiting for the next one
        assert wait_until(lambda: emu._replies >= sent + 2)
        emu.mute = True
        seq = b.send("READ")
        with pytest.raises(HardwareError, match=r"received only 2 late replies to earlier commands: the board "
                                                r"answers slower than reply_timeout"):
            b.receive(seq, "READ")
        b.close()
    finally:
        emu.close()


@pytest.fixture(scope="module")
def bank_pair():
    e1, e2 = _emulator(1), _emulator(2)  # standing clocks: a slow example cannot trip a watchdog
    bank = PneumaticBank([_board(e1, 1), _board(e2, 2)], (0, 1), LO, HI)
    bank.arm()
    yield bank, e1, e2
    bank.close()
    e1.close()
    e2.close()


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(u=st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=2, max_size=2))
def test_no_out_of_range_duty_ever_reaches_the_wire(bank_pair, u):
    bank, e1, e2 = bank_pair
    n1 = len(e1.core.wire_log)
    if not np.all(np.isfinite(u)):
        with pytest.raises(SafetyError, match="not finite"):
            bank.apply(u)
        assert len(e1.core.wire_log) == n1  # nothing was sent at all
    else:
        duty, _ = bank.apply(u)
        np.testing.assert_allclose(duty, np.clip(u, LO, HI), atol=1e-3)
    for emu in (e1, e2):
        for line in emu.core.wire_log:
            cmd, err = P.parse_command(line)
            assert err is None
            if cmd.verb == "SET":
                assert 200 <= int(cmd.args[0]) <= 350, line


def test_bank_maps_inputs_to_boards(bank_pair):
    bank, e1, e2 = bank_pair
    bank.apply([0.21, 0.34])
    assert (e1.core.set_log[-1], e2.core.set_log[-1]) == (210, 340)
    assert bank.safe_stop() == []
    assert e1.core.is_safe and e2.core.is_safe
    bank.arm()


@pytest.fixture
def fresh_pair():
    """An armed two-board bank of its own, for the tests that leave a board reset or muted."""
    e1, e2 = _emulator(1), _emulator(2)
    bank = PneumaticBank([_board(e1, 1), _board(e2, 2)], (0, 1), LO, HI)
    bank.arm()
    yield bank, e1, e2
    bank.close()
    e1.close()
    e2.close()


def test_a_reset_whose_boot_line_is_lost_stops_the_run_by_name(fresh_pair):
    """The board answers NOT_ARMED to SET: its pump is off even though no BOOT event arrived."""
    bank, e1, e2 = fresh_pair
    duty, pressures = bank.apply([0.3, 0.3])
    assert np.all(np.isfinite(pressures))
    e1.core.boot()                                  # reset; its BOOT line never reaches the host
    with pytest.raises(SafetyError, match="board 1: the board is no longer armed: it answered NOT_ARMED"):
        bank.apply([0.3, 0.3])
    assert bank.safe_stop() == []
    assert e1.core.is_safe and e2.core.is_safe


def test_safe_stop_sends_every_stop_before_waiting_on_a_silent_board(fresh_pair):
    import threading

    bank, e1, e2 = fresh_pair
    bank.apply([0.3, 0.3])
    e1.mute = True                                  # board 1 obeys but never answers
    t0 = time.monotonic()
    done = {}
    thread = threading.Thread(target=lambda: done.setdefault("problems", bank.safe_stop()))
    thread.start()
    assert wait_until(lambda: e2.core.is_safe)
    board2_stopped = time.monotonic() - t0
    thread.join()
    total = time.monotonic() - t0
    # Board 1's STOP is retried for (1 + retries) reply timeouts; board 2 stopped at once.
    assert board2_stopped < REPLY_TIMEOUT < total
    assert len(done["problems"]) == 1 and done["problems"][0].startswith("board 1: STOP not confirmed")
    assert e1.core.is_safe                          # it obeyed the STOP it could not confirm
