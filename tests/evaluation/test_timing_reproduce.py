"""Table II timing helper, and the whole ``reproduce --quick`` (slow)."""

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
