"""The koopjax_pa firmware itself, built for the ATmega328P and run in simavr, behind a pty.

Not jittable: builds with ``make`` and runs the simavr harness ``kjpa_sim`` as a subprocess.

This is the firmware back end that runs *the binary that is flashed*: ``firmware/Makefile``
builds ``koopjax_pa.elf`` for the Nano from Debian packages, and ``firmware/sim/kjpa_sim``
(a separate GPL-3 test tool that links simavr; nothing of it is imported here) runs it on a
simulated ATmega328P, paced to wall time, its UART on a pseudo-terminal. The host driver
opens :attr:`AvrBoard.url` like a USB-serial port; opening it resets the MCU (the Nano's DTR
reset). The board's pins are reported by the harness as they change; :class:`AvrBoard` keeps
them, so tests and the emulated rig read pump PWM and valve state from the pins, not from
what the firmware says.

Needs the checkout's ``firmware/`` directory and the Debian packages that
``firmware/ci_setup.sh`` installs.
"""

from __future__ import annotations

import os
import pathlib
import re
import shutil
import subprocess
import tempfile
import threading
import time
from typing import NamedTuple

from koopjax.errors import ConfigError, HardwareError

F_CPU = 16_000_000  # simulated CPU cycles per second
PRESSURE_CHANNEL = 3  # ADC channel of the board's own sensor (A3, library sensor 1)
PACKAGES = ("gcc-avr", "avr-libc", "arduino-core-avr", "simavr", "libsimavr-dev", "libelf-dev", "make")
INSTALL_HINT = ("install them with `sudo bash firmware/ci_setup.sh` (Debian: apt-get install "
                + " ".join(PACKAGES) + ")")


class AvrBuild(NamedTuple):
    """What :func:`build_firmware` produced.

    Attributes:
      elf: the firmware, ``koopjax_pa.elf`` (what ``avrdude`` would flash, as HEX beside it).
      sim: the harness executable.
      atm_raw: the sketch's ADC counts at atmospheric pressure (``ATM_RAW``).
      kpa_per_count: the sketch's sensor slope, kPa per ADC count (``KPA_PER_COUNT``).
      size_report: the build's flash/SRAM line (``avr-size``).
    """

    elf: pathlib.Path
    sim: pathlib.Path
    atm_raw: int
    kpa_per_count: float
    size_report: str


def missing_tools() -> list[str]:
    """The programs the AVR back end needs that are not on ``PATH`` (plus simavr's header)."""
    missing = [tool for tool in ("make", "cc", "avr-gcc", "avr-g++", "avr-size", "avr-objcopy")
               if shutil.which(tool) is None]
    if not pathlib.Path("/usr/share/arduino/hardware/arduino/avr/cores/arduino/Arduino.h").exists():
        missing.append("arduino-core-avr")
    if not pathlib.Path("/usr/include/simavr/sim_avr.h").exists():
        missing.append("libsimavr-dev")
    return missing


def find_firmware_dir(firmware_dir: str | os.PathLike | None = None) -> pathlib.Path:
    """The checkout's ``firmware/`` directory.

    Args:
      firmware_dir: explicit path; else ``$KOOPJAX_FIRMWARE_DIR``; else ``./firmware``.

    Raises:
      ConfigError: no ``Makefile`` and ``koopjax_pa/koopjax_pa.ino`` there.
    """
    path = pathlib.Path(firmware_dir or os.environ.get("KOOPJAX_FIRMWARE_DIR") or "firmware").resolve()
    if not (path / "Makefile").is_file() or not (path / "koopjax_pa" / "koopjax_pa.ino").is_file():
        raise ConfigError(f"firmware directory {str(path)!r} has no Makefile and koopjax_pa/koopjax_pa.ino; "
                          "run from the koopjax checkout or set emulator.firmware_dir (or "
                          "$KOOPJAX_FIRMWARE_DIR) to its firmware/ folder")
    return path


def _sketch_define(source: str, name: str, path: pathlib.Path) -> str:
    match = re.search(rf"^#define\s+{name}\s+([0-9.]+)f?\s*$", source, re.MULTILINE)
    if match is None:
        raise ConfigError(f"{path}: no '#define {name} <number>' (the AVR back end reads the sensor "
                          "calibration from the sketch)")
    return match.group(1)


