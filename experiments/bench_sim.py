"""Speed of the gripper simulator: physics steps per second, one 30 s grasp trial, and the
32-set unloaded protocol on 1 and 2 threads, measured side by side in one run.

Targets (issue 3): one 30 s trial in under 1 s of CPU time at the 2 ms physics step; the
32-set unloaded protocol in under 30 s on 2 cores.

Run: ``cd <repo> && PYTHONPATH=. python experiments/bench_sim.py [--repeats 3] [--grasp-matrix]``

``--grasp-matrix`` also prints which objects a constant-duty grasp holds through the lift test
(objects x plates x duties, 3 seeds each): a description of the simulator's physics, not a
reproduction of any table (the paper's grasps were closed-loop MPC).
"""

from __future__ import annotations

import argparse
import time

import mujoco
import numpy as np

from koopjax.config import load_config
from koopjax.plants.batch import run_trials
from koopjax.plants.protocols import build_specs, sim_params_from_config
from koopjax.plants.sim import GripperSim


def _timed(fn, repeats):
    walls, cpus = [], []
    for _ in range(repeats):
        w, c = time.perf_counter(), time.process_time()
        fn()
        walls.append(time.perf_counter() - w)
        cpus.append(time.process_time() - c)
    return min(walls), min(cpus)


def grasp_trial_30s(sim: GripperSim, object_id: int = 1, plate: str = "symmetric"):
    """Approach, 25 s of control steps at 2 Hz, a 2 s lift and a 3 s hold: 30 s after t = 0."""
    sim.reset(object_id=object_id, plate=plate, seed=0)
    duties = np.linspace(0.20, 0.30, 50)
    for u in duties:
        sim.step([u, u])
    return sim.lift_test([0.30, 0.30], hold_s=3.0)


def grasp_matrix(duties=(0.25, 0.30, 0.35), seeds=(0, 1, 2), grasp_s: float = 10.0) -> None:
    """Prints held/total for each object, plate and constant duty."""
    sim = GripperSim()
    print(f"constant-duty grasp ({grasp_s:g} s), then lift {sim.params.arm.lift_mm:g} mm and hold 3 s; "
          f"held / {len(seeds)} seeds")
    print("| object | " + " | ".join(f"{p[:4]} {d:.2f}" for p in ("symmetric", "asymmetric") for d in duties) + " |")
    print("|---" * (1 + 2 * len(duties)) + "|")
    for oid, spec in sorted(sim.objects.items()):
        cells = []
        for plate in ("symmetric", "asymmetric"):
            for duty in duties:
                held = 0
                for seed in seeds:
                    sim.reset(object_id=oid, plate=plate, seed=seed)
                    sim.advance(grasp_s, [duty, duty])
                    held += sim.lift_test([duty, duty]).success
                cells.append(f"{held}/{len(seeds)}")
        print(f"| {oid} {spec.name} | " + " | ".join(cells) + " |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--grasp-matrix", action="store_true")
    args = ap.parse_args()
    if args.grasp_matrix:
        grasp_matrix()

    sim = GripperSim()
    rows = []
    # Raw MuJoCo stepping of the loaded model (object 1 in the grasp) and the plant step.
    sim.reset(object_id=1, seed=0)
    sim.advance(5.0, [0.3, 0.3])
    n = 5000
    wall, cpu = _timed(lambda: mujoco.mj_step(sim.model, sim.data, nstep=n), args.repeats)
    rows.append(("mj_step, grasping object 1", f"{n} steps", wall, cpu, f"{n / cpu:,.0f} steps/CPU-s"))
    sim.reset(object_id=None, seed=0)
    wall, cpu = _timed(lambda: [sim.step([0.3, 0.3]) for _ in range(20)], args.repeats)
    rows.append(("GripperSim.step, unloaded", "20 x 0.5 s", wall, cpu, f"{20 * 250 / cpu:,.0f} steps/CPU-s"))
    sim.reset(object_id=3, seed=0)
    wall, cpu = _timed(lambda: [sim.step([0.3, 0.3]) for _ in range(20)], args.repeats)
    rows.append(("GripperSim.step, object 3", "20 x 0.5 s", wall, cpu, f"{20 * 250 / cpu:,.0f} steps/CPU-s"))
    for oid in (1, 3, 6):
        wall, cpu = _timed(lambda: grasp_trial_30s(sim, oid), args.repeats)
        rows.append((f"30 s grasp trial, object {oid}", "target < 1 s CPU", wall, cpu,
                     "meets target" if cpu < 1.0 else "MISSES target"))
    config = load_config("configs/unloaded_offline.py")
    specs = build_specs(config)
    params = sim_params_from_config(config)
    for threads in (1, 2):
        wall, cpu = _timed(lambda: run_trials(specs, threads=threads, params=params), max(1, args.repeats - 1))
        rows.append((f"unloaded protocol (32 x 16 s), {threads} thread(s)", "target < 30 s wall", wall, cpu,
                     "meets target" if wall < 30.0 else "MISSES target"))

    print(f"timestep {sim.params.timestep_s * 1e3:g} ms; best of {args.repeats}; wall and process CPU seconds "
          "(process CPU sums both threads; on a shared machine wall time includes waiting for a core)")
    print(f"| {'case':<46} | {'size':<18} | {'wall s':>8} | {'CPU s':>8} | {'note':<20} |")
    print(f"|{'-' * 48}|{'-' * 20}|{'-' * 10}|{'-' * 10}|{'-' * 22}|")
    for name, size, wall, cpu, note in rows:
        print(f"| {name:<46} | {size:<18} | {wall:8.3f} | {cpu:8.3f} | {note:<20} |")


if __name__ == "__main__":
    main()
