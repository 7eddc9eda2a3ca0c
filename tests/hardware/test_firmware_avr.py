"""The ATmega328P build on a simulated MCU (simavr), driven by the real host driver.

What only the real target shows: the build fits the Nano, the pressure read follows the
sensor's analog input through the library's numbering, the DTR-style reset and the boot
announcement, the EEPROM id across resets, and both watchdogs timed on the MCU's own clock
(simulated cycles, 16 per microsecond). Every fault test reads "pumps off and vented" from
the simulated pins.

Skips locally when the Debian packages are missing (the message says how to install them);
fails instead when ``CI`` is set.
"""

import json
import re
import subprocess
import time

import numpy as np
import pytest

from hw_fakes import REPLY_TIMEOUT, WAIT_S
from firmware_boards import FIRMWARE, SKETCH, avr_build, require_avr_tools  # noqa: F401
from koopjax.errors import HardwareError
from koopjax.hardware import protocol as P
from koopjax.hardware.emulators.avr import F_CPU, AvrBoard
from koopjax.hardware.programmable_air import ProgrammableAirBoard

FLASH_MAX, SRAM_MAX = 30720, 2048  # ATmega328P: 32 KiB flash less the 2 KiB bootloader; 2 KiB SRAM
WDT_OSC_HZ = 128_000  # the AVR watchdog oscillator (nominal)
HW_WATCHDOG_S = (2048 << 5) / WDT_OSC_HZ  # WDTO_500MS: prescaler 5 = 64K oscillator cycles


def _ms(cycles):
    return 1000.0 * cycles / F_CPU


@pytest.fixture
def sim(avr_build):
    boards = []

    def start(board_id=2, **kw):
        boards.append(AvrBoard(board_id, build=avr_build, **kw))
        return boards[-1]

    yield start
    for b in boards:
        b.close()
    assert [e for b in boards for e in b.errors] == []  # the harness saw no crash, no bad command


def _open(board, board_id=2, **kw):
    # simavr keeps the MCU's clock at wall pace, so a watchdog that is not what a test is about
    # gets the protocol's longest limit, and replies get the suite's load-proof timeout
    kw.setdefault("reply_timeout", REPLY_TIMEOUT)
    kw.setdefault("watchdog_ms", 5000)
    kw.setdefault("boot_timeout", 5.0)  # EVT BOOT follows the reset on open; a starved simavr sends it late
    return ProgrammableAirBoard(board.url, board_id, duty_min=0.2, duty_max=0.35, **kw)


def _make(*args):
    return subprocess.run(["make", "-s", "-C", str(FIRMWARE), *args], capture_output=True, text=True)


def test_build_fits_the_nano(avr_build):
    m = re.search(r"flash (\d+) / (\d+) B .* static SRAM (\d+) / (\d+) B", avr_build.size_report)
    assert m, avr_build.size_report
    flash, fmax, sram, smax = map(int, m.groups())
    assert (fmax, smax) == (FLASH_MAX, SRAM_MAX)
    assert 0 < flash <= FLASH_MAX and 0 < sram <= SRAM_MAX
    # the size check itself: the same build against a smaller budget fails
    build = avr_build.elf.parents[1]
    proc = _make(f"BUILD={build}", f"FLASH_MAX={flash - 1}", "size")
    assert proc.returncode != 0 and "flash budget exceeded" in proc.stderr
    proc = _make(f"BUILD={build}", f"SRAM_MAX={sram + 100}", "size")
    assert proc.returncode != 0 and "leaves less than 256 B of stack" in proc.stderr


def test_avr_build_refuses_a_sensor_number_the_library_lacks(tmp_path):
    require_avr_tools()
    bad = tmp_path / "koopjax_pa.ino"
    bad.write_text(SKETCH.read_text().replace("#define PRESSURE_SENSOR 1\n", "#define PRESSURE_SENSOR 0\n"))
    proc = _make(f"BUILD={tmp_path / 'build'}", f"SKETCH={bad}", "all")
    assert proc.returncode != 0 and "numbers its pressure sensors 1..3" in proc.stderr


