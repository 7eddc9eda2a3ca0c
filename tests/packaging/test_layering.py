"""The layers import downwards only: nothing in ``koopjax/control`` imports the evaluation layer.

Checked on the source's import statements (module level and inside functions), so a lazy
import inside a function counts as much as one at the top.
"""

import ast
import pathlib

import koopjax

PACKAGE = pathlib.Path(koopjax.__file__).resolve().parent

# layer -> packages it must never import (the layers above it)
FORBIDDEN = {
    "control": ("koopjax.evaluation", "koopjax.cli"),
    "estimators": ("koopjax.control", "koopjax.evaluation", "koopjax.cli"),
    "dictionaries": ("koopjax.control", "koopjax.evaluation", "koopjax.cli"),
}


def _imported_modules(path: pathlib.Path):
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.lineno, node.module


def test_lower_layers_never_import_upper_layers():
    offences = []
    checked = 0
    for layer, banned in FORBIDDEN.items():
        for path in sorted((PACKAGE / layer).rglob("*.py")):
            checked += 1
            for line, module in _imported_modules(path):
                if any(module == b or module.startswith(b + ".") for b in banned):
                    offences.append(f"{path.relative_to(PACKAGE.parent)}:{line} imports {module}")
    assert checked > 5, f"found only {checked} modules under {PACKAGE}"
    assert not offences, "upward imports:\n" + "\n".join(offences)


def test_the_check_sees_an_upward_import(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("def f():\n    from koopjax.evaluation.grasping import sim_params\n")
    assert [m for _, m in _imported_modules(bad)] == ["koopjax.evaluation.grasping"]