def build_firmware(firmware_dir: str | os.PathLike | None = None,
                   build_dir: str | os.PathLike | None = None) -> AvrBuild:
    """Builds the ELF and the harness with ``make`` (incremental; a few seconds from clean).

    Args:
      firmware_dir: see :func:`find_firmware_dir`.
      build_dir: output folder (default ``<firmware_dir>/build``).

    Raises:
      ConfigError: the toolchain or simavr is not installed (with the install command), or
        the build failed (with make's output), e.g. over the flash or SRAM budget.
    """
    src = find_firmware_dir(firmware_dir)
    missing = missing_tools()
    if missing:
        raise ConfigError(f"the AVR firmware back end needs {', '.join(missing)}: {INSTALL_HINT}")
    out = pathlib.Path(build_dir).resolve() if build_dir is not None else src / "build"
    proc = subprocess.run(["make", "-s", "-C", str(src), f"BUILD={out}", "all", "sim"],
                          capture_output=True, text=True)
    if proc.returncode != 0:
        raise ConfigError(f"building the AVR firmware failed (make -C {src} all sim):\n{proc.stdout}{proc.stderr}")
    sketch = src / "koopjax_pa" / "koopjax_pa.ino"
    text = sketch.read_text()
    size = [line for line in proc.stdout.splitlines() if line.startswith("koopjax_pa (atmega328p)")]
    return AvrBuild(out / "avr" / "koopjax_pa.elf", out / "sim" / "kjpa_sim",
                    int(_sketch_define(text, "ATM_RAW", sketch)),
                    float(_sketch_define(text, "KPA_PER_COUNT", sketch)), size[-1] if size else "")


class PinState(NamedTuple):
    """The board's outputs as the harness saw them.

    Attributes:
      cycle: simulated CPU cycle of the change (16 per microsecond, counted from power-on).
      pump: pressure-pump PWM on D11, 0..255.
      vacuum: vacuum-pump PWM on D10, 0..255.
      valve: valve pins as a mode: BLOW, HOLD, VENT, SUCK, VENTQUICK or MIXED.
    """

    cycle: int
    pump: int
    vacuum: int
    valve: str

    @property
    def safe(self) -> bool:
        """Pumps off and vented."""
        return self.pump == 0 and self.vacuum == 0 and self.valve == "VENT"


class TxLine(NamedTuple):
    """A line the MCU wrote to its UART: first and last byte's cycles, and the text."""

    first: int
    end: int
    text: str


class _PinView:
    """``FirmwareCore``'s read side over the pins (what the emulated rig's physics uses)."""

    def __init__(self, board: "AvrBoard"):
        self._board = board

    @property
    def duty(self) -> float:
        """Pressure-pump duty on the pin, fraction (PWM / 255)."""
        return self._board.pins.pump / 255.0

    @property
    def valve(self) -> str:
        v = self._board.pins.valve
        return v if v in ("BLOW", "HOLD", "VENT", "SUCK") else "HOLD"

    @property
    def is_safe(self) -> bool:
        return self._board.pins.safe

    @property
    def pressure_kpa(self) -> float:
        return self._board.pressure_kpa

    @pressure_kpa.setter
    def pressure_kpa(self, kpa: float) -> None:
        self._board.set_pressure_kpa(kpa)


