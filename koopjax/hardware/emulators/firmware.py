"""An emulator of the KJPA Programmable-Air firmware, served over ``socket://`` or a pty.

Not jittable: runs a thread and serves a socket or a pseudo-terminal.

:class:`FirmwareCore` is the firmware's state machine (the same rules as
``firmware/koopjax_pa/koopjax_pa.ino``); :class:`FirmwareEmulator` puts it behind a transport
so the real host driver talks to it through pyserial:

* ``transport="socket"``: a TCP listener on 127.0.0.1; the driver opens
  ``socket://127.0.0.1:<port>``. Each new connection resets the board (the Nano resets when
  the USB port is opened) and it says ``0 EVT BOOT <id>`` after ``boot_delay`` seconds.
* ``transport="pty"``: a pseudo-terminal pair; the driver opens the slave path (``/dev/pts/N``).

Faults for tests are switches on the emulator: :meth:`unplug`, ``mute`` (commands are obeyed
but no reply is sent), ``garbage_every`` (a garbage line before every n-th reply),
``partial_every`` (every n-th reply is cut short and never finished).

The pneumatic side is fed from outside: whoever runs the physics reads :attr:`FirmwareCore.duty`
(the pump duty actually applied, fraction) and writes :attr:`FirmwareCore.pressure_kpa`.
"""

from __future__ import annotations

import os
import select
import socket
import threading
import time

from koopjax.hardware import protocol as P

FW_VERSION = "0.1.0"


class FirmwareCore:
    """The firmware state machine, transport-free.

    Attributes:
      board_id: identity stored in "EEPROM" (1 or 2 on the rig).
      armed: pumps enabled.
      pump_permille: inflation pump duty now applied, permille.
      valve: one of :data:`protocol.VALVE_MODES`.
      pressure_kpa: gauge pressure the sensor reads, kPa (written by the physics).
      wire_log: every raw line received, in order.
      set_log: every duty (permille) the board accepted through ``SET``.
      stops: number of times the board went to the safe state (STOP, watchdog, boot).
      watchdog_trips: number of watchdog expiries.
    """

    def __init__(self, board_id: int, *, clock=time.monotonic):
        self.board_id = int(board_id)
        self.clock = clock
        self.wire_log: list[bytes] = []
        self.set_log: list[int] = []
        self.events: list[str] = []
        self.stops = 0
        self.watchdog_trips = 0
        self.pressure_kpa = 0.0
        self.lock = threading.Lock()
        self.boot()

    # -- state ------------------------------------------------------------------------------
    def boot(self) -> None:
        """Power-on / reset: disarmed, pumps off, vented, default limits."""
        self.lo_pm, self.hi_pm = 0, P.HARD_MAX_PERMILLE
        self.wdog_ms = 1000
        self.last_cmd = self.clock()
        self._safe()

    def _safe(self) -> None:
        self.armed = False
        self.pump_permille = 0
        self.valve = "VENT"
        self.stops += 1

    @property
    def duty(self) -> float:
        """Pump duty actually applied, fraction (0 when disarmed or stopped)."""
        return self.pump_permille / 1000.0 if self.armed else 0.0

    @property
    def is_safe(self) -> bool:
        """Pumps off and vented."""
        return self.pump_permille == 0 and self.valve == "VENT" and not self.armed

    # -- firmware loop pieces ---------------------------------------------------------------
    def tick(self) -> list[bytes]:
        """Watchdog check; returns event lines to send."""
        with self.lock:
            if self.armed and (self.clock() - self.last_cmd) * 1000.0 > self.wdog_ms:
                self._safe()
                self.watchdog_trips += 1
                self.events.append("WDOG")
                return [P.frame(0, "EVT", "WDOG")]
        return []

    def handle(self, line: bytes) -> bytes:
        """Processes one received line; returns the reply line."""
        with self.lock:
            self.wire_log.append(line)
            cmd, err = P.parse_command(line)
            if err is not None:
                if cmd is not None and cmd.verb == "STOP":
                    self._safe()  # STOP is honoured even when the checksum is bad
                seq = cmd.seq if cmd is not None else 0
                return P.frame(seq, "ERR", int(err), err.name)
            self.last_cmd = self.clock()
            try:
                fields = self._execute(cmd)
            except _Reject as rej:
                return P.frame(cmd.seq, "ERR", int(rej.code), rej.code.name)
            return P.frame(cmd.seq, "OK", *fields)

    def _execute(self, cmd: P.Command) -> tuple:
        verb, args = cmd.verb, cmd.args
        nargs = {"ID": 0, "SETID": 1, "LIMIT": 2, "WDOG": 1, "ARM": 0, "SET": 1, "VALVE": 1,
                 "READ": 0, "PING": 0, "STOP": 0}[verb]
        if len(args) != nargs:
            raise _Reject(P.ErrorCode.BAD_ARG)
        if verb == "VALVE":
            if args[0] not in P.VALVE_MODES:
                raise _Reject(P.ErrorCode.BAD_ARG)
        else:
            ints = [_to_int(a) for a in args]
        if verb == "ID":
            return (P.PROTOCOL_NAME, P.PROTOCOL_VERSION, self.board_id, FW_VERSION)
        if verb == "SETID":
            if self.armed:
                raise _Reject(P.ErrorCode.ARMED)
            if not 1 <= ints[0] <= 9:
                raise _Reject(P.ErrorCode.RANGE)
            self.board_id = ints[0]
            return ()
        if verb == "LIMIT":
            lo, hi = ints
            if not 0 <= lo <= hi <= P.HARD_MAX_PERMILLE:
                raise _Reject(P.ErrorCode.RANGE)
            self.lo_pm, self.hi_pm = lo, hi
            return ()
        if verb == "WDOG":
            if not P.WATCHDOG_MIN_MS <= ints[0] <= P.WATCHDOG_MAX_MS:
                raise _Reject(P.ErrorCode.RANGE)
            self.wdog_ms = ints[0]
            return ()
        if verb == "ARM":
            self.armed = True
            self.valve = "HOLD"
            return ()
        if verb == "SET":
            duty = ints[0]
            if not self.armed:
                raise _Reject(P.ErrorCode.NOT_ARMED)
            if duty != 0 and not self.lo_pm <= duty <= self.hi_pm:
                raise _Reject(P.ErrorCode.RANGE)
            self.pump_permille = duty
            self.valve = "BLOW" if duty > 0 else "HOLD"
            self.set_log.append(duty)
            return (f"{self.pressure_kpa:.1f}",)
        if verb == "VALVE":
            if args[0] != "VENT" and not self.armed:
                raise _Reject(P.ErrorCode.NOT_ARMED)
            self.valve = args[0]
            return ()
        if verb == "READ":
            return (f"{self.pressure_kpa:.1f}",)
        if verb == "PING":
            return ()
        if verb == "STOP":
            self._safe()
            return ()
        raise _Reject(P.ErrorCode.UNKNOWN)  # pragma: no cover - VERBS and this table agree


