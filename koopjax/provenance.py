"""Where a result came from: package version, source commit, library versions, command line.

Not jittable: reads package metadata and asks git. Written beside a run's data so a log can be
traced back to the code and the settings that produced it.
"""

from __future__ import annotations

import importlib.metadata
import pathlib
import platform
import subprocess
import sys


def _version(package: str) -> str | None:
    try:
        return importlib.metadata.version(package)
    except importlib.metadata.PackageNotFoundError:
        return None


def source_commit() -> str | None:
    """The git commit of the koopjax source in use (``+dirty`` with uncommitted changes), or None
    outside a git checkout (an installed wheel) or without git."""
    here = pathlib.Path(__file__).resolve().parent
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5)
        if head.returncode != 0:
            return None
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                               capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    return head.stdout.strip() + ("+dirty" if dirty.returncode == 0 and dirty.stdout.strip() else "")


# Libraries whose floating-point details a result can depend on, the physics engine included
# (the grasp table's online SINDy row moves between MuJoCo releases, README "Results").
LIBRARIES = ("jax", "jaxlib", "numpy", "scipy", "mujoco", "pysindy", "optax", "flax")


def provenance() -> dict:
    """``{"koopjax", "commit", "python", <each of LIBRARIES>, "platform", "argv"}``; a library
    that is not installed is None."""
    return {"koopjax": _version("koopjax"), "commit": source_commit(), "python": platform.python_version(),
            **{name: _version(name) for name in LIBRARIES}, "platform": platform.platform(), "argv": list(sys.argv)}
