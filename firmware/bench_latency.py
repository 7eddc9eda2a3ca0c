"""Round-trip latency per command through the real driver, host back end beside AVR back end,
in one run; the firmware's own time per command in simulated MCU cycles; both watchdogs as
timed on the simulated MCU.

    PYTHONPATH=$PWD python firmware/bench_latency.py [--n 200] [--out firmware/build/bench.json]

Not part of the test suite (it measures, it does not check). Needs g++ and the packages of
firmware/ci_setup.sh.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import tempfile
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "hardware"))

from firmware_boards import FIRMWARE, HostBoard, SimBoard, build_host  # noqa: E402

from koopjax.hardware.emulators.avr import F_CPU, build_firmware  # noqa: E402
from koopjax.hardware.programmable_air import ProgrammableAirBoard  # noqa: E402

COMMANDS = (("PING", ()), ("READ", ()), ("SET", (300,)), ("ID", ()))


def _driver(board, **kw):
    return ProgrammableAirBoard(board.path, 2, duty_min=0.2, duty_max=0.35, boot_timeout=0.5, reply_timeout=0.5, **kw)


def _summary(values_ms):
    v = np.asarray(values_ms)
    return {"median_ms": float(np.median(v)), "p95_ms": float(np.percentile(v, 95)), "max_ms": float(v.max()),
            "n": int(v.size)}


def round_trips(boards, n):
    """Wall-clock ms per driver.command, per back end and verb, interleaved so load hits all alike."""
    hosts = {name: _driver(b, watchdog_ms=5000) for name, b in boards.items()}
    times = {name: {verb: [] for verb, _ in COMMANDS} for name in boards}
    for host in hosts.values():
        host.arm()
    for _ in range(n):
        for name, host in hosts.items():
            for verb, args in COMMANDS:
                t0 = time.perf_counter()
                host.command(verb, *args)
                times[name][verb].append(1e3 * (time.perf_counter() - t0))
    for host in hosts.values():
        host.stop()
        host.close()
    return {name: {verb: _summary(v) for verb, v in per.items()} for name, per in times.items()}


def mcu_cycles_per_command(board, n):
    """Cycles from a command's '\\n' reaching the UART to its reply's first and last byte."""
    avr = board.avr
    host = _driver(board, watchdog_ms=5000)
    host.arm()
    out = {}
    for verb, args in COMMANDS:
        first, last = [], []
        for _ in range(n):
            k = len(avr.rx)
            host.command(verb, *args)
            avr.wait_for(lambda b: len(b.rx) > k and any(t.first > b.rx[k] for t in b.tx))
            rx = avr.rx[k]
            reply = next(t for t in avr.tx if t.first > rx)
            first.append(reply.first - rx)
            last.append(reply.end - rx)
        out[verb] = {"to_first_byte_cycles": int(np.median(first)), "to_last_byte_cycles": int(np.median(last)),
                     "to_first_byte_us": float(np.median(first)) * 1e6 / F_CPU,
                     "max_to_first_byte_cycles": int(np.max(first))}
    host.stop()
    host.close()
    return out


def watchdogs(build):
    """Software watchdog (silence -> vented pins) and hardware watchdog (hang -> reset), MCU ms."""
    ms = lambda cycles: 1e3 * cycles / F_CPU  # noqa: E731
    res = {}
    for wdog_ms in (250, 1000):
        board = SimBoard(build, board_id=2)
        host = _driver(board, watchdog_ms=wdog_ms)
        host.arm()
        host.set_duty(0.3)
        avr = board.avr
        avr.wait_for(lambda b: b.pins.valve == "BLOW")
        last_rx = avr.rx[-1]
        avr.wait_for(lambda b: b.pins.safe, timeout=wdog_ms / 1e3 + 2.0)
        tripped = next(p.cycle for p in avr.pin_log if p.cycle > last_rx and p.safe)
        res[f"software_{wdog_ms}ms"] = {"silence_to_vented_ms": ms(tripped - last_rx)}
        host.close()
        board.close()
    board = SimBoard(build, board_id=2)
    host = _driver(board, watchdog_ms=5000)
    host.arm()
    host.set_duty(0.3)
    avr = board.avr
    avr.wait_for(lambda b: b.pins.valve == "BLOW")
    avr.hang()
    avr.wait_for(lambda b: any(c == "watchdog" for _, c in b.resets), timeout=3.0)
    avr.wait_for(lambda b: b.pins.safe)
    reset = next(t for t, c in avr.resets if c == "watchdog")
    avr.wait_for(lambda b: any(t.first > reset and t.text.startswith("0 EVT BOOT") for t in b.tx))
    hung = avr.hangs[-1]
    reset = next(t for t, c in avr.resets if c == "watchdog")
    safe = next(p.cycle for p in avr.pin_log if p.cycle > reset and p.safe)
    boot = next(t.end for t in avr.tx if t.first > reset and t.text.startswith("0 EVT BOOT"))
    res["hardware_WDTO_500MS"] = {"hang_to_reset_ms": ms(reset - hung), "reset_to_vented_ms": ms(safe - reset),
                                  "reset_to_boot_line_ms": ms(boot - reset)}
    host.close()
    board.close()
    return res


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=200, help="commands of each verb per back end")
    parser.add_argument("--out", default=None, help="JSON file to write")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = pathlib.Path(tmp)
        proc = build_host(tmp / "kjpa_host")
        if proc.returncode != 0:
            raise SystemExit(proc.stderr)
        t0 = time.perf_counter()
        build = build_firmware(FIRMWARE, tmp / "avr")
        build_s = time.perf_counter() - t0
        result = {"avr_size": build.size_report, "avr_clean_build_s": build_s}
        boards = {"host": HostBoard(tmp / "kjpa_host", board_id=2), "avr": SimBoard(build, board_id=2)}
        try:
            result["round_trip"] = round_trips(boards, args.n)
            result["avr_pacing"] = boards["avr"].avr.stats()
            result["avr_mcu_time"] = mcu_cycles_per_command(boards["avr"], min(args.n, 50))
        finally:
            for b in boards.values():
                b.close()
        result["watchdogs_mcu"] = watchdogs(build)
    text = json.dumps(result, indent=2)
    print(text)
    if args.out:
        pathlib.Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        pathlib.Path(args.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
