"""Host driver for Programmable-Air boards running the KJPA firmware (``firmware/``).

Not jittable: every method here performs serial I/O.

:class:`ProgrammableAirBoard` owns one serial link: it waits out the reset that opening the
port triggers, checks the protocol and the board's identity (two boards look identical over
USB, so each carries an id in EEPROM, see ``firmware/README.md``), sets the firmware-side
duty window and watchdog, and then exchanges one acknowledged command per call, with
timeouts, a bounded number of retries on garbage or missing replies, and :meth:`reconnect`.

:class:`PneumaticBank` maps the 2-input control vector onto the boards of the rig (board 1:
fingers 1 and 3, board 2: finger 2), clamps every duty to the configured safe window before
it is encoded, and drives every board to the safe state (pumps off, vent) on request.
"""

from __future__ import annotations

import time
from typing import Callable, Sequence

import numpy as np

from koopjax.errors import HardwareError, SafetyError
from koopjax.hardware import protocol as P


_READ_SLICE = 0.005  # seconds a single read may block; bounds the overshoot of a reply deadline


def _serial():
    import serial  # pyserial; imported here so the protocol/core never depends on it

    return serial


class ProgrammableAirBoard:
    """One Programmable-Air board behind the KJPA line protocol.

    Args:
      url: anything ``serial.serial_for_url`` opens: ``/dev/ttyUSB0``, a pty path, or
        ``socket://127.0.0.1:PORT`` (the emulator).
      expected_id: the board id this port must answer with (1 or 2).
      duty_min, duty_max: safe duty window, fractions; sent to the firmware with ``LIMIT``
        and enforced here before encoding.
      baudrate: serial speed (the sketch uses 115200).
      reply_timeout: seconds to wait for one reply.
      retries: extra attempts after a timeout or a garbled reply (commands are idempotent).
      boot_timeout: seconds to wait for ``EVT BOOT`` after opening (the Nano's bootloader
        takes about 1.5 s; the emulator a few ms). If no BOOT comes (a board that does not
        reset on open) the handshake goes on anyway.
      watchdog_ms: firmware watchdog timeout, milliseconds.
      name: label used in messages (``"board 1 (fingers 1, 3)"``).

    Attributes:
      stats: counters ``{"commands", "retries", "garbage", "stale", "timeouts"}``.
    """

    def __init__(self, url: str, expected_id: int, *, duty_min: float, duty_max: float,
                 baudrate: int = 115200, reply_timeout: float = 0.2, retries: int = 2,
                 boot_timeout: float = 2.5, watchdog_ms: int = 1500, name: str | None = None):
        self.url = url
        self.expected_id = int(expected_id)
        self.duty_min, self.duty_max = float(duty_min), float(duty_max)
        self.window_pm = P.permille_window(self.duty_min, self.duty_max)
        self.baudrate = baudrate
        self.reply_timeout = reply_timeout
        self.retries = retries
        self.boot_timeout = boot_timeout
        self.watchdog_ms = int(watchdog_ms)
        self.name = name or f"board {expected_id}"
        self.stats = {"commands": 0, "retries": 0, "garbage": 0, "stale": 0, "timeouts": 0}
        self.events: list[P.Reply] = []
        self.firmware_version = None
        self.armed = False
        self.watchdog_tripped = False
        self._seq = 0
        self._port = None
        self._rx = b""
        self.open()

    # -- connection -------------------------------------------------------------------------
    def open(self) -> None:
        """Opens the port, waits for the boot, checks identity, sets limits and watchdog.

        Raises:
          HardwareError: the port cannot be opened, the board does not answer, speaks another
            protocol, or has the wrong id.
        """
        serial = _serial()
        try:
            # A short fixed read timeout: read(1) returns as soon as a byte is there, and the
            # loop in _readline enforces the real deadline (changing the timeout per call
            # would re-program the tty every time).
            self._port = serial.serial_for_url(self.url, baudrate=self.baudrate, timeout=_READ_SLICE,
                                               write_timeout=self.reply_timeout)
        except (serial.SerialException, OSError, ValueError) as err:
            raise HardwareError(f"{self.name}: cannot open serial port {self.url!r} ({err}); check the "
                                "USB cable and the port names in the rig config") from err
        self._rx = b""
        self.armed = False
        self._wait_boot()
        reply = self.command("ID")
        f = reply.fields
        if len(f) < 4 or f[0] != P.PROTOCOL_NAME:
            raise HardwareError(f"{self.name} at {self.url}: answered ID with {' '.join(f)!r}, not a KJPA "
                                "board; flash firmware/koopjax_pa (see firmware/README.md)")
        if int(f[1]) != P.PROTOCOL_VERSION:
            raise HardwareError(f"{self.name} at {self.url}: firmware speaks KJPA protocol {f[1]}, this host "
                                f"speaks {P.PROTOCOL_VERSION}; re-flash firmware/koopjax_pa")
        if int(f[2]) != self.expected_id:
            raise HardwareError(f"wrong board identity: port {self.url} answered board id {f[2]}, expected "
                                f"{self.expected_id} ({self.name}); if the boards are ids 1 and 2 on swapped "
                                "ports, swap the two hardware.ports entries; if hardware.board_ids is wrong, "
                                "fix it; or set the board's id with SETID (firmware/README.md)")
        self.firmware_version = f[3]
        self.command("LIMIT", *self.window_pm)
        self.command("WDOG", self.watchdog_ms)

    def _wait_boot(self) -> None:
        deadline = time.monotonic() + self.boot_timeout
        while time.monotonic() < deadline:
            line = self._readline(deadline)
            if line is None:
                break
            try:
                reply = P.parse_reply(line)
            except HardwareError:
                continue  # bootloader noise
            if reply.kind == "EVT" and reply.fields[:1] == ("BOOT",):
                return

    def reconnect(self, attempts: int = 3, delay: float = 0.2) -> None:
        """Closes and re-opens the link, re-running the whole handshake.

        Raises:
          HardwareError: still unreachable after ``attempts`` tries.
        """
        last = None
        for _ in range(attempts):
            self.close()
            try:
                self.open()
                return
            except HardwareError as err:
                last = err
                time.sleep(delay)
        raise HardwareError(f"{self.name}: reconnect to {self.url} failed after {attempts} attempts: {last}")

    def close(self) -> None:
        """Closes the port (no command is sent; call :meth:`stop` first)."""
        if self._port is not None:
            try:
                self._port.close()
            except Exception:  # noqa: BLE001 - closing a dead port must not raise
                pass
            self._port = None

    # -- line I/O ---------------------------------------------------------------------------
    def _lost(self, err: Exception) -> HardwareError:
        self.close()
        return HardwareError(f"{self.name}: serial link {self.url} lost ({err}); check the USB cable. "
                             "The firmware watchdog stops the pumps on its own.")

    def _readline(self, deadline: float) -> bytes | None:
        """Reads one line (``\\n`` included) before ``deadline``; ``None`` on timeout."""
        serial = _serial()
        while True:
            nl = self._rx.find(b"\n")
            if nl >= 0:
                line, self._rx = self._rx[:nl + 1], self._rx[nl + 1:]
                return line
            if len(self._rx) > 4 * P.MAX_LINE:  # a babbling link: keep the tail only
                self._rx = self._rx[-P.MAX_LINE:]
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            if self._port is None:
                raise HardwareError(f"{self.name}: serial port {self.url} is closed")
            try:
                chunk = self._port.read(max(1, self._port.in_waiting))
            except (serial.SerialException, OSError) as err:
                raise self._lost(err) from err
            self._rx += chunk

    def send(self, verb: str, *args) -> int:
        """Writes one command line without waiting; returns its sequence number."""
        serial = _serial()
        self._seq = self._seq % P.MAX_SEQ + 1
        line = P.frame(self._seq, verb, *args)
        if self._port is None:
            raise HardwareError(f"{self.name}: serial port {self.url} is closed")
        try:
            self._port.write(line)
        except (serial.SerialException, OSError) as err:
            raise self._lost(err) from err
        self.stats["commands"] += 1
        return self._seq

    def receive(self, seq: int, verb: str) -> P.Reply:
        """Waits for the reply to ``seq``; drops stale replies, garbage and events (kept).

        Raises:
          HardwareError: timeout (no reply within ``reply_timeout``), or an ``ERR`` reply.
        """
        deadline = time.monotonic() + self.reply_timeout
        garbled = None
        late = 0
        while True:
            line = self._readline(deadline)
            if line is None:
                self.stats["timeouts"] += 1
                if late:
                    what = (f"only {late} late repl{'y' if late == 1 else 'ies'} to earlier commands: the board "
                            f"answers slower than reply_timeout")
                else:
                    what = f"only garbage ({garbled!r})" if garbled else "nothing"
                raise _NoReply(f"{self.name}: no reply to {verb} within {self.reply_timeout:.3f} s "
                               f"(received {what}) on {self.url}")
            try:
                reply = P.parse_reply(line)
            except HardwareError:
                self.stats["garbage"] += 1
                garbled = line[:40]
                continue
            if reply.kind == "EVT":
                self.events.append(reply)
                if reply.fields[:1] in (("WDOG",), ("BOOT",)):
                    self.watchdog_tripped |= self.armed or reply.fields[:1] == ("WDOG",)
                    self.armed = False
                continue
            if reply.seq != seq:
                self.stats["stale"] += 1
                late += 1
                continue
            if reply.kind == "ERR":
                code = reply.fields[0] if reply.fields else "?"
                name = reply.fields[1] if len(reply.fields) > 1 else ""
                raise _Rejected(f"{self.name}: board rejected {verb} with error {code} {name}", code=code)
            return reply

    def command(self, verb: str, *args) -> P.Reply:
        """Sends a command and returns its ``OK`` reply, retrying on timeouts and garbage.

        Raises:
          HardwareError: the board rejected it (``ERR``), or never answered properly after
            ``1 + retries`` attempts, or the link broke.
        """
        last = None
        for attempt in range(1 + self.retries):
            if attempt:
                self.stats["retries"] += 1
            seq = self.send(verb, *args)
            try:
                return self.receive(seq, verb)
            except _NoReply as err:
                last = err
            except _Rejected as err:
                if err.code == str(int(P.ErrorCode.CHECKSUM)):  # corrupted on the way: resend
                    last = err
                    continue
                raise HardwareError(str(err)) from None
        raise HardwareError(f"{last} (after {1 + self.retries} attempts)") from None

    # -- board operations -------------------------------------------------------------------
    def arm(self) -> None:
        """Enables the pumps (the watchdog starts counting)."""
        self.command("ARM")
        self.armed = True
        self.watchdog_tripped = False

    def encode_duty(self, duty: float) -> int:
        """Clamps ``duty`` (fraction) into the safe window; returns the permille sent."""
        return P.duty_to_permille(duty, self.duty_min, self.duty_max)

    def set_duty(self, duty: float) -> float:
        """Runs the pump at ``duty`` (clamped) and returns the gauge pressure, kPa."""
        pm = self.encode_duty(duty)
        return float(self.command("SET", pm).fields[0])

    def set_valve(self, mode: str) -> None:
        """Valve mode ``BLOW``, ``HOLD``, ``VENT`` or ``SUCK`` (all but VENT need :meth:`arm`)."""
        if mode not in P.VALVE_MODES:
            raise HardwareError(f"{self.name}: valve mode {mode!r} is not one of {P.VALVE_MODES}")
        self.command("VALVE", mode)

    def read_pressure(self) -> float:
        """Gauge pressure, kPa."""
        return float(self.command("READ").fields[0])

    def stop(self) -> None:
        """Pumps off and vent (``STOP``), with the driver's retries."""
        self.command("STOP")
        self.armed = False


