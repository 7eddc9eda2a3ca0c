"""Table II timing helper, and the whole ``reproduce --quick`` (slow)."""

import re

import numpy as np
import pytest

from koopjax.evaluation.timing import timing_markdown, training_time_per_step


def test_training_time_rows(synthetic):
    X, U = synthetic.trials[0].pairs()
    rows = training_time_per_step(X, U, methods=("acd_edmd", "sindy"), n_t=(3,), repeats=1, lstm_steps=2)
    assert [(r.method, r.n_t) for r in rows] == [("acd_edmd", 3), ("sindy", 3)]
    assert all(r.fit_s > 0 and r.loop_s > 0 and r.calls == X.shape[0] - 1 - 3 for r in rows)
    md = timing_markdown(rows, {"N_T": [3], "ACD-EDMD": [0.00028], "SINDy": [0.026]})
    assert "| ACD-EDMD |" in md and "0.28 ms" in md and "26 ms" in md


def test_grasp_methods_adaptive_row_or_loud_error():
    from koopjax.cli.reproduce import ADAPTIVE_GRASP, grasp_methods
    from koopjax.errors import ConfigError

    available = ("online_acd_edmd", "open_loop", "offline_acd_edmd", ADAPTIVE_GRASP)
    assert grasp_methods(available, ("open_loop", "offline_acd_edmd")) == (
        "open_loop", "offline_acd_edmd", ADAPTIVE_GRASP)
    assert grasp_methods(available, ("open_loop", ADAPTIVE_GRASP)) == ("open_loop", ADAPTIVE_GRASP)
    with pytest.raises(ConfigError, match=ADAPTIVE_GRASP):
        grasp_methods(available[:3], ("open_loop",))


@pytest.mark.slow
def test_reproduce_quick(tmp_path):
    from koopjax.cli.main import main

    out = tmp_path / "rep"
    assert main(["reproduce", "--quick", "--out", str(out), "--quiet"]) == 0
    report = (out / "REPORT.md").read_text()
    for heading in ("## Table I", "## Table II", "error-bar figure", "## Model selection", "## Table III"):
        assert heading in report
    assert (out / "figures" / "errorbars.png").is_file()
    assert "| ACD-EDMD (ACD-EDMD gripper[z]^1) | offline_unloaded |" in report
    _check_adaptive_rows(report)
    # a second run that skips everything reuses the datasets and says what it did not run
    index = out / "data" / "online" / "raw" / "dataset.json"
    stamp = index.stat().st_mtime_ns
    skip = "simulate,table1,errorbars,table2,selection,grasp"
    assert main(["reproduce", "--quick", "--out", str(out), "--quiet", "--skip", skip]) == 0
    again = (out / "REPORT.md").read_text()
    assert index.stat().st_mtime_ns == stamp
    assert f"--skip {skip}" in again and again.count("Not run: skipped") == 5, again
    assert "The datasets are an earlier run's" in again


def _numbers(cell: str) -> list:
    return [float(v) for v in re.findall(r"[-+]?(?:\d+\.?\d*(?:e[-+]?\d+)?|nan|inf)", cell)]


def _rows(report: str, section: str, start: str) -> list:
    """Table lines of ``section`` (a heading's text) that begin with ``| start``, split into cells."""
    body = report.split(section, 1)[1].split("\n## ", 1)[0]
    return [[c.strip() for c in line.strip().strip("|").split("|")]
            for line in body.splitlines() if line.startswith(f"| {start}")]


def _check_adaptive_rows(report: str) -> None:
    """The adaptive rows of Table I, the error-bar table and Table III exist and hold finite numbers."""
    from koopjax.cli.reproduce import ADAPTIVE_ROWS
    from koopjax.evaluation.designs import Design
    from koopjax.evaluation.grasping import METHOD_LABELS

    plain = _rows(report, "## Table I", "ACD-EDMD (")
    assert any(r[1] == "online, N_T = 5" for r in plain), "the plain Alg. 1 online row is gone"
    for method in ADAPTIVE_ROWS:
        name = Design(method=method).display_method
        t1 = [r for r in _rows(report, "## Table I", f"{name} (") if r[1] == "online, N_T = 5"]
        assert len(t1) == 1, f"Table I: no single online row for {name}"
        mse = _numbers(t1[0][2])
        assert len(mse) == 9 and np.all(np.isfinite(mse)) and min(mse) >= 0, (name, t1[0][2])
        eb = _rows(report, "(the paper's error-bar figure)", f"{name} |")
        assert sorted(r[2] for r in eb) == ["10", "3", "5"], f"error-bar table: {name} rows {eb}"
        for r in eb:
            mse = _numbers(" ".join(r[3:6]))
            assert len(mse) == 18 and np.all(np.isfinite(mse)), (name, r)
    assert "seeds 1–3" in report and "ACD-EDMD prior" in report.split("## Table I", 1)[1]
    label = METHOD_LABELS["adaptive_acd_edmd"]
    # The plate blocks only: the "how sure" section after them names every method again.
    t3 = _rows(report.split("How sure these numbers are", 1)[0], "## Table III", label)
    assert len(t3) == 2, f"Table III: expected one {label!r} row per plate, got {t3}"
    for r in t3:
        pct = [float(v.rstrip(" %")) for v in r[1:]]
        assert pct and all(0.0 <= v <= 100.0 for v in pct), r