class _Reject(Exception):
    def __init__(self, code: P.ErrorCode):
        self.code = code


def _to_int(word: str) -> int:
    if not word.lstrip("-").isdigit():
        raise _Reject(P.ErrorCode.BAD_ARG)
    return int(word)


class FirmwareEmulator:
    """A :class:`FirmwareCore` served over a loopback socket or a pty, in a thread.

    Args:
      board_id: identity the board reports.
      transport: ``"socket"`` or ``"pty"``.
      boot_delay: seconds between a connection and the ``BOOT`` event (the Nano's reset).
      clock: the core's time function (watchdog), seconds; ``time.monotonic`` by default.

    Attributes:
      url: what to give ``serial.serial_for_url`` (``socket://127.0.0.1:PORT`` or a pty path).
      core: the firmware state.
      mute: obey commands but send no replies (a wedged USB link).
      garbage_every: send a garbage line before every n-th reply (0: never).
      partial_every: every n-th reply is cut short and never completed (0: never).
    """

    def __init__(self, board_id: int, *, transport: str = "socket", boot_delay: float = 0.02,
                 clock=time.monotonic):
        self.core = FirmwareCore(board_id, clock=clock)
        self.transport = transport
        self.boot_delay = boot_delay
        self.mute = False
        self.garbage_every = 0
        self.partial_every = 0
        self.connections = 0
        self._replies = 0
        self._stop = threading.Event()
        self._unplugged = False
        self._conn: socket.socket | None = None
        if transport == "socket":
            self._listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self._listener.bind(("127.0.0.1", 0))
            self._listener.listen(1)
            self.url = f"socket://127.0.0.1:{self._listener.getsockname()[1]}"
        elif transport == "pty":
            import tty

            self._master, slave = os.openpty()
            tty.setraw(slave)
            self.url = os.ttyname(slave)
            self._slave = slave
        else:
            raise ValueError(f"transport must be 'socket' or 'pty', got {transport!r}")
        self._thread = threading.Thread(target=self._serve, name=f"fw-emulator-{board_id}", daemon=True)
        self._thread.start()

    # -- faults -----------------------------------------------------------------------------
    def unplug(self) -> None:
        """Cuts the link: the connection closes and opening the port fails until :meth:`replug`.

        On the pty transport the pty's master side is closed, so the host's reads and writes
        fail with EIO, as when a USB serial device disappears; the board keeps running (its
        watchdog still stops the pumps). A pty cannot be plugged back in.
        """
        self._unplugged = True
        if self._conn is not None:
            try:
                self._conn.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        if self.transport == "socket":
            self._listener.close()  # the device is gone: connecting is refused
        elif self._master is not None:
            master, self._master = self._master, None
            os.close(master)

    def replug(self) -> None:
        """Plugs the board back in (same port; socket transport only).

        Raises:
          HardwareError: on the pty transport, whose device path is gone with its master.
        """
        if self.transport == "pty":
            from koopjax.errors import HardwareError

            raise HardwareError("a pty emulator cannot be plugged back in (its device path is gone); use "
                                "transport='socket' to rehearse a reconnect")
        if self.transport == "socket":
            port = int(self.url.rsplit(":", 1)[1])
            self._listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self._listener.bind(("127.0.0.1", port))
            self._listener.listen(1)
            self._listener.settimeout(0.02)
        self._unplugged = False

    def close(self) -> None:
        """Stops the thread and releases the transport."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        if self.transport == "socket":
            self._listener.close()
        else:
            for fd in (self._master, self._slave):
                if fd is None:   # already closed by unplug (its number may belong to another file now)
                    continue
                try:
                    os.close(fd)
                except OSError:
                    pass
            self._master = self._slave = None

    # -- serving ----------------------------------------------------------------------------
    def _send(self, write, line: bytes) -> None:
        if self.mute:
            return
        self._replies += 1
        if self.garbage_every and self._replies % self.garbage_every == 0:
            write(b"\x00\xff#garbage~line*ZZ\n")
        if self.partial_every and self._replies % self.partial_every == 0:
            write(line[: len(line) // 2])  # cut short; the rest never comes
            return
        write(line)

    def _pump(self, read_fd_ready, read, write) -> bool:
        """One loop turn: watchdog, then read and answer whatever arrived. False on EOF."""
        for event in self.core.tick():
            self._send(write, event)
        if not read_fd_ready(0.005):
            return True
        data = read()
        if not data:
            return False
        self._buffer += data
        while b"\n" in self._buffer:
            line, self._buffer = self._buffer.split(b"\n", 1)
            # the sketch loops far faster than commands arrive: an expired watchdog has always
            # fired before the next command is handled, whatever this thread's scheduling
            for event in self.core.tick():
                self._send(write, event)
            self._send(write, self.core.handle(line + b"\n"))
        if len(self._buffer) > P.MAX_LINE:  # an endless line: the firmware drops it
            self._buffer = b""
            self._send(write, P.frame(0, "ERR", int(P.ErrorCode.TOO_LONG), P.ErrorCode.TOO_LONG.name))
        return True

    def _boot(self, write) -> None:
        time.sleep(self.boot_delay)
        with self.core.lock:
            self.core.boot()
        self._buffer = b""
        self._send(write, P.frame(0, "EVT", "BOOT", self.core.board_id))

    def _serve(self) -> None:
        self._buffer = b""
        if self.transport == "pty":
            fd = self._master
            ready = lambda t: bool(select.select([fd], [], [], t)[0])  # noqa: E731
            self._boot(lambda b: os.write(fd, b))
            while not self._stop.is_set():
                if self._unplugged:   # the link is gone; the board runs on, its watchdog included
                    self.core.tick()
                    time.sleep(0.005)
                    continue
                try:
                    self._pump(ready, lambda: os.read(fd, 4096), lambda b: os.write(fd, b))
                except (OSError, ValueError):
                    time.sleep(0.005)
            return
        self._listener.settimeout(0.02)
        while not self._stop.is_set():
            # Between connections (and after an unplug) the board keeps running on its own
            # supply: its watchdog still stops the pumps.
            self.core.tick()
            if self._unplugged:
                time.sleep(0.005)
                continue
            try:
                conn, _ = self._listener.accept()
            except (socket.timeout, OSError):
                continue
            self.connections += 1
            self._conn = conn
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            ready = lambda t: bool(select.select([conn], [], [], t)[0])  # noqa: E731

            def write(b: bytes) -> None:
                conn.sendall(b)

            try:
                self._boot(write)
                while not self._stop.is_set() and not self._unplugged:
                    if not self._pump(ready, lambda: conn.recv(4096), write):
                        break
            except OSError:
                pass
            finally:
                self._conn = None
                conn.close()
