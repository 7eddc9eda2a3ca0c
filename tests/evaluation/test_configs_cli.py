"""Every shipped evaluation config at a tiny size through the CLI; bad input errors."""

import io
import json
import pathlib

import numpy as np
import pytest

from koopjax.cli.main import main
from koopjax.progress import Progress

CONFIGS = pathlib.Path(__file__).resolve().parents[2] / "koopjax" / "configs"
TINY = ["--config.lstm.num_steps=3", "--config.n_t=2,3"]
SHIPPED = ["table1", "errorbars", "design_sweep", "generic", "adaptive"]


def _tiny(name):
    extra = list(TINY)
    if name == "table1":  # LSTM and EDMDc run in the other configs and in test_sweep
        extra += ["--config.methods=acd_edmd,sindy,persistence"]
    if name == "generic":  # ACD over the 9 tip coordinates (2^9 · 2^2 features); SINDy/LSTM as above
        extra += ["--config.methods=acd_edmd,edmdc,persistence"]
    if name == "design_sweep":  # shrink the grid; the sweep tests cover the other dictionaries
        extra += ["--config.acd_edmd.dictionary=gripper,rbf", "--config.acd_edmd.order=1",
                  "--config.acd_edmd.coordinate=z", "--config.acd_edmd.seed=0", "--config.acd_edmd.ridge=0.001",
                  "--config.acd_edmd.prior=none,previous", "--config.edmdc.dictionary=identity",
                  "--config.selection.held_out=1"]
    return extra


def test_every_shipped_config_is_covered():
    shipped = {p.stem for p in CONFIGS.glob("*.py")}
    evaluation = {s for s in shipped if "get_config" in (CONFIGS / f"{s}.py").read_text()
                  and "from koopjax.evaluation.runner import base_config" in (CONFIGS / f"{s}.py").read_text()}
    assert evaluation == set(SHIPPED)


# table1 and errorbars also run in full in ``koopjax reproduce --quick`` (slow run); here in -m slow too
@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n in ("table1", "errorbars") else n
                                  for n in SHIPPED])
def test_shipped_config_tiny(name, tiny_sim, tmp_path, capsys):
    out = tmp_path / name
    rc = main(["evaluate", "--config", name, "--data", str(tiny_sim["online"]), "--train", str(tiny_sim["unloaded"]),
               "--out", str(out), "--quiet", *_tiny(name)])
    assert rc == 0, capsys.readouterr().err
    printed = capsys.readouterr().out
    assert f"under {out}" in printed
    modes = ["offline", "online"] if name in ("table1", "generic") else ["online"]
    for mode in modes:
        data = json.loads((out / f"{name}_{mode}.json").read_text())
        assert data["rows"] and all(r["trials"] == 3 for r in data["rows"] if r["overall_mse"] is not None)
        assert (out / f"{name}_{mode}.csv").is_file() and (out / f"{name}_{mode}.md").is_file()
    assert (out / f"{name}_online_errorbars.png").is_file()
    if name == "design_sweep":
        sel = json.loads((out / "design_sweep_selection.json").read_text())
        assert len(sel["held_out_trials"]) == 1 and sel["chosen"]["design"]


@pytest.mark.parametrize("override, message", [
    ("--config.nonsense=1", "'nonsense' is not a key"),
    ("--config.methods=acd_edmd,kalman", "unknown method 'kalman'"),
    ("--config.acd_edmd.dictionary=fourier", "unknown dictionary 'fourier'"),
    ("--config.states=x1,w7", "'w7'"),
    ("--config.n_t=50", "N_T = 50 is too large for trial"),
    ("--config.mode=offline", "training dataset"),
])
def test_bad_input_names_the_culprit(override, message, tiny_sim, tmp_path, capsys):
    rc = main(["evaluate", "--config", "errorbars", "--data", str(tiny_sim["online"]), "--out",
               str(tmp_path / "o"), override])
    assert rc == 1
    assert message in capsys.readouterr().err
    assert not (tmp_path / "o").exists()  # refused before any computation or output


