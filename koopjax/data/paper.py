"""The paper's tables and set-up figures as package data (``koopjax/data/paper_reference.json``).

Facts reported in the paper (Tables I–III and the experimental set-up), machine-readable, so
reports can place our numbers beside theirs from any install. Keys:
``table_I_prediction_mse``, ``table_II_training_time_per_step_s``,
``table_III_grasp_success_rate``, ``setup`` and ``source`` (the citation).

Not jittable: reads package data.
"""

from __future__ import annotations

import importlib.resources
import json
import pathlib

from koopjax.errors import ConfigError

PAPER_REFERENCE = "paper_reference.json"


def paper_reference_file(explicit: str | pathlib.Path | None = None):
    """The paper reference to read: ``explicit`` if given, else the one shipped in the package.

    Returns:
      A path-like with ``read_text()`` (a :class:`pathlib.Path` or an
      :mod:`importlib.resources` traversable); ``str()`` of it says where it is.

    Raises:
      ConfigError: ``explicit`` names no file.
    """
    if explicit:
        p = pathlib.Path(explicit)
        if not p.is_file():
            raise ConfigError(f"paper reference {p} does not exist (leave it unset to use the shipped one)")
        return p
    return importlib.resources.files("koopjax.data") / PAPER_REFERENCE


def load_paper_reference(explicit: str | pathlib.Path | None = None) -> dict:
    """The paper reference as a dict (see the module docstring for its keys)."""
    source = paper_reference_file(explicit)
    try:
        return json.loads(source.read_text())
    except json.JSONDecodeError as err:
        raise ConfigError(f"paper reference {source}: not valid JSON ({err})") from err
