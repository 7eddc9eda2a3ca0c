"""The koopjax Programmable-Air line protocol ("KJPA", version 1): specification and codec.

Pure: no I/O. The host driver (:mod:`koopjax.hardware.programmable_air`), the firmware
emulator (:mod:`koopjax.hardware.emulators.firmware`) and the Arduino sketch
(``firmware/koopjax_pa/koopjax_pa.ino``) all implement exactly this page.

Framing
-------
Every message is one ASCII line of at most :data:`MAX_LINE` bytes (terminator included),
ended by ``\\n`` (a preceding ``\\r`` is ignored)::

    <seq> <VERB> [arg ...]*<CS>\\n           host -> board
    <seq> OK [field ...]*<CS>\\n              board -> host, command accepted
    <seq> ERR <code> <NAME>*<CS>\\n           board -> host, command rejected
    0 EVT <NAME> [field ...]*<CS>\\n          board -> host, unsolicited event

``seq`` is a decimal integer 1..9999 chosen by the host (0 is reserved for events and for
replies to lines whose sequence number could not be read); the reply repeats it, so a late
reply to an earlier command is recognised and dropped. ``CS`` is two upper-case hex digits, the
XOR of every byte before ``*`` (NMEA style); a line with a bad checksum is rejected with
``ERR 1 CHECKSUM`` and has no other effect, except ``STOP``, which the firmware honours even
then (stopping is always safe).

Commands
--------
============  ===============================  ==============================================
verb          arguments                        effect / reply fields
============  ===============================  ==============================================
``ID``        --                               ``OK KJPA <proto> <board_id> <fw_version>``
``SETID``     ``<board_id>`` 1..9              store the identity in EEPROM (disarmed only)
``LIMIT``     ``<lo> <hi>`` permille           duty window for ``SET`` (only narrows the
                                               compiled-in hard window 0..HARD_MAX)
``WDOG``      ``<ms>`` 100..5000               watchdog timeout
``ARM``       --                               enable pumps; watchdog starts counting
``SET``       ``<duty>`` permille              inflation pump at ``duty`` with valves set to
                                               blow (``duty`` = 0: pump off, valves hold);
                                               needs ARM; ``duty`` must be 0 or in
                                               ``[lo, hi]``. Reply ``OK <kPa>``
``VALVE``     ``BLOW|HOLD|VENT|SUCK``          valve mode (needs ARM except ``VENT``)
``READ``      --                               ``OK <kPa>`` gauge pressure, 0.1 kPa
``PING``      --                               ``OK`` (feeds the watchdog)
``STOP``      --                               pumps off, vent, disarm; ``OK``
============  ===============================  ==============================================

Every well-formed command feeds the watchdog. When the board is armed and no command arrives
within the watchdog timeout the firmware stops (pumps off, vent, disarm) and emits
``0 EVT WDOG``. After a reset (the Nano resets when the port is opened) it emits
``0 EVT BOOT <board_id>`` and starts disarmed, pumps off, vented.

Error codes are :class:`ErrorCode`.
"""

from __future__ import annotations

import enum
import math
from typing import NamedTuple

from koopjax.errors import HardwareError, SafetyError

PROTOCOL_NAME = "KJPA"
PROTOCOL_VERSION = 1
MAX_LINE = 64  # bytes including the newline; the firmware's line buffer size
MAX_SEQ = 9999
HARD_MAX_PERMILLE = 600  # compiled into the firmware; LIMIT can only narrow the window
WATCHDOG_MIN_MS, WATCHDOG_MAX_MS = 100, 5000
VALVE_MODES = ("BLOW", "HOLD", "VENT", "SUCK")
VERBS = ("ID", "SETID", "LIMIT", "WDOG", "ARM", "SET", "VALVE", "READ", "PING", "STOP")


class ErrorCode(enum.IntEnum):
    """Codes of ``ERR`` replies; the name travels on the wire beside the number."""

    CHECKSUM = 1     # checksum missing or wrong
    UNKNOWN = 2      # unknown verb
    BAD_ARG = 3      # wrong number of arguments or not an integer/keyword
    RANGE = 4        # argument outside its allowed window
    TOO_LONG = 5     # line longer than MAX_LINE
    NOT_ARMED = 6    # SET/VALVE while disarmed
    ARMED = 7        # SETID while armed


class Reply(NamedTuple):
    """A decoded board line.

    Attributes:
      seq: sequence number the line answers (0: event or unreadable command).
      kind: ``"OK"``, ``"ERR"`` or ``"EVT"``.
      fields: the remaining words (for ``ERR``: code then name; for ``EVT``: name then fields).
    """

    seq: int
    kind: str
    fields: tuple[str, ...]


def checksum(body: bytes) -> str:
    """XOR of all bytes of ``body`` as two upper-case hex digits."""
    value = 0
    for byte in body:
        value ^= byte
    return f"{value:02X}"


