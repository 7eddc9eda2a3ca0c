"""The README's example runs as written (the block under "Ten lines")."""

import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_readme_example_runs():
    text = (ROOT / "README.md").read_text()
    section = text.split("## Ten lines", 1)[1]
    block = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    assert len(block.strip().splitlines()) <= 12
    namespace: dict = {}
    exec(compile(block, "README.md", "exec"), namespace)
    assert namespace["d"].dim == 29
    assert namespace["P"].shape == (3, 41, 9)
    assert namespace["x_next"].shape == (9,)
    assert namespace["mpc"].horizon == 3
