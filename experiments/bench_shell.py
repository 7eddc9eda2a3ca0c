"""Per-step shell overhead of the rig loop: driver + mocap + logging, without the controller.

    PYTHONPATH=. python experiments/bench_shell.py [--steps 400]

Runs the real host driver against two firmware emulators (socket:// and pty), the real NatNet
client against the NatNet emulator (120 Hz, 3 labeled markers, 2 rigid bodies), and the real
``TrialWriter`` + shell log, and times each part per 2 Hz step (the sample-clock sleep is
excluded: it is what the overhead must fit inside). Target: total < 5 ms per step.
The emulators run in a child process (as real boards and Motive run outside the host's
Python process), so they do not compete for the measured process's GIL; they still share the
CPU cores.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import tempfile
import time

import numpy as np

from koopjax.data.dataset import TrialWriter
from koopjax.hardware.emulators.firmware import FirmwareEmulator
from koopjax.hardware.emulators.natnet_server import NatNetEmulator, Scene, default_tip_ids
from koopjax.hardware.natnet import NatNetClient, TipTracker
from koopjax.hardware.programmable_air import PneumaticBank, ProgrammableAirBoard
from koopjax.plants.interface import INPUT_NAMES, STATE_NAMES


def _serve(transport: str, rate_hz: float, urls, stop) -> None:
    emus = [FirmwareEmulator(i, transport=transport) for i in (1, 2)]
    nn = NatNetEmulator(rate_hz=rate_hz)
    nn.scene = Scene(np.array([[0.0, 40, -90], [-35, -20, -90], [35, -20, -90]]), np.array([0, 0, 0.3]),
                     np.array([0, 0, 0, 1.0]), np.array([0, 0, 0.05]))
    urls.put(([e.url for e in emus], nn.address))
    stop.wait()
    for e in emus:
        e.close()
    nn.close()


def bench(transport: str, steps: int, rate_hz: float, period: float) -> dict:
    ctx = mp.get_context("fork")
    urls, stop = ctx.Queue(), ctx.Event()
    child = ctx.Process(target=_serve, args=(transport, rate_hz, urls, stop), daemon=True)
    child.start()
    board_urls, natnet_address = urls.get(timeout=10)
    boards = [ProgrammableAirBoard(url, i + 1, duty_min=0.2, duty_max=0.35, boot_timeout=0.5)
              for i, url in enumerate(board_urls)]
    bank = PneumaticBank(boards, (0, 1), 0.2, 0.35)
    client = NatNetClient(natnet_address, stall_timeout=1.0)
    tracker = TipTracker(default_tip_ids(), plate_body_id=1, object_body_id=2)
    parts = {"boards": [], "mocap": [], "logging": []}
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:
        writer = TrialWriter(tmp, "bench", state_names=STATE_NAMES, input_names=INPUT_NAMES, sample_time=0.5)
        shell = open(f"{tmp}/shell.jsonl", "w")
        bank.arm()
        time.sleep(0.05)
        for k in range(steps):
            u = rng.uniform(0.2, 0.35, size=2)
            t0 = time.perf_counter()
            duty, pressures = bank.apply(u)
            t1 = time.perf_counter()
            time.sleep(period)  # frames pile up in the socket as they would during 0.5 s
            t2 = time.perf_counter()
            frame = client.latest()
            tips = tracker.tips(frame)
            t3 = time.perf_counter()
            writer.append(0.5 * k, tips, u)
            shell.write(json.dumps({"k": k, "duty": duty.tolist(), "pressures": pressures.tolist()}) + "\n")
            shell.flush()
            t4 = time.perf_counter()
            parts["boards"].append(t1 - t0)
            parts["mocap"].append(t3 - t2)
            parts["logging"].append(t4 - t3)
        writer.close()
        shell.close()
    bank.safe_stop()
    bank.close()
    client.close()
    stop.set()
    child.join(timeout=5)
    total = np.sum([np.array(v) for v in parts.values()], axis=0)
    out = {name: np.array(v) * 1e3 for name, v in parts.items()}
    out["total"] = total * 1e3
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--period", type=float, default=0.02,
                    help="seconds slept between send and mocap read (frames accumulate meanwhile)")
    ap.add_argument("--rate", type=float, default=120.0, help="NatNet emulator frame rate, Hz")
    args = ap.parse_args()
    print(f"per-step shell overhead, ms ({args.steps} steps, NatNet {args.rate:.0f} Hz, "
          f"{args.period * 1e3:.0f} ms between send and read; target total < 5 ms)")
    print(f"{'transport':<10} {'part':<8} {'mean':>7} {'p50':>7} {'p99':>7} {'max':>7}")
    for transport in ("socket", "pty"):
        res = bench(transport, args.steps, args.rate, args.period)
        for name, v in res.items():
            print(f"{transport:<10} {name:<8} {v.mean():7.3f} {np.percentile(v, 50):7.3f} "
                  f"{np.percentile(v, 99):7.3f} {v.max():7.3f}")
        mean, p99 = res["total"].mean(), np.percentile(res["total"], 99)
        print(f"{transport:<10} mean total {mean:.2f} ms: target < 5 ms {'met' if mean < 5 else 'NOT met'}; "
              f"p99 {p99:.2f} ms {'also under' if p99 < 5 else 'over'} 5 ms; a 2 Hz step has 500 ms")


if __name__ == "__main__":
    main()