def _kpa_oracle(counts, build):
    # the sketch's arithmetic in float32 ((raw - ATM_RAW) * KPA_PER_COUNT), then 0.1 kPa
    return float(np.float32(counts - build.atm_raw) * np.float32(build.kpa_per_count))


def test_pressure_read_follows_the_sensor_input(sim, avr_build):
    board = sim(adc_counts=560)
    host = _open(board)
    assert host.read_pressure() == pytest.approx(_kpa_oracle(560, avr_build), abs=0.05 + 1e-6)
    board.set_adc(1000, channel=2)  # sensor 2 (A2) is not the board's sensor: no effect
    board.set_adc(0, channel=5)
    for counts in (100, 300, 508, 777, 1023):
        board.set_adc(counts)
        assert host.read_pressure() == pytest.approx(_kpa_oracle(counts, avr_build), abs=0.05 + 1e-6), counts
    host.arm()
    board.set_pressure_kpa(12.0)  # through the sketch's calibration, as the emulated rig does
    one_count = avr_build.kpa_per_count / 2 + 0.05  # rounding to a count, then to 0.1 kPa
    assert host.set_duty(0.3) == pytest.approx(12.0, abs=one_count)
    host.stop()
    assert board.wait_for(lambda b: b.pins.safe)
    host.close()