def test_a_selection_split_that_leaves_no_held_out_trial_is_refused_before_any_sweep(tiny_sim, tmp_path, capsys):
    rc = main(["evaluate", "--config", "design_sweep", "--data", str(tiny_sim["online"]), "--out",
               str(tmp_path / "o"), "--config.selection.held_out=0.1", "--config.n_t=3"])
    assert rc == 1
    assert "selection.held_out=0.1 leaves 3 training and 0 held-out trials of 3" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_missing_columns_in_training_data(tiny_sim, tmp_path, capsys):
    from koopjax.data.dataset import read_dataset, write_dataset
    from koopjax.evaluation.sweep import select_columns

    ds = read_dataset(tiny_sim["unloaded"])
    fewer = select_columns(ds, ds.state_names, ds.input_names[:1])
    write_dataset(tmp_path / "train", fewer)
    rc = main(["evaluate", "--config", "table1", "--data", str(tiny_sim["online"]), "--train", str(tmp_path / "train"),
               "--out", str(tmp_path / "o")])
    assert rc == 1 and "input column(s) ['u2']" in capsys.readouterr().err


@pytest.mark.parametrize("name, command", [("grasp", "koopjax grasp"), ("rig", "koopjax run"),
                                           ("online_trials", "koopjax simulate")])
