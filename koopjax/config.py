"""Loading ``configs/*.py`` files and applying dotted command-line overrides.

A config file defines ``get_config()`` returning an ``ml_collections.ConfigDict``. Overrides
look like ``--config.n_t=3,5,10`` or ``--config.mpc.horizon 4``; values are parsed as Python
literals where possible (so ``3,5,10`` becomes a tuple and ``true``/``false`` booleans) and
must name an existing key: a typo is an error before any computation starts.

Not jittable: reads files.
"""

from __future__ import annotations

import ast
import importlib.util
import pathlib
from typing import Sequence

import ml_collections

from koopjax.errors import ConfigError

_CONFIG_DIR = pathlib.Path(__file__).resolve().parent.parent / "configs"


def resolve_config_path(path: str | pathlib.Path) -> pathlib.Path:
    """Finds a config by path, or by bare name in the project's ``configs/`` folder."""
    p = pathlib.Path(path)
    candidates = [p, _CONFIG_DIR / p, _CONFIG_DIR / f"{p}.py"]
    for c in candidates:
        if c.is_file():
            return c
    raise ConfigError(f"config file {str(path)!r} not found (looked in {', '.join(map(str, candidates))})")


def load_sibling(config_file: str | pathlib.Path, name: str):
    """Imports the config module ``name`` (e.g. ``"sim"``) from the folder of ``config_file``.

    Config files use it to share blocks (``_sim = load_sibling(__file__, "sim")``) without
    the configs folder being a package. Not jittable: reads a file.
    """
    file = pathlib.Path(config_file).with_name(f"{name}.py")
    spec = importlib.util.spec_from_file_location(f"koopjax_config_{name}", file)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def load_config(path: str | pathlib.Path, overrides: Sequence[str] = ()) -> ml_collections.ConfigDict:
    """Imports a config file, calls its ``get_config()`` and applies dotted overrides.

    Args:
      path: a ``.py`` file, or the name of one in ``configs/`` (``"grasp"``).
      overrides: command-line words such as ``["--config.n_t=3,5", "--config.seed", "1"]``.

    Returns:
      The (unlocked) config dict.

    Raises:
      ConfigError: missing file, no ``get_config``, unknown key, or a value of the wrong type.
    """
    file = resolve_config_path(path)
    spec = importlib.util.spec_from_file_location(f"koopjax_config_{file.stem}", file)
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)
    except Exception as err:  # a broken config file: say which one
        raise ConfigError(f"config file {file} failed to load: {err!r}") from err
    if not hasattr(module, "get_config"):
        raise ConfigError(f"config file {file} defines no get_config()")
    config = module.get_config()
    if not isinstance(config, ml_collections.ConfigDict):
        raise ConfigError(f"get_config() in {file} must return an ml_collections.ConfigDict")
    apply_overrides(config, overrides, source=str(file))
    return config


def parse_value(text: str):
    """Parses an override value: Python literal, ``true``/``false``/``none``, else the string."""
    lowered = text.strip().lower()
    if lowered in ("true", "false"):
        return lowered == "true"
    if lowered in ("none", "null"):
        return None
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text


def _pairs(overrides: Sequence[str]):
    words = list(overrides)
    i = 0
    while i < len(words):
        word = words[i]
        if not word.startswith("--config."):
            raise ConfigError(f"unrecognised argument {word!r}: overrides look like --config.key=value")
        if "=" in word:
            key, value = word[len("--config."):].split("=", 1)
            i += 1
        else:
            if i + 1 >= len(words):
                raise ConfigError(f"override {word!r} has no value")
            key, value = word[len("--config."):], words[i + 1]
            i += 2
        yield key, value


def apply_overrides(config: ml_collections.ConfigDict, overrides: Sequence[str], source: str = "config") -> None:
    """Applies ``--config.a.b=value`` words in place; unknown keys raise :class:`ConfigError`."""
    for key, text in _pairs(overrides):
        node = config
        parts = key.split(".")
        for depth, part in enumerate(parts):
            if not isinstance(node, ml_collections.ConfigDict) or part not in node:
                known = sorted(node.keys()) if isinstance(node, ml_collections.ConfigDict) else []
                raise ConfigError(f"override --config.{key}: {'.'.join(parts[:depth + 1])!r} is not a key "
                                  f"of {source} (known here: {', '.join(known)})")
            if depth < len(parts) - 1:
                node = node[part]
        value = parse_value(text)
        old = node[parts[-1]]
        if isinstance(old, (list, tuple)) and not isinstance(value, (list, tuple)):
            value = (value,)
        if isinstance(old, tuple) and isinstance(value, list):
            value = tuple(value)
        if isinstance(old, float) and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        try:
            node[parts[-1]] = value
        except (TypeError, ValueError) as err:
            raise ConfigError(f"override --config.{key}={text!r}: {err}") from err
