"""The KJPA codec and the firmware state machine, without any transport."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from koopjax.errors import HardwareError, SafetyError
from koopjax.hardware import protocol as P
from koopjax.hardware.emulators.firmware import FirmwareCore


def _xor(data: bytes) -> int:  # independent oracle of the checksum
    out = 0
    for b in data:
        out ^= b
    return out


def test_frame_layout_and_roundtrip():
    line = P.frame(12, "OK", "KJPA", 1, 2, "0.1.0")
    assert line.endswith(b"\n") and line.count(b"*") == 1
    body, cs = line[:-1].split(b"*")
    assert body == b"12 OK KJPA 1 2 0.1.0"
    assert int(cs, 16) == _xor(body)
    assert P.parse_reply(line) == P.Reply(12, "OK", ("KJPA", "1", "2", "0.1.0"))


@settings(max_examples=60, deadline=None)
@given(seq=st.integers(1, P.MAX_SEQ), duty=st.integers(0, 1000), pos=st.integers(0, 8), flip=st.integers(1, 127))
def test_any_single_byte_corruption_is_detected(seq, duty, pos, flip):
    line = P.frame(seq, "SET", duty)
    body_len = line.index(b"*")
    i = pos % body_len
    bad = bytearray(line)
    bad[i] ^= flip
    cmd, err = P.parse_command(bytes(bad))
    assert err is not None  # XOR checksum catches every single-byte error


def test_overlong_and_reserved_words_rejected():
    with pytest.raises(HardwareError, match="MAX_LINE"):
        P.frame(1, "X" * 80)
    with pytest.raises(HardwareError, match="reserved"):
        P.frame(1, "A*B")
    assert P.parse_command(b"1 PING" + b" " * 80 + b"*00\n")[1] == P.ErrorCode.TOO_LONG


@pytest.mark.parametrize("line", [b"", b"garbage\n", b"1 OK*00\n", b"\xff\xfe*41\n", b"x OK*" + P.checksum(b"x OK").encode() + b"\n"])
def test_malformed_replies_raise(line):
    with pytest.raises(HardwareError, match="malformed"):
        P.parse_reply(line)


@settings(max_examples=200, deadline=None)
@given(duty=st.floats(allow_nan=True, allow_infinity=True), lo=st.floats(0.0, 0.3), width=st.floats(0.0, 0.3))
def test_duty_encoding_never_leaves_window(duty, lo, width):
    hi = lo + width
    lo_pm, hi_pm = math.ceil(lo * 1000 - 1e-9), math.floor(hi * 1000 + 1e-9)
    if lo_pm > hi_pm:
        with pytest.raises(SafetyError):
            P.permille_window(lo, hi)
        return
    if not math.isfinite(duty):
        with pytest.raises(SafetyError, match="not finite"):
            P.duty_to_permille(duty, lo, hi)
        return
    pm = P.duty_to_permille(duty, lo, hi)
    assert isinstance(pm, int) and lo_pm <= pm <= hi_pm
    if lo <= duty <= hi:
        assert abs(pm - duty * 1000) < 1.0  # nearest permille, nudged inward at the window edges


def _cmd(core, seq, *words):
    return P.parse_reply(core.handle(P.frame(seq, *words)))


def test_firmware_core_rules():
    now = [0.0]
    core = FirmwareCore(2, clock=lambda: now[0])
    assert core.is_safe
    assert _cmd(core, 1, "ID").fields == ("KJPA", "1", "2", "0.1.0")
    assert _cmd(core, 2, "SET", 250).fields[:2] == ("6", "NOT_ARMED")
    assert _cmd(core, 3, "LIMIT", 200, 700).fields[0] == "4"  # above HARD_MAX
    assert _cmd(core, 4, "LIMIT", 200, 350).kind == "OK"
    assert _cmd(core, 5, "ARM").kind == "OK"
    assert _cmd(core, 6, "SETID", 1).fields[1] == "ARMED"
    assert _cmd(core, 7, "SET", 351).fields[1] == "RANGE"
    assert _cmd(core, 8, "SET", 199).fields[1] == "RANGE"
    core.pressure_kpa = 12.34
    r = _cmd(core, 9, "SET", 300)
    assert r.kind == "OK" and r.fields == ("12.3",) and core.duty == 0.3 and core.valve == "BLOW"
    assert _cmd(core, 10, "SET", "x").fields[1] == "BAD_ARG"
    assert _cmd(core, 11, "FLY").fields[1] == "UNKNOWN"
    assert core.set_log == [300]


def test_stop_is_honoured_even_with_a_bad_checksum():
    core = FirmwareCore(1)
    _cmd(core, 1, "ARM")
    _cmd(core, 2, "SET", 300)
    reply = P.parse_reply(core.handle(b"3 STOP*00\n"))
    assert reply.kind == "ERR" and reply.fields[1] == "CHECKSUM"
    assert core.is_safe


def test_watchdog_stops_pumps_after_timeout_only_when_armed():
    now = [0.0]
    core = FirmwareCore(1, clock=lambda: now[0])
    _cmd(core, 1, "WDOG", 200)
    now[0] = 10.0
    assert core.tick() == []  # disarmed: nothing to stop
    _cmd(core, 2, "ARM")
    _cmd(core, 3, "SET", 300)
    now[0] += 0.15
    assert core.tick() == [] and core.duty == 0.3
    _cmd(core, 4, "PING")  # feeds the watchdog
    now[0] += 0.15
    assert core.tick() == []
    now[0] += 0.1
    events = core.tick()
    assert [P.parse_reply(e).fields for e in events] == [("WDOG",)]
    assert core.is_safe and core.watchdog_trips == 1


def test_readme_example_lines_carry_correct_checksums():
    import pathlib
    import re

    text = (pathlib.Path(__file__).resolve().parents[2] / "firmware" / "README.md").read_text()
    lines = re.findall(r"^(\d+ [A-Z]+[^*\n]*\*[0-9A-F]{2})", text, flags=re.M)
    assert len(lines) >= 3
    for line in lines:
        cmd, err = P.parse_command(line.encode() + b"\n")
        assert err is None, line
