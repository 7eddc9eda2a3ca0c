"""The Arduino sketch itself, compiled natively against a tiny Arduino shim, behind a pty.

The host driver talks to the real firmware code; the shim reports pump PWM and valve state
on stderr, which is how these tests check "pumps off and vented" on the board side.
"""

import os
import pathlib
import shutil
import subprocess
import threading
import time
import tty

import pytest

from hw_fakes import REPLY_TIMEOUT, WAIT_S, wait_until
from koopjax.errors import HardwareError
from koopjax.hardware import protocol as P
from koopjax.hardware.programmable_air import ProgrammableAirBoard

ROOT = pathlib.Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.skipif(shutil.which("g++") is None, reason="needs g++ to build the sketch natively")


@pytest.fixture(scope="module")
def firmware_binary(tmp_path_factory):
    out = tmp_path_factory.mktemp("fw") / "kjpa_host"
    subprocess.run(["g++", "-O1", "-Wall", "-Werror", "-I", str(ROOT / "firmware/host_shim"), "-include", "Arduino.h",
                    "-x", "c++", str(ROOT / "firmware/koopjax_pa/koopjax_pa.ino"), "-x", "none",
                    str(ROOT / "firmware/host_shim/main.cpp"), "-o", str(out)], check=True, capture_output=True)
    return out


class Board:
    """The compiled sketch on a pty; ``state`` is its latest pump/valve report."""

    def __init__(self, binary, board_id=1, raw=560):
        master, slave = os.openpty()
        tty.setraw(slave)
        self.path, self._slave = os.ttyname(slave), slave
        env = dict(os.environ, KJPA_EEPROM_ID=str(board_id), KJPA_RAW=str(raw))
        self.proc = subprocess.Popen([str(binary)], stdin=master, stdout=master, stderr=subprocess.PIPE, env=env)
        os.close(master)
        self.state = {}
        self.history = []  # every state reported, in order
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        for line in self.proc.stderr:
            words = line.decode().split()
            if words and words[0] == "STATE":
                self.state = dict(w.split("=") for w in words[1:])
                self.history.append(self.state)

    @property
    def safe(self):
        return self.state.get("pump") == "0" and self.state.get("vacuum") == "0" and self.state.get("valve") == "VENT"

    def close(self):
        self.proc.kill()
        self.proc.wait()
        os.close(self._slave)


@pytest.fixture
def board(firmware_binary):
    b = Board(firmware_binary, board_id=2)
    yield b
    b.close()


def _open(board, board_id=2, **kw):
    return ProgrammableAirBoard(board.path, board_id, duty_min=0.2, duty_max=0.35, boot_timeout=0.3,
                                reply_timeout=REPLY_TIMEOUT, **kw)


def test_sketch_handshake_set_and_stop(board):
    host = _open(board, watchdog_ms=800)
    assert host.firmware_version == "0.1.0"
    host.arm()
    kpa = host.set_duty(0.30)
    assert kpa == pytest.approx((560 - 508) * 0.122, abs=0.06)
    assert wait_until(lambda: board.state == {"pump": str(300 * 255 // 1000), "vacuum": "0", "valve": "BLOW"})
    host.stop()
    assert wait_until(lambda: board.safe)
    host.close()


def test_sketch_refuses_wrong_identity(board):
    with pytest.raises(HardwareError, match="answered board id 2, expected 1"):
        _open(board, board_id=1)


def test_sketch_rejects_out_of_window_and_unarmed_set(board):
    host = _open(board)
    for words, code in [(("SET", 300), "NOT_ARMED"), (("LIMIT", 100, 700), "RANGE"), (("FLY",), "UNKNOWN"),
                        (("SET",), "BAD_ARG")]:
        host.send(*words)
        line = host._readline(time.monotonic() + WAIT_S)
        assert P.parse_reply(line).fields[1] == code, (words, line)
    host.arm()
    for pm in (199, 351, 600):
        seq = host.send("SET", pm)  # bypass the host clamp: the firmware must refuse on its own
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
    assert wait_until(lambda: board.state.get("valve") == "BLOW")
    os.write(host._port.fileno(), b"7 STOP*00\n")  # wrong checksum, still honoured
    assert P.parse_reply(host._readline(time.monotonic() + WAIT_S)).fields[1] == "CHECKSUM"
    assert wait_until(lambda: board.safe)
    host.close()


def test_sketch_watchdog_vents_when_the_host_goes_silent(board):
    host = _open(board, watchdog_ms=200)
    host.arm()
    host.set_duty(0.3)
    assert wait_until(lambda: any(st.get("valve") == "BLOW" for st in board.history) and board.safe)
    line = host._readline(time.monotonic() + WAIT_S)
    assert P.parse_reply(line) == P.Reply(0, "EVT", ("WDOG",))
    host.close()