def test_opening_the_port_resets_the_mcu_and_it_announces_itself(sim):
    board = sim(board_id=2)
    assert board.wait_for(lambda b: [c for _, c in b.resets] == ["power"])
    host = _open(board)
    assert board.wait_for(lambda b: [c for _, c in b.resets] == ["power", "open"])
    open_cycle = board.resets[-1][0]
    assert board.wait_for(lambda b: any(t.first > open_cycle for t in b.tx))
    boots = [t for t in board.tx if t.text.startswith("0 EVT BOOT") and t.first > open_cycle]
    assert [P.parse_reply((t.text + "\n").encode()) for t in boots] == [P.Reply(0, "EVT", ("BOOT", "2"))]
    assert board.pins.safe
    host.arm()
    host.set_duty(0.3)
    assert board.wait_for(lambda b: b.pins.valve == "BLOW" and b.pins.pump == 300 * 255 // 1000)
    board.reset()  # the reset line, with the pump running
    assert board.wait_for(lambda b: b.resets[-1][1] == "command" and b.pins.safe)
    with pytest.raises(HardwareError, match="NOT_ARMED"):
        host.set_duty(0.3)  # the board came back disarmed
    assert P.Reply(0, "EVT", ("BOOT", "2")) in host.events
    assert board.pins.safe
    host.close()


def test_eeprom_id_persists_across_resets(sim):
    board = sim(board_id=None)  # a fresh board
    host = _open(board, board_id=0)
    assert host.command("ID").fields[2] == "0"
    host.command("SETID", 2)
    assert (board.eeprom(0), board.eeprom(1)) == (2, 0x4B)
    board.reset()
    assert board.wait_for(lambda b: b.resets[-1][1] == "command" and b.pins.safe)
    assert host.command("ID").fields[2] == "2"
    host.close()
    n_resets = len(board.resets)
    host = _open(board, board_id=2)  # re-opening resets it again (DTR)
    assert board.wait_for(lambda b: [c for _, c in b.resets[n_resets:]] == ["open"])
    host.close()


def test_software_watchdog_vents_on_silence_timed_on_the_mcu(sim):
    board = sim()
    wdog_ms = 250
    host = _open(board, watchdog_ms=wdog_ms)
    host.arm()
    host.set_duty(0.3)
    assert board.wait_for(lambda b: b.pins.valve == "BLOW")
    last_rx = board.rx[-1]
    assert board.wait_for(lambda b: b.pins.safe, timeout=WAIT_S)
    tripped = next(p.cycle for p in board.pin_log if p.cycle > last_rx and p.safe)
    # millis() - last_cmd > wdog_ms, with last_cmd taken ~1 ms after the line arrived
    assert wdog_ms < _ms(tripped - last_rx) < wdog_ms + 3.0
    assert P.parse_reply(host._readline(time.monotonic() + WAIT_S)) == P.Reply(0, "EVT", ("WDOG",))
    host.close()


def test_hardware_watchdog_resets_a_hung_mcu_into_the_vented_state(sim):
    board = sim()
    host = _open(board, watchdog_ms=3000)  # the software watchdog cannot act: the sketch is hung
    host.arm()
    host.set_duty(0.3)
    assert board.wait_for(lambda b: b.pins.pump > 0 and b.pins.valve == "BLOW")
    board.hang()
    assert board.wait_for(lambda b: b.hangs)
    assert board.wait_for(lambda b: any(c == "watchdog" for _, c in b.resets), timeout=WAIT_S)
    hung, reset = board.hangs[-1], next(t for t, c in board.resets if c == "watchdog")
    # until the reset, the hung MCU held its pins: pump on, blowing
    assert all(p.pump > 0 and p.valve == "BLOW" for p in board.pin_log if hung <= p.cycle < reset)
    # the timeout counts from the sketch's last wdt_reset(), which the idle loop makes at
    # least once per 1.024 ms timer tick before the hang
    assert 1000.0 * HW_WATCHDOG_S - 1.1 < _ms(reset - hung) <= 1000.0 * HW_WATCHDOG_S + 0.01
    assert board.wait_for(lambda b: b.pins.safe)
    safe_at = next(p.cycle for p in board.pin_log if p.cycle > reset and p.safe)
    assert _ms(safe_at - reset) < 2.0  # no bootloader in the simulation: setup() vents at once
    assert board.wait_for(lambda b: any(t.text.startswith("0 EVT BOOT 2") and t.first > reset for t in b.tx))
    with pytest.raises(HardwareError, match="NOT_ARMED"):
        host.set_duty(0.3)
    # it stays up: the sketch re-arms the watchdog and feeds it (no reset loop)
    assert not board.wait_for(lambda b: sum(c == "watchdog" for _, c in b.resets) > 1, timeout=1.2)
    assert board.pins.safe
    host.close()


def test_every_command_is_answered_within_two_ms_of_mcu_time(sim):
    board = sim()
    host = _open(board)
    host.arm()
    for verb, args in [("PING", ()), ("READ", ()), ("SET", (300,)), ("VALVE", ("HOLD",)), ("ID", ())]:
        n_rx = len(board.rx)
        host.command(verb, *args)
        assert board.wait_for(lambda b: len(b.rx) > n_rx and any(t.first > b.rx[n_rx] for t in b.tx))
        rx = board.rx[n_rx]
        reply = next(t for t in board.tx if t.first > rx)
        assert 0 < _ms(reply.first - rx) < 2.0, (verb, reply)
    host.stop()
    assert board.wait_for(lambda b: b.pins.safe)
    host.close()


def test_koopjax_run_emulated_runs_the_avr_firmware(avr_build, tmp_path, capsys):
    pytest.importorskip("koopjax.plants.sim")
    from koopjax.cli.main import main
    from koopjax.data.dataset import read_dataset

    code = main(["run", "--plant", "emulated", "--config", "configs/emulated.py", "--config.steps=4",
                 "--config.emulator.time_scale=10", f"--config.out_dir={tmp_path}", "--config.hold_s=1.0",
                 "--config.emulator.firmware=avr", f"--config.emulator.firmware_dir={FIRMWARE}"])
    out = capsys.readouterr().out
    assert code == 0, out
    run_dir = next(tmp_path.glob("run_*"))
    trial = read_dataset(run_dir).trial("trial_00")
    assert trial.num_samples == 5 and "4 steps" in out and "lift:" in out
    # the chamber pressures the physics produced reached the driver through the MCU's ADC
    records = [json.loads(line) for line in (run_dir / "shell" / "trial_00.jsonl").read_text().splitlines()]
    steps = [r for r in records if "k" in r]          # the control steps (then the lift samples, the outcome)
    assert len(steps) == 4 and max(max(s["pressures"]) for s in steps) > 1.0