def frame(seq: int, *words: object) -> bytes:
    """Builds one wire line ``b"<seq> <words...>*CS\\n"``.

    Raises:
      HardwareError: if the line would exceed :data:`MAX_LINE` or contain a newline/``*``.
    """
    body = " ".join([str(int(seq))] + [str(w) for w in words]).encode("ascii")
    if b"\n" in body or b"*" in body or b"\r" in body:
        raise HardwareError(f"protocol word contains a reserved character: {body!r}")
    line = body + b"*" + checksum(body).encode("ascii") + b"\n"
    if len(line) > MAX_LINE:
        raise HardwareError(f"protocol line {line!r} is {len(line)} bytes, more than MAX_LINE={MAX_LINE}")
    return line


def split_checked(line: bytes) -> tuple[bytes, bool]:
    """Strips the terminator and checks the checksum.

    Returns:
      ``(body, ok)``: the bytes before ``*`` and whether the checksum matched.
    """
    line = line.rstrip(b"\r\n")
    star = line.rfind(b"*")
    if star < 0 or len(line) - star != 3:
        return line, False
    body, cs = line[:star], line[star + 1:]
    return body, cs.upper() == checksum(body).encode("ascii")


def parse_reply(line: bytes) -> Reply:
    """Decodes a board line.

    Raises:
      HardwareError: the line is garbage (bad checksum, not ASCII, unknown kind, no seq).
    """
    body, ok = split_checked(line)
    if not ok:
        raise HardwareError(f"malformed reply {line!r}: checksum missing or wrong")
    try:
        words = body.decode("ascii").split()
    except UnicodeDecodeError as err:
        raise HardwareError(f"malformed reply {line!r}: not ASCII") from err
    if len(words) < 2 or not words[0].isdigit() or words[1] not in ("OK", "ERR", "EVT"):
        raise HardwareError(f"malformed reply {line!r}: expected '<seq> OK|ERR|EVT ...'")
    return Reply(int(words[0]), words[1], tuple(words[2:]))


class Command(NamedTuple):
    """A decoded host line (used by the firmware emulator)."""

    seq: int
    verb: str
    args: tuple[str, ...]


def parse_command(line: bytes) -> tuple[Command | None, ErrorCode | None]:
    """Decodes a host line the way the firmware does.

    Returns:
      ``(command, None)`` for a well-formed line, or ``(partial, code)`` where ``partial``
      carries whatever sequence number and verb could be read (``None`` if nothing).
    """
    if len(line) > MAX_LINE:
        return None, ErrorCode.TOO_LONG
    body, ok = split_checked(line)
    try:
        words = body.decode("ascii").split()
    except UnicodeDecodeError:
        return None, ErrorCode.CHECKSUM
    seq = int(words[0]) if words and words[0].isdigit() and int(words[0]) <= MAX_SEQ else 0
    verb = words[1] if len(words) > 1 else ""
    partial = Command(seq, verb, tuple(words[2:]))
    if not ok:
        return partial, ErrorCode.CHECKSUM
    if seq == 0:
        return partial, ErrorCode.BAD_ARG
    if verb not in VERBS:
        return partial, ErrorCode.UNKNOWN
    return partial, None


def duty_to_permille(duty: float, lo: float, hi: float) -> int:
    """Clamps a duty fraction to ``[lo, hi]`` and converts it to integer permille on the wire.

    Rounding can never leave the window: the result lies in ``[ceil(1000 lo), floor(1000 hi)]``.

    Args:
      duty: requested duty, fraction (0.25 = 25 %).
      lo, hi: the safe window, fractions, ``0 <= lo <= hi <= HARD_MAX_PERMILLE / 1000``.

    Raises:
      SafetyError: ``duty`` is not finite (the shell must not guess what was meant).
    """
    if not math.isfinite(duty):
        raise SafetyError(f"duty {duty!r} is not finite; refusing to send it to a pump")
    lo_pm, hi_pm = permille_window(lo, hi)
    # Clamp in float first: a huge duty must not overflow the rounding.
    return int(min(max(round(min(max(duty, -1.0), 2.0) * 1000.0), lo_pm), hi_pm))


def permille_window(lo: float, hi: float) -> tuple[int, int]:
    """The integer permille window inside ``[lo, hi]`` (fractions); checks it is sane."""
    lo_pm, hi_pm = math.ceil(lo * 1000.0 - 1e-9), math.floor(hi * 1000.0 + 1e-9)
    if not (0 <= lo_pm <= hi_pm <= HARD_MAX_PERMILLE):
        raise SafetyError(f"duty window [{lo}, {hi}] is not inside [0, {HARD_MAX_PERMILLE / 1000}]; "
                          "fix hardware.duty_min/duty_max in the rig config")
    return lo_pm, hi_pm
