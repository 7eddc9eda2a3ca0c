"""Configs and the paper reference ship inside the package and load from any directory."""

import json
import os
import pathlib
import subprocess
import sys

import pytest

from koopjax.config import load_config, packaged_config_names, resolve_config
from koopjax.data.paper import load_paper_reference, paper_reference_file
from koopjax.errors import ConfigError

SHARED_REFERENCE = pathlib.Path("/work/shared/paper_reference.json")
CHECKOUT = pathlib.Path(__file__).resolve().parents[2]


def test_packaged_paper_reference_equals_the_shared_one():
    if not SHARED_REFERENCE.is_file():
        pytest.skip(f"{SHARED_REFERENCE} is absent here")
    assert load_paper_reference() == json.loads(SHARED_REFERENCE.read_text())


def test_paper_reference_has_the_tables_reports_read():
    ref = load_paper_reference()
    assert ref["table_III_grasp_success_rate"]["objects"] == [1, 2, 3, 4, 5, 6]
    assert set(ref) >= {"table_I_prediction_mse", "table_II_training_time_per_step_s", "setup", "source"}


def test_explicit_paper_reference_must_exist(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        paper_reference_file(tmp_path / "nope.json")


def test_every_shipped_config_loads_by_name_and_by_documented_path(tmp_path, monkeypatch):
    names = packaged_config_names()
    assert {"grasp", "table1", "errorbars", "design_sweep", "sim", "rig", "emulated"} <= set(names)
    monkeypatch.chdir(tmp_path)  # no configs/ folder here: the shipped modules must answer
    for name in names:
        assert resolve_config(name).module == f"koopjax.configs.{name}"
        a, b = load_config(name), load_config(f"configs/{name}.py")
        assert a.to_dict() == b.to_dict(), name


def test_a_path_wins_over_a_shipped_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "configs").mkdir()
    (tmp_path / "configs" / "grasp.py").write_text(
        "from koopjax.configs.grasp import get_config as _base\n\n"
        "def get_config():\n    c = _base()\n    c.trials = 3\n    return c\n")
    assert resolve_config("configs/grasp.py").path == pathlib.Path("configs/grasp.py")
    assert load_config("configs/grasp.py").trials == 3
    assert load_config("grasp").trials == 10


def test_unknown_config_names_the_shipped_ones(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ConfigError, match=r"'grsap' not found.*shipped: .*grasp"):
        load_config("grsap")
    with pytest.raises(ConfigError, match="not found"):
        load_config("elsewhere/grasp.py")  # a path into another folder is never a shipped name


def test_top_level_configs_is_the_package_folder():
    top = CHECKOUT / "configs"
    if not top.exists():
        pytest.skip("not a checkout")
    assert top.resolve() == (CHECKOUT / "koopjax" / "configs").resolve()


def test_library_reads_no_source_tree_file(tmp_path):
    """The package alone (copied away from the checkout), run from an empty directory."""
    import shutil

    site, empty = tmp_path / "site", tmp_path / "empty"
    shutil.copytree(CHECKOUT / "koopjax", site / "koopjax", ignore=shutil.ignore_patterns("__pycache__"))
    empty.mkdir()
    code = ("import koopjax, pathlib; assert pathlib.Path(koopjax.__file__).parent.parent == pathlib.Path(%r); "
            "from koopjax.control.factory import default_config; from koopjax.data.paper import "
            "load_paper_reference; c = default_config(); assert c.mpc.horizon > 0; "
            "assert load_paper_reference()['table_III_grasp_success_rate']['objects']" % str(site))
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["PYTHONPATH"] = str(site)
    proc = subprocess.run([sys.executable, "-c", code], cwd=empty, env=env, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]


def test_reproduce_and_grasp_read_the_packaged_reference(tmp_path):
    from koopjax.cli.reproduce import find_paper_reference
    from koopjax.evaluation.grasping import find_paper_reference as grasp_reference

    path, message = find_paper_reference(None)
    assert json.loads(path.read_text()) == load_paper_reference() and message == str(path)
    assert str(grasp_reference(None)) == str(path)
    path, message = find_paper_reference(str(tmp_path / "missing.json"))
    assert path is None and "does not exist" in message
