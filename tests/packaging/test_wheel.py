"""The wheel as a user installs it: built, installed into a fresh venv outside the checkout,
run from an empty directory (``wheel_check.sh`` does the work and says what failed)."""

import os
import pathlib
import subprocess
import sys

import pytest

SCRIPT = pathlib.Path(__file__).with_name("wheel_check.sh")


@pytest.mark.slow
def test_wheel_installs_and_runs_from_an_empty_directory(tmp_path):
    work = tmp_path / "wheel"
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["PYTHON"] = sys.executable  # a venv's interpreter still makes an isolated venv
    proc = subprocess.run(["bash", str(SCRIPT), str(work)], env=env, capture_output=True, text=True, timeout=3600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "wheel_check: passed" in proc.stdout
    for phase in ("reproduce", "grasp", "import", "evaluate"):
        assert f"wheel_check: {phase} ok" in proc.stdout
    assert (work / "run" / "rep" / "REPORT.md").is_file()