class AvrBoard:
    """One Programmable-Air board: the firmware ELF on a simulated ATmega328P.

    Not jittable: a subprocess and a reader thread.

    Args:
      board_id: id written to EEPROM at power-on (``None``: a blank board, which reports 0).
      build: from :func:`build_firmware` (built on first use when ``None``).
      adc_counts: the pressure sensor's ADC reading at start (default: atmosphere).
      reset_on_open: opening the pty resets the MCU, as a Nano's DTR line does.
      start_timeout: seconds to wait for the harness to come up.

    Attributes:
      url: the pty path to give the driver.
      core: the pins seen as ``FirmwareCore`` attributes (``duty``, ``valve``, ``is_safe``,
        writable ``pressure_kpa``), for :class:`~koopjax.hardware.emulators.rig.EmulatedRig`.
      pins: the latest :class:`PinState`; ``pin_log`` every one, in order.
      resets: ``(cycle, cause)`` per MCU reset (power, open, command, watchdog).
      tx: every :class:`TxLine`; ``rx``: the cycle each host line's ``\\n`` reached the UART.
      hangs: cycles at which :meth:`hang` took effect.

    Raises:
      HardwareError: the harness did not start.
    """

    def __init__(self, board_id: int | None, *, build: AvrBuild | None = None, adc_counts: int | None = None,
                 reset_on_open: bool = True, start_timeout: float = 10.0):
        self.build = build if build is not None else build_firmware()
        self.board_id = board_id
        self.pins = PinState(0, 0, 0, "HOLD")
        self.pin_log: list[PinState] = []
        self.resets: list[tuple[int, str]] = []
        self.tx: list[TxLine] = []
        self.rx: list[int] = []
        self.hangs: list[int] = []
        self.errors: list[str] = []
        self._replies: dict[str, list[str]] = {"EEPROM": [], "STATS": []}
        self._cond = threading.Condition()
        self._write_lock = threading.Lock()
        self.adc_counts = int(self.build.atm_raw if adc_counts is None else adc_counts)
        cmd = [str(self.build.sim), str(self.build.elf), "--adc", str(self.adc_counts)]
        if board_id is not None:
            cmd += ["--eeprom-id", str(int(board_id))]
        if not reset_on_open:
            cmd.append("--no-reset-on-open")
        self._stderr = tempfile.TemporaryFile()  # a file, not a pipe: nobody has to drain it
        self._proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self._stderr,
                                      text=True, bufsize=1)
        self.url = None
        deadline = time.monotonic() + start_timeout
        while self.url is None and time.monotonic() < deadline:
            line = self._proc.stdout.readline()
            if not line:
                break
            if line.startswith("PTY "):
                self.url = line.split()[1]
        if self.url is None:
            self._proc.kill()
            self._proc.wait()
            self._stderr.seek(0)
            err = self._stderr.read().decode(errors="replace")
            self._stderr.close()
            raise HardwareError(f"the simavr harness {self.build.sim} did not start: {err.strip()[:500]}")
        self.core = _PinView(self)
        self._reader = threading.Thread(target=self._read, name=f"kjpa-sim-{board_id}", daemon=True)
        self._reader.start()

    # -- reports ----------------------------------------------------------------------------
    def _read(self) -> None:
        for line in self._proc.stdout:
            words = line.split()
            if not words:
                continue
            kind, kv = words[0], dict(w.split("=", 1) for w in words[1:] if "=" in w)
            with self._cond:
                if kind == "STATE":
                    self.pins = PinState(int(kv["cycle"]), int(kv["pump"]), int(kv["vacuum"]), kv["valve"])
                    self.pin_log.append(self.pins)
                elif kind == "RESET":
                    self.resets.append((int(kv["cycle"]), kv["cause"]))
                elif kind == "TX":
                    self.tx.append(TxLine(int(kv["first"]), int(kv["end"]), line.split("line=", 1)[1].rstrip("\n")))
                elif kind == "RX":
                    self.rx.append(int(kv["cycle"]))
                elif kind == "HANG":
                    self.hangs.append(int(kv["cycle"]))
                elif kind in self._replies:
                    self._replies[kind].append(line.strip())
                elif kind in ("CRASH", "ERROR"):
                    self.errors.append(line.strip())
                self._cond.notify_all()

    def wait_for(self, predicate, timeout: float = 10.0) -> bool:
        """Waits until ``predicate(self)`` holds (re-checked on every report); its last value.

        ``timeout`` is wall seconds and generous: simavr runs in its own process, which a loaded
        machine can starve for a second or more; the bound is for a harness that is broken.
        """
        deadline = time.monotonic() + timeout
        with self._cond:
            while not predicate(self):
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return bool(predicate(self))
                self._cond.wait(remaining)
            return True

    def _send(self, line: str) -> None:
        with self._write_lock:
            try:
                self._proc.stdin.write(line + "\n")
                self._proc.stdin.flush()
            except (BrokenPipeError, ValueError) as err:
                raise HardwareError(f"the simavr harness for board {self.board_id} has exited ({err})") from err

    def _ask(self, kind: str, line: str, timeout: float = 10.0) -> str:
        with self._cond:
            n = len(self._replies[kind])
        self._send(line)
        if not self.wait_for(lambda b: len(b._replies[kind]) > n, timeout):
            raise HardwareError(f"the simavr harness did not answer {line!r} within {timeout} s")
        return self._replies[kind][n]

    # -- the board's inputs -----------------------------------------------------------------
    def set_adc(self, counts: int, channel: int = PRESSURE_CHANNEL) -> None:
        """Sets an analog input, ADC counts 0..1023 (channel 3 = A3, the pressure sensor)."""
        counts = int(min(max(counts, 0), 1023))
        if channel == PRESSURE_CHANNEL:
            if counts == self.adc_counts:
                return
            self.adc_counts = counts
        self._send(f"adc {int(channel)} {counts}")

    def set_pressure_kpa(self, kpa: float) -> None:
        """Drives the sensor input to read ``kpa`` through the sketch's calibration."""
        self.set_adc(round(self.build.atm_raw + float(kpa) / self.build.kpa_per_count))

    @property
    def pressure_kpa(self) -> float:
        """The gauge pressure the sensor input stands for, kPa."""
        return (self.adc_counts - self.build.atm_raw) * self.build.kpa_per_count

    def reset(self) -> None:
        """Pulls the MCU's reset line (as the DTR line does when a port is opened)."""
        self._send("reset")

    def hang(self) -> None:
        """Makes the sketch hang (a spin with interrupts off): only the hardware watchdog helps."""
        self._send("hang")

    def eeprom(self, addr: int) -> int:
        """One EEPROM byte, read from the simulated MCU."""
        return int(self._ask("EEPROM", f"eeprom {int(addr)}").split("value=")[1])

    def stats(self) -> dict[str, float]:
        """Pacing: ``sim_s``, ``wall_s``, ``lag_max_ms`` (how far simulated time fell behind), ``slips``."""
        line = self._ask("STATS", "stats")
        return {k: float(v) for k, v in (w.split("=") for w in line.split()[1:])}

    def close(self) -> None:
        """Stops the harness."""
        if self._proc.poll() is None:
            try:
                self._send("quit")
                self._proc.wait(timeout=2.0)
            except (HardwareError, subprocess.TimeoutExpired):
                self._proc.kill()
                self._proc.wait()
        for stream in (self._proc.stdin, self._stderr):
            try:
                stream.close()
            except OSError:
                pass
        self._reader.join(timeout=2.0)