class _NoReply(HardwareError):
    pass


class _Rejected(HardwareError):
    def __init__(self, message: str, code: str):
        super().__init__(message)
        self.code = code


class PneumaticBank:
    """The rig's pneumatic side: control input ``u (2,)`` -> boards.

    Args:
      boards: the boards, in board order.
      input_map: for each board, the index of ``u`` that drives it (rig: ``(0, 1)``: board 1
        takes ``u1`` for fingers 1 and 3, board 2 takes ``u2`` for finger 2).
      duty_min, duty_max: safe window, fractions; every duty is clamped into it first.

    Not jittable: serial I/O.
    """

    def __init__(self, boards: Sequence[ProgrammableAirBoard], input_map: Sequence[int],
                 duty_min: float, duty_max: float):
        if len(boards) != len(input_map):
            raise HardwareError(f"{len(boards)} boards but an input map of length {len(input_map)}")
        self.boards = list(boards)
        self.input_map = tuple(int(i) for i in input_map)
        self.duty_min, self.duty_max = float(duty_min), float(duty_max)
        self.clamped = 0

    @property
    def input_dim(self) -> int:
        return max(self.input_map) + 1

    def clamp(self, u) -> np.ndarray:
        """``u (m,)`` fractions -> the duties that will reach the pumps (clamped, rounded).

        Raises:
          SafetyError: a non-finite or mis-sized input (nothing is sent).
        """
        u = np.asarray(u, dtype=float).reshape(-1)
        if u.shape[0] != self.input_dim:
            raise SafetyError(f"control input has {u.shape[0]} entries, the rig takes {self.input_dim}")
        if not np.all(np.isfinite(u)):
            raise SafetyError(f"control input {u} is not finite; refusing to send it to the pumps")
        pm = np.array([P.duty_to_permille(float(v), self.duty_min, self.duty_max) for v in u])
        self.clamped += int(np.any(np.abs(pm / 1000.0 - u) > 5e-4))
        return pm / 1000.0

    def arm(self) -> None:
        """Enables pumps on every board."""
        for board in self.boards:
            board.arm()

    def apply(self, u) -> tuple[np.ndarray, np.ndarray]:
        """Sends ``u`` (clamped) to the boards; all writes first, then all replies.

        Returns:
          ``(duty (m,), pressures (n_boards,))``: applied duties (fractions), kPa.

        Raises:
          SafetyError / HardwareError: bad input, or a board fault (the caller must call
            :meth:`safe_stop`).
        """
        duty = self.clamp(u)
        seqs = [board.send("SET", board.encode_duty(duty[j])) for board, j in zip(self.boards, self.input_map)]
        pressures = np.full(len(self.boards), np.nan)     # NaN where a board gave no reading
        refused = {}
        for i, (board, seq) in enumerate(zip(self.boards, seqs)):
            try:
                pressures[i] = float(board.receive(seq, "SET").fields[0])
            except _NoReply:
                pressures[i] = board.set_duty(duty[self.input_map[i]])  # retry once the slow way
            except _Rejected as err:
                if not (board.watchdog_tripped or err.code == str(int(P.ErrorCode.NOT_ARMED))):
                    raise HardwareError(str(err)) from None
                # The board says its pump is off, whatever the host saw: a reset whose BOOT line
                # was lost leaves no other trace. Read the other boards' replies, then stop.
                refused[board.name] = "WDOG" if board.watchdog_tripped else "NOT_ARMED"
                board.armed = False
        for board in self.boards:
            if board.watchdog_tripped or not board.armed:
                why = {"WDOG": f"its firmware watchdog ({board.watchdog_ms} ms without a command) stopped the "
                               "pump: the loop was too slow or the link stalled",
                       "NOT_ARMED": "it answered NOT_ARMED to SET: it reset (its BOOT line was not seen) or "
                                    "was disarmed, so its pump is off"}.get(refused.get(board.name))
                if why is None:
                    seen = [e.fields[0] for e in board.events if e.fields[:1] in (("WDOG",), ("BOOT",))]
                    why = (f"it reported {seen[-1]}" if seen else "it is no longer armed") + ", so its pump is off"
                raise SafetyError(f"{board.name}: the board is no longer armed: {why}")
        return duty, pressures

    def safe_stop(self, log: Callable[[str], None] | None = None) -> list[str]:
        """Pumps off and vent on every board; tries a reconnect for a lost link. Never raises.

        ``STOP`` goes to every reachable board before any reply is awaited, so a board that
        does not answer (retries, a reconnect) does not delay the others' stop.

        Returns:
          One message per board that could not be confirmed stopped (empty when all are).
        """
        problems = []
        sent = {}
        for board in self.boards:            # 1. every board's STOP on the wire at once
            try:
                if board._port is not None:
                    sent[board.name] = board.send("STOP")
            except Exception:  # noqa: BLE001 - the confirmation pass retries and reports it
                pass
        for board in self.boards:            # 2. confirm each, retrying (and reconnecting) the silent ones
            try:
                try:
                    if board.name not in sent:
                        raise _NoReply("not sent")
                    board.receive(sent[board.name], "STOP")
                    board.armed = False
                except HardwareError:
                    if board._port is None:
                        board.reconnect(attempts=2, delay=0.05)
                    board.stop()
            except Exception as err:  # noqa: BLE001 - keep going: the other board must stop too
                msg = (f"{board.name}: STOP not confirmed ({err}); its firmware watchdog "
                       f"({board.watchdog_ms} ms) stops the pumps")
                problems.append(msg)
                if log is not None:
                    log(msg)
        return problems

    def close(self) -> None:
        for board in self.boards:
            board.close()
