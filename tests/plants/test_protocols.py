"""The data-collection protocols produce valid datasets of the stated sizes."""

import json

import numpy as np
import pytest

from koopjax.cli.main import main
from koopjax.config import load_config
from koopjax.data import moving_average, read_dataset, validate_dataset
from koopjax.plants.interface import INPUT_NAMES, STATE_NAMES
from koopjax.plants.protocols import build_specs, make_duties, run_protocol


def test_full_size_specs_match_the_paper():
    un = build_specs(load_config("configs/unloaded_offline.py"))
    assert len(un) == 32
    assert all(s.duties.shape == (32, 2) for s in un)  # 16 s at 2 Hz: 32 inputs, 33 rows
    modes = [s.modes[0] for s in un]
    assert modes.count("pressurise") == 16 and modes.count("depressurise") == 16
    assert all(np.all(s.duties == s.duties[0]) for s in un)  # constant PWM per set
    all_duties = np.concatenate([s.duties for s in un])
    assert all_duties.min() >= 0.20 and all_duties.max() <= 0.35
    assert len({tuple(s.duties[0]) for s in un}) == 16  # 4 x 4 grid per mode
    lo = build_specs(load_config("configs/loaded_offline.py"))
    assert [s.object_id for s in lo] == [1, 1, 1, 1, 2, 2, 3, 3]
    assert all(s.duties.shape == (25, 2) for s in lo)
    on = build_specs(load_config("configs/online_trials.py"))
    assert len(on) == 8 and {s.object_id for s in on} == {1} and all(s.duties.shape == (25, 2) for s in on)
    assert len({s.seed for s in un + lo + on}) == 48  # every trial has its own seed


@pytest.mark.parametrize("kind", ["constant", "ramp", "random_steps", "sine"])
def test_policies_stay_in_range(kind):
    cfg = load_config("configs/online_trials.py", [f"--config.policy.kind={kind}"])
    u = make_duties(cfg.policy.to_dict(), 40, np.random.default_rng(0))
    assert u.shape == (40, 2) and u.min() >= 0.20 and u.max() <= 0.35
    if kind == "random_steps":
        assert np.all(u[0] == u[3]) and len(np.unique(u[:, 0])) == 10


def test_unloaded_protocol_small(tmp_path):
    cfg = load_config("configs/unloaded_offline.py", ["--config.n_sets=4", "--config.duration_s=3.0"])
    out = run_protocol(cfg, tmp_path)
    raw = read_dataset(out["raw"])
    assert len(raw.trials) == 4 and all(t.num_samples == 7 for t in raw.trials)
    assert raw.state_names == STATE_NAMES and raw.input_names == INPUT_NAMES and raw.sample_time == 0.5
    assert [t.metadata["mode"] for t in raw.trials] == ["pressurise"] * 2 + ["depressurise"] * 2
    assert all(t.metadata["loaded"] is False and t.metadata["source"] == "simulator" for t in raw.trials)
    # depressurising sets start bent and open up: tip z falls back (more negative) over the set
    z = raw.trials[3].X[:, 2]
    assert z[0] > z[-1] + 5.0
    filt = read_dataset(out["filtered"])
    for r, f in zip(raw.trials, filt.trials):
        np.testing.assert_allclose(f.X, moving_average(r.X, 5))
        np.testing.assert_array_equal(f.U, r.U)
        assert f.metadata["filter"]["window"] == 5


def test_loaded_and_online_protocols_small(tmp_path):
    cfg = load_config("configs/loaded_offline.py", ["--config.trials=((1, 1), (3, 1))", "--config.samples=6",
                                                   "--config.hold_s=0.5"])
    raw = read_dataset(run_protocol(cfg, tmp_path / "l")["raw"])
    assert [t.metadata["object"] for t in raw.trials] == [1, 3] and all(t.num_samples == 6 for t in raw.trials)
    assert all(set(t.metadata["grasp"]) == {"success", "lifted_mm", "held_s", "reason"} for t in raw.trials)
    cfg = load_config("configs/online_trials.py", ["--config.n_trials=2", "--config.samples=5",
                                                  "--config.lift_test=false", "--config.sim.occlusion_rate=0.3"])
    raw = read_dataset(run_protocol(cfg, tmp_path / "o")["raw"])
    assert len(raw.trials) == 2 and all(t.num_samples == 5 and t.metadata["object"] == 1 for t in raw.trials)
    assert "grasp" not in raw.trials[0].metadata


def test_cli_simulate_with_plots(tmp_path, capsys):
    rc = main(["simulate", "--config", "configs/loaded_offline.py", "--out", str(tmp_path), "--plot", "--quiet",
               "--config.trials=((2, 1),)", "--config.samples=4", "--config.hold_s=0.5"])
    assert rc == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["trials"] == 1 and summary["rows"] == {"obj2_trial00": 4}
    assert validate_dataset(tmp_path / "raw").rows == {"obj2_trial00": 4}
    for fig in summary["figures"]:
        assert (tmp_path / fig.split("/")[-1]).stat().st_size > 10_000
    assert summary["scene_drawn_with"] in ("mujoco", "matplotlib")
    assert "results under" in capsys.readouterr().out


def test_cli_rejects_unknown_override(tmp_path, capsys):
    rc = main(["simulate", "--config", "configs/online_trials.py", "--out", str(tmp_path), "--config.nope=1"])
    assert rc == 1 and "nope" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.parametrize("name, trials, rows", [("unloaded_offline", 32, 33), ("loaded_offline", 8, 26),
                                                ("online_trials", 8, 26)])
def test_full_protocols_through_the_cli(tmp_path, name, trials, rows):
    assert main(["simulate", "--config", f"configs/{name}.py", "--out", str(tmp_path), "--quiet"]) == 0
    summary = validate_dataset(tmp_path / "raw")
    assert summary.num_trials == trials and set(summary.rows.values()) == {rows}
    if name == "unloaded_offline":
        assert validate_dataset(tmp_path / "filtered").num_trials == 32


def test_closed_loop_logging_with_trial_writer_matches_batch_trial(tmp_path):
    """A run loop logging each step with TrialWriter reproduces run_trial's logged trial."""
    from koopjax.data import TrialWriter
    from koopjax.plants.batch import TrialSpec, run_trial
    from koopjax.plants.sim import GripperSim

    duties = np.column_stack([np.linspace(0.2, 0.35, 6), np.full(6, 0.3)])
    ref = run_trial(GripperSim(occlusion_rate=0.2), TrialSpec("loop", duties, object_id=1, seed=4)).trial
    sim = GripperSim(occlusion_rate=0.2)
    obs = sim.reset(object_id=1, seed=4)
    with TrialWriter(tmp_path, "loop", state_names=STATE_NAMES, input_names=INPUT_NAMES,
                     sample_time=sim.sample_time, trial_metadata={"object": 1}) as log:
        for u in duties:
            applied = sim.clamp_duty(u)
            log.append(obs.t, obs.tips, applied)
            obs = sim.step(applied)
        log.append(obs.t, obs.tips, None)
    got = read_dataset(tmp_path).trials[0]
    np.testing.assert_array_equal(got.t, ref.t)
    np.testing.assert_array_equal(got.X, ref.X)  # NaN (occlusion) positions included
    np.testing.assert_array_equal(got.U, ref.U)
