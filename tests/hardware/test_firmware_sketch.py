"""The Arduino sketch itself behind a pty, driven by the real host driver, on both back ends:

* ``host``: compiled natively against a tiny Arduino shim (``firmware/host_shim``), which
  reports pump PWM and valve state on stderr;
* ``avr``: the ATmega328P build (``firmware/Makefile``) in simavr (``firmware/sim``), whose
  harness reports the simulated MCU's pump PWM and valve pins.

Every fault test checks "pumps off and vented" on the board side (shim report or pins).
"""

import os
import subprocess
import time

import pytest

from hw_fakes import REPLY_TIMEOUT, WAIT_S, wait_until
from firmware_boards import BACKENDS, SKETCH, avr_build, build_host, host_binary, make_board  # noqa: F401
from koopjax.errors import HardwareError
from koopjax.hardware import protocol as P
from koopjax.hardware.programmable_air import ProgrammableAirBoard

ATM_RAW, KPA_PER_COUNT = 508, 0.122  # the sketch's calibration (koopjax_pa.ino)


@pytest.fixture(params=BACKENDS)
def board(request):
    b = make_board(request, request.param, board_id=2, raw=560)
    yield b
    b.close()


def _open(board, board_id=2, **kw):
    # The firmware runs in real time here (its own millis()), so a watchdog that is not what a
    # test is about gets the protocol's longest limit: a test process starved for a second on a
    # loaded machine must not trip it.
    kw.setdefault("watchdog_ms", 5000)
    return ProgrammableAirBoard(board.path, board_id, duty_min=0.2, duty_max=0.35, boot_timeout=0.5,
                                reply_timeout=REPLY_TIMEOUT, **kw)


def _wait_state(board, want):
    wait_until(lambda: board.state == want)
    return board.state


def test_sketch_handshake_set_and_stop(board):
    host = _open(board, watchdog_ms=4000)
    assert host.firmware_version == "0.1.0"
    host.arm()
    kpa = host.set_duty(0.30)
    assert kpa == pytest.approx((560 - ATM_RAW) * KPA_PER_COUNT, abs=0.06)  # sensor 1 is the one read
    assert _wait_state(board, {"pump": str(300 * 255 // 1000), "vacuum": "0", "valve": "BLOW"}) == \
        {"pump": str(300 * 255 // 1000), "vacuum": "0", "valve": "BLOW"}
    host.stop()
    assert board.wait_safe()
    host.close()


def test_sketch_refuses_wrong_identity(board):
    with pytest.raises(HardwareError, match="answered board id 2, expected 1"):
        _open(board, board_id=1)
    assert board.wait_safe()


def test_sketch_rejects_out_of_window_and_unarmed_set(board):
    host = _open(board)
    for words, code in [(("SET", 300), "NOT_ARMED"), (("LIMIT", 100, 700), "RANGE"), (("FLY",), "UNKNOWN"),
                        (("SET",), "BAD_ARG")]:
        host.send(*words)
        line = host._readline(time.monotonic() + WAIT_S)
        assert P.parse_reply(line).fields[1] == code, (words, line)
    host.arm()
    for pm in (199, 351, 600):
        host.send("SET", pm)  # bypass the host clamp: the firmware must refuse on its own
        assert P.parse_reply(host._readline(time.monotonic() + WAIT_S)).fields[1] == "RANGE"
    time.sleep(0.05)
    assert board.state.get("pump") == "0"
    host.close()


def test_sketch_garbage_overlong_and_bad_checksum_stop(board):
    host = _open(board)
    host.arm()
    host.set_duty(0.3)
    os.write(host._port.fileno(), b"\x00\xffnoise\n" + b"A" * 100 + b"\n")
    lines = [P.parse_reply(host._readline(time.monotonic() + WAIT_S)) for _ in range(2)]
    assert [r.fields[1] for r in lines] == ["CHECKSUM", "TOO_LONG"]
    assert host.set_duty(0.25) is not None  # still alive after the noise
    os.write(host._port.fileno(), b"7 STOP*00\n")  # wrong checksum, still honoured
    assert P.parse_reply(host._readline(time.monotonic() + WAIT_S)).fields[1] == "CHECKSUM"
    assert board.wait_safe()
    host.close()


def test_sketch_watchdog_vents_when_the_host_goes_silent(board):
    host = _open(board, watchdog_ms=200)
    host.arm()
    host.set_duty(0.3)
    assert wait_until(lambda: board.state.get("valve") == "BLOW")  # pumping, then silence
    assert board.wait_safe(WAIT_S)
    line = host._readline(time.monotonic() + WAIT_S)
    assert P.parse_reply(line) == P.Reply(0, "EVT", ("WDOG",))
    host.close()


def _with_sensor(tmp_path, number):
    text = SKETCH.read_text()
    assert "#define PRESSURE_SENSOR 1\n" in text
    bad = tmp_path / "koopjax_pa.ino"
    bad.write_text(text.replace("#define PRESSURE_SENSOR 1\n", f"#define PRESSURE_SENSOR {number}\n"))
    return bad


@pytest.mark.parametrize("number", [0, 4])
def test_host_build_refuses_a_sensor_number_the_library_lacks(tmp_path, number):
    proc = build_host(tmp_path / "bad", _with_sensor(tmp_path, number))
    assert proc.returncode != 0 and "numbers its pressure sensors 1..3" in proc.stderr


def test_host_shim_aborts_on_a_run_time_bad_sensor_number(tmp_path):
    prog = tmp_path / "probe.ino"
    prog.write_text('#include "programmable_air.h"\nvolatile int n = 0;\nvoid setup() { readPressure(n, 1); }\n'
                    "void loop() {}\n")
    assert build_host(tmp_path / "probe", prog).returncode == 0
    proc = subprocess.run([str(tmp_path / "probe")], capture_output=True, text=True, timeout=10)
    assert proc.returncode != 0 and "readPressure(0): no such sensor" in proc.stderr