def test_a_config_of_another_command_is_refused_by_name(name, command, tiny_sim, tmp_path, capsys):
    rc = main(["evaluate", "--config", name, "--data", str(tiny_sim["online"]), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 1
    assert f"--config {name}: this is not an evaluation config" in err and f"it is run by {command}" in err
    assert "unknown config key" not in err and not (tmp_path / "o").exists()


def test_online_demo_reports_mean_median_worst_step_and_persistence_on_the_same_steps(tmp_path, capsys):
    from koopjax.plants.synthetic import synthetic_gripper_trajectory

    out = tmp_path / "demo"
    assert main(["online", "--out", str(out), "--n-t", "3,10", "--steps", "40", "--no-plot"]) == 0
    assert "median" in capsys.readouterr().out
    rows = json.loads((out / "online_mse.json").read_text())
    X, _ = synthetic_gripper_trajectory(np.random.default_rng(0), 40, noise_mm=0.05, hold=4)   # the demo's default
    for row, n_t in zip(rows, (3, 10)):
        persistence = np.mean((X[n_t + 1:] - X[n_t:-1]) ** 2)     # float64, on the steps the window predicts
        assert row["N_T"] == n_t and row["predictions"] == len(X) - n_t - 1
        assert row["persistence_mse_mm2"] == pytest.approx(persistence, rel=1e-9)
        assert row["median_se_mm2"] <= row["worst_se_mm2"] and row["mse_mm2"] <= row["worst_se_mm2"]
        assert n_t + 1 <= row["worst_step"] <= len(X) - 1
    assert (out / "online_mse.csv").read_text().splitlines()[0].startswith("N_T,mse_mm2,median_se_mm2")


def test_online_demo_says_it_needs_gripper_data(tmp_path, capsys):
    from koopjax.data.dataset import Dataset, Trial, write_dataset

    t = 0.5 * np.arange(10)
    trial = Trial("a", t, np.zeros((10, 2)), np.zeros((10, 1)), {})
    write_dataset(tmp_path / "ds", Dataset([trial], ("y", "d"), ("u",), 0.5, {}, {}))
    assert main(["online", "--data", str(tmp_path / "ds"), "--out", str(tmp_path / "o"), "--no-plot"]) == 1
    assert "needs 9 tip columns and 2 inputs" in capsys.readouterr().err


def test_adaptive_methods_are_online_rows_only(tiny_sim, tmp_path, capsys):
    out = tmp_path / "t1"
    rc = main(["evaluate", "--config", "table1", "--data", str(tiny_sim["online"]), "--train", str(tiny_sim["unloaded"]),
               "--out", str(out), "--quiet", *TINY, "--config.methods=acd_edmd,acd_edmd_prior,persistence"])
    assert rc == 0, capsys.readouterr().err
    methods = {mode: {r["method"] for r in json.loads((out / f"table1_{mode}.json").read_text())["rows"]}
               for mode in ("offline", "online")}
    assert methods["online"] == {"ACD-EDMD", "ACD-EDMD prior", "persistence"}
    assert methods["offline"] == {"ACD-EDMD", "persistence"}
    assert "online only" in (out / "table1_summary.md").read_text()


@pytest.mark.parametrize("command, says", [("run", True), ("grasp", True), ("evaluate", True), ("import", False)])
def test_help_says_how_to_override_config_keys_where_a_command_takes_them(command, says, capsys):
    with pytest.raises(SystemExit):
        main([command, "--help"])
    assert ("--config.KEY=VALUE" in capsys.readouterr().out) == says


class _Log(io.StringIO):
    """A log file: not a terminal."""


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def test_progress_redraws_one_line_on_a_terminal_and_prints_tenths_in_a_log():
    log, tty = _Log(), _Terminal()
    for stream in (log, tty):
        counter = Progress("trials", stream=stream)
        for done in range(1, 21):
            counter("grasp", done, 20)
    lines = log.getvalue().splitlines()
    assert "\r" not in log.getvalue()
    assert lines == [f"  grasp: {d}/20 trials" for d in range(2, 21, 2)]
    assert tty.getvalue().count("\r") == 20 and tty.getvalue().endswith("20/20 trials\n")
    quiet = _Log()
    Progress("trials", stream=quiet, enabled=False)("grasp", 20, 20)
    assert quiet.getvalue() == ""


def test_the_evaluation_sweep_s_progress_prints_tenths_in_a_log(monkeypatch):
    from koopjax.evaluation.runner import _progress

    log = _Log()
    monkeypatch.setattr("sys.stderr", log)
    fn = _progress("online", True)
    for done in range(1, 41):
        fn(done, 40, "acd_edmd/gripper")
    assert "\r" not in log.getvalue()  # a tqdm bar here piled its redraws into one line
    assert log.getvalue().splitlines() == [f"  online: {d}/40 items" for d in range(4, 41, 4)]
    assert _progress("online", False) is None


def test_online_demo_takes_a_folder_of_runs_as_evaluate_does(tmp_path, capsys):
    """--data of koopjax online reads what koopjax evaluate reads: koopjax run's out_dir too."""
    from koopjax.data.dataset import Dataset, Trial, write_dataset
    from koopjax.plants.interface import INPUT_NAMES, STATE_NAMES
    from koopjax.plants.synthetic import synthetic_gripper_trajectory

    runs = tmp_path / "runs"
    for k in range(2):
        X, U = synthetic_gripper_trajectory(np.random.default_rng(k), 20 + k, noise_mm=0.05, hold=4)
        trial = Trial("trial_00", 0.5 * np.arange(len(X)), X, np.vstack([U, np.full((1, 2), np.nan)]), {})
        write_dataset(runs / f"run_{k}", Dataset([trial], STATE_NAMES, INPUT_NAMES, 0.5, {}, {}))
    out = tmp_path / "o"
    assert main(["online", "--data", str(runs), "--trial", "run_1/trial_00", "--out", str(out), "--n-t", "3",
                 "--no-plot"]) == 0, capsys.readouterr().err
    assert f"trial 'run_1/trial_00' of {runs}: 21 steps" in capsys.readouterr().out
    assert json.loads((out / "online_mse.json").read_text())[0]["predictions"] == 21 - 3
    assert main(["online", "--data", str(runs), "--trial", "trial_00", "--out", str(out), "--no-plot"]) == 1
    assert "trials: run_0/trial_00, run_1/trial_00" in capsys.readouterr().err
    assert main(["online", "--data", str(tmp_path / "nope"), "--out", str(out), "--no-plot"]) == 1
    assert f"--data {tmp_path / 'nope'}: no such dataset directory" in capsys.readouterr().err


def test_a_folder_of_runs_is_evaluated_as_one_dataset(tiny_sim, tmp_path, capsys):
    """koopjax run writes one dataset per run: --data / --train take the folder of them."""
    import shutil

    for k in (0, 1):
        shutil.copytree(tiny_sim["online"], tmp_path / "runs" / f"run_{k}")
    out = tmp_path / "o"
    rc = main(["evaluate", "--config", "errorbars", "--data", str(tmp_path / "runs"), "--out", str(out), "--quiet",
               "--config.methods=acd_edmd,persistence", "--config.n_t=3"])
    assert rc == 0, capsys.readouterr().err
    rows = json.loads((out / "errorbars_online.json").read_text())["rows"]
    assert rows and all(r["trials"] == 6 for r in rows)  # 3 trials in each of the two runs


def test_a_missing_dataset_directory_names_its_flag(tmp_path, capsys):
    for flag in ("--data", "--train"):
        args = ["evaluate", "--data", str(tmp_path), "--out", str(tmp_path / "o"), flag, str(tmp_path / "nope")]
        assert main(args) == 1
        assert f"{flag} {tmp_path / 'nope'}: no such dataset directory" in capsys.readouterr().err
    log = tmp_path / "log.csv"
    log.write_text("t,y,u\n0,1,0\n")
    assert main(["evaluate", "--data", str(log), "--out", str(tmp_path / "o")]) == 1
    assert f"--data {log}: a file, not a dataset directory; turn a log into a dataset first: koopjax import" \
        in capsys.readouterr().err


@pytest.mark.parametrize("command, name, runs_it", [("simulate", "table1", "koopjax evaluate"),
                                                    ("simulate", "grasp", "koopjax grasp"),
                                                    ("grasp", "table1", "koopjax evaluate"),
                                                    ("grasp", "online_trials", "koopjax simulate")])
def test_simulate_and_grasp_refuse_another_command_s_config_by_name(command, name, runs_it, tmp_path, capsys):
    """Before: a 35-line traceback ending in KeyError 'sim' / 'protocol' / 'offline'."""
    args = [command, "--config", name, "--out", str(tmp_path / "o")] + (["--quick"] if command == "grasp" else [])
    assert main(args) == 1
    err = capsys.readouterr().err
    assert f"config {name}: not a koopjax {command} config" in err and f"it is run by {runs_it}" in err
    assert "Traceback" not in err


def test_ctrl_c_in_a_command_exits_130_in_one_line(monkeypatch, capsys):
    import koopjax.cli.evaluate as evaluate_cli

    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(evaluate_cli, "run", interrupted)
    assert main(["evaluate", "--data", "x", "--out", "y"]) == 130
    assert capsys.readouterr().err.strip() == "koopjax evaluate: interrupted (Ctrl-C); results written so far are kept"


def test_reproduce_skip_simulate_needs_an_earlier_run_s_datasets(tmp_path, capsys):
    rc = main(["reproduce", "--quick", "--quiet", "--out", str(tmp_path / "r"),
               "--skip", "simulate,table1,errorbars,table2,selection,grasp"])
    assert rc == 1
    assert "--skip simulate: no dataset of an earlier run at" in capsys.readouterr().err


def test_run_refuses_a_config_that_is_not_a_run_config_before_its_overrides(capsys):
    """Before: "'steps' is not a key of sim" — the override was checked against the wrong config."""
    assert main(["run", "--plant", "sim", "--config", "sim", "--config.steps=10"]) == 1
    err = capsys.readouterr().err
    assert "config sim: not a koopjax run config" in err and "simulator's parameter block" in err
