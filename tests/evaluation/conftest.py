"""Fixtures of the evaluation tests: synthetic gripper-like trials and a tiny simulated dataset."""

import numpy as np
import pytest

from koopjax.data.dataset import Dataset, Trial, default_units
from koopjax.plants.interface import INPUT_NAMES, STATE_NAMES


def gripper_trial(rng, rows, noise=0.05):
    """A smooth nonlinear 3-finger-like trajectory: ``X (rows, 9)`` mm, ``U (rows, 2)`` duties.

    ``z_i`` relaxes toward a duty-dependent bend; ``x_i``, ``y_i`` follow the arc. The last
    input row is NaN, as in the logged format.
    """
    U = rng.uniform(0.2, 0.35, (rows, 2))
    X = np.zeros((rows, 9))
    bend = rng.uniform(0.15, 0.3, 3)
    for t in range(rows):
        X[t] = np.concatenate([[40 * np.cos(1.5 * b), 40 * np.sin(1.5 * b), -80 + 30 * b] for b in bend])
        target = np.array([U[t, 0], U[t, 1], U[t, 0]]) * 2.5
        bend = bend + 0.4 * (target - bend) + 0.05 * bend * (target - bend)
    X = X + noise * rng.normal(size=X.shape)
    U[-1] = np.nan
    return X, U


def synthetic_dataset(seed=0, lengths=(14, 11, 16), nan_rows=((0, 7), (2, 11)), nan_inputs=((1, 4),)):
    """A dataset of gripper-like trials of unequal lengths with occluded samples."""
    rng = np.random.default_rng(seed)
    trials = []
    for i, rows in enumerate(lengths):
        X, U = gripper_trial(rng, rows)
        for tr, r in nan_rows:
            if tr == i:
                X[r, 3:6] = np.nan  # finger 2's marker occluded
        for tr, r in nan_inputs:
            if tr == i:
                U[r] = np.nan
        trials.append(Trial(f"trial{i}", 0.5 * np.arange(rows), X, U, {"object": 1}))
    return Dataset(trials, STATE_NAMES, INPUT_NAMES, 0.5, default_units(STATE_NAMES, INPUT_NAMES), {})


@pytest.fixture
def synthetic():
    return synthetic_dataset()


@pytest.fixture
def unoccluded():
    return synthetic_dataset(nan_rows=(), nan_inputs=())


@pytest.fixture(scope="session")
def tiny_sim(tmp_path_factory):
    """Tiny datasets from the MuJoCo simulator: 3 online grasps (12 rows), 2 unloaded sets (9 rows)."""
    from koopjax.config import load_config
    from koopjax.plants.protocols import run_protocol

    root = tmp_path_factory.mktemp("sim")
    on = load_config("online_trials", ["--config.n_trials=3", "--config.samples=12", "--config.lift_test=false",
                                       "--config.threads=2"])
    un = load_config("unloaded_offline", ["--config.n_sets=2", "--config.duration_s=4.0", "--config.threads=2"])
    online = run_protocol(on, root / "online")["raw"]
    unloaded = run_protocol(un, root / "unloaded")["filtered"]
    return {"online": online, "unloaded": unloaded}
