"""The firmware's two test back ends behind one interface: the sketch compiled for the host
against ``firmware/host_shim`` (g++), and the AVR build run in simavr (``firmware/sim``).

Both give ``path`` (a pty for the real driver), ``state`` (the latest pump/valve report,
``{"pump": PWM, "vacuum": PWM, "valve": MODE}``, strings), ``safe``, ``wait_safe()`` and
``close()``. The AVR back end also has ``avr`` (:class:`koopjax.hardware.emulators.avr.AvrBoard`).
"""

import os
import pathlib
import shutil
import subprocess
import threading
import time
import tty

import pytest

from koopjax.hardware.emulators import avr as avr_backend

ROOT = pathlib.Path(__file__).resolve().parents[2]
FIRMWARE = ROOT / "firmware"
SKETCH = FIRMWARE / "koopjax_pa" / "koopjax_pa.ino"
BACKENDS = ("host", "avr")


def require_avr_tools() -> None:
    """Skips (locally) or fails (``CI`` set) when the AVR toolchain or simavr is missing."""
    missing = avr_backend.missing_tools()
    if missing:
        msg = f"the AVR firmware tests need {', '.join(missing)}: {avr_backend.INSTALL_HINT}"
        if os.environ.get("CI"):
            pytest.fail(msg + " (CI is set: these tests must run, never skip)", pytrace=False)
        pytest.skip(msg)


def build_host(out: pathlib.Path, sketch: pathlib.Path = SKETCH) -> subprocess.CompletedProcess:
    """Compiles ``sketch`` natively against the host shim (``-Werror``) into ``out``."""
    return subprocess.run(["g++", "-O1", "-Wall", "-Werror", "-I", str(FIRMWARE / "host_shim"), "-include", "Arduino.h",
                           "-x", "c++", str(sketch), "-x", "none", str(FIRMWARE / "host_shim/main.cpp"), "-o", str(out)],
                          capture_output=True, text=True)


def build_avr(tmp: pathlib.Path) -> avr_backend.AvrBuild:
    require_avr_tools()
    return avr_backend.build_firmware(FIRMWARE, tmp)


class HostBoard:
    """The host build on a pty; ``state`` is its latest pump/valve report (stderr)."""

    def __init__(self, binary, board_id=1, raw=560):
        master, slave = os.openpty()
        tty.setraw(slave)
        self.path, self._slave = os.ttyname(slave), slave
        env = dict(os.environ, KJPA_EEPROM_ID=str(board_id), KJPA_RAW=str(raw))
        self.proc = subprocess.Popen([str(binary)], stdin=master, stdout=master, stderr=subprocess.PIPE, env=env)
        os.close(master)
        self.state = {}
        self.faults = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        for line in self.proc.stderr:
            words = line.decode().split()
            if words and words[0] == "STATE":
                self.state = dict(w.split("=") for w in words[1:])
            elif words and words[0] == "SHIM":
                self.faults.append(line.decode().strip())

    @property
    def safe(self):
        return self.state.get("pump") == "0" and self.state.get("vacuum") == "0" and self.state.get("valve") == "VENT"

    def wait_safe(self, timeout=1.0):
        deadline = time.monotonic() + timeout
        while not self.safe and time.monotonic() < deadline:
            time.sleep(0.005)
        return self.safe

    def close(self):
        self.proc.kill()
        self.proc.wait()
        self.proc.stderr.close()
        os.close(self._slave)


class SimBoard:
    """The AVR build in simavr; ``state`` comes from the simulated MCU's pins."""

    def __init__(self, build, board_id=1, raw=560):
        self.avr = avr_backend.AvrBoard(board_id, build=build, adc_counts=raw)
        self.path = self.avr.url

    @property
    def state(self):
        p = self.avr.pins
        return {"pump": str(p.pump), "vacuum": str(p.vacuum), "valve": p.valve}

    @property
    def safe(self):
        return self.avr.pins.safe

    def wait_safe(self, timeout=1.0):
        return self.avr.wait_for(lambda b: b.pins.safe, timeout)

    def close(self):
        self.avr.close()


@pytest.fixture(scope="session")
def host_binary(tmp_path_factory):
    if shutil.which("g++") is None:
        pytest.skip("needs g++ to build the sketch natively")
    out = tmp_path_factory.mktemp("fw_host") / "kjpa_host"
    proc = build_host(out)
    assert proc.returncode == 0, proc.stderr
    return out


@pytest.fixture(scope="session")
def avr_build(tmp_path_factory):
    return build_avr(tmp_path_factory.mktemp("fw_avr"))


def make_board(request, backend, board_id=2, raw=560):
    """A fresh board of ``backend`` ("host" or "avr") from the session's build."""
    if backend == "host":
        return HostBoard(request.getfixturevalue("host_binary"), board_id=board_id, raw=raw)
    return SimBoard(request.getfixturevalue("avr_build"), board_id=board_id, raw=raw)
