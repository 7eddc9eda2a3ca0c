"""Loading configs (shipped or a user's ``.py`` file) and applying dotted command-line overrides.

A config defines ``get_config()`` returning an ``ml_collections.ConfigDict``. The shipped
configs are modules of the :mod:`koopjax.configs` package (package data of the wheel, found
with :mod:`importlib.resources`, imported by module name), so they work from any directory;
a user's config is any ``.py`` file. Overrides look like ``--config.n_t=3,5,10`` or
``--config.mpc.horizon 4``; values are parsed as Python literals where possible (so ``3,5,10``
becomes a tuple and ``true``/``false`` booleans) and must name an existing key: a typo is an
error before any computation starts.

Not jittable: reads files.
"""

from __future__ import annotations

import ast
import importlib
import importlib.resources
import importlib.util
import pathlib
from typing import NamedTuple, Sequence

import ml_collections

from koopjax.errors import ConfigError

PACKAGED_CONFIGS = "koopjax.configs"


class ConfigSource(NamedTuple):
    """Where a config comes from: a file, or a module of :mod:`koopjax.configs`.

    Attributes:
      path: the ``.py`` file (None for a shipped config).
      module: the shipped config's module name, e.g. ``"koopjax.configs.grasp"`` (None for a file).
    """

    path: pathlib.Path | None
    module: str | None

    def __str__(self) -> str:
        return str(self.path) if self.path is not None else f"{self.module} (shipped config)"


def packaged_config_names() -> list[str]:
    """Names of the configs shipped in :mod:`koopjax.configs` (``["design_sweep", ...]``)."""
    root = importlib.resources.files(PACKAGED_CONFIGS)
    return sorted(entry.name[:-3] for entry in root.iterdir()
                  if entry.name.endswith(".py") and not entry.name.startswith("_"))


def _packaged_name(p: pathlib.Path) -> str | None:
    """``grasp``, ``grasp.py`` and ``configs/grasp.py`` name the shipped ``grasp``; else None."""
    if p.suffix not in ("", ".py") or str(p.parent) not in (".", "configs"):
        return None
    return p.stem if p.stem in packaged_config_names() else None


def resolve_config(path: str | pathlib.Path) -> ConfigSource:
    """Finds a config: an existing file wins; else the shipped config of that name.

    ``configs/NAME.py`` (the documented name of a shipped config, the top-level folder of a
    checkout) falls back to the shipped ``NAME`` when no such file exists here, so commands
    written for a checkout also run from an installed wheel in any directory.

    Raises:
      ConfigError: neither a file nor a shipped config; says what was tried.
    """
    p = pathlib.Path(path)
    if p.is_file():
        return ConfigSource(p, None)
    name = _packaged_name(p)
    if name is not None:
        return ConfigSource(None, f"{PACKAGED_CONFIGS}.{name}")
    raise ConfigError(f"config {str(path)!r} not found: no such file (from {pathlib.Path.cwd()}) and no shipped "
                      f"config of that name (shipped: {', '.join(packaged_config_names())})")


def resolve_config_path(path: str | pathlib.Path) -> pathlib.Path:
    """The file of a config given by path or name (a shipped config's module file).

    Not jittable: reads the file system. Prefer :func:`load_config`, which imports shipped
    configs by module name and so works wherever the package is importable.
    """
    source = resolve_config(path)
    if source.path is not None:
        return source.path
    return pathlib.Path(importlib.util.find_spec(source.module).origin)


def load_sibling(config_file: str | pathlib.Path, name: str):
    """Imports the config module ``name`` (e.g. ``"sim"``) from the folder of ``config_file``.

    For a user's configs that share blocks among themselves (``_sim = load_sibling(__file__,
    "sim")``) without being a package; the shipped configs import each other from
    :mod:`koopjax.configs` instead. Not jittable: reads a file.
    """
    file = pathlib.Path(config_file).with_name(f"{name}.py")
    if not file.is_file():
        raise ConfigError(f"config {config_file}: sibling config {file} does not exist")
    spec = importlib.util.spec_from_file_location(f"koopjax_config_{name}", file)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _import_config(source: ConfigSource):
    try:
        if source.module is not None:
            return importlib.import_module(source.module)
        spec = importlib.util.spec_from_file_location(f"koopjax_config_{source.path.stem}", source.path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module
    except Exception as err:  # a broken config file: say which one
        raise ConfigError(f"config {source} failed to load: {err!r}") from err


# The command that runs a config, by a key only that command's configs have.
CONFIG_KINDS = (("protocol", "koopjax simulate"), ("controller", "koopjax run"), ("plates", "koopjax grasp"),
                ("mode", "koopjax evaluate"))


def require_config_kind(config, keys: Sequence[str], command: str, source) -> None:
    """Refuses a config made for another command, before it fails on a missing key.

    Raises:
      ConfigError: ``config`` lacks one of ``keys``; names the command that runs it.
    """
    missing = [k for k in keys if k not in config]
    if missing:
        job = next((cmd for key, cmd in CONFIG_KINDS if key in config and cmd != command), None)
        what = (f"; it is run by {job}" if job else
                "; it is the simulator's parameter block, which the grasp, simulate and rig configs include"
                if set(config.keys()) == {"sim"} else "")
        raise ConfigError(f"config {source}: not a {command} config (it has no {', '.join(missing)}){what}")


def load_config(path: str | pathlib.Path, overrides: Sequence[str] = ()) -> ml_collections.ConfigDict:
    """Imports a config, calls its ``get_config()`` and applies dotted overrides.

    Args:
      path: a ``.py`` file, or the name of a shipped config (``"grasp"``; see
        :func:`resolve_config` for the ``configs/grasp.py`` form).
      overrides: command-line words such as ``["--config.n_t=3,5", "--config.seed", "1"]``.

    Returns:
      A fresh (unlocked) config dict.

    Raises:
      ConfigError: missing file, no ``get_config``, unknown key, or a value of the wrong type.
    """
    source = resolve_config(path)
    module = _import_config(source)
    if not hasattr(module, "get_config"):
        raise ConfigError(f"config {source} defines no get_config()")
    config = module.get_config()
    if not isinstance(config, ml_collections.ConfigDict):
        raise ConfigError(f"get_config() in {source} must return an ml_collections.ConfigDict")
    apply_overrides(config, overrides, source=str(source))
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


def override_keys(overrides: Sequence[str]) -> set[str]:
    """The dotted keys that command-line words set (``--config.arm.backend=simulated`` and
    ``--config.arm.backend simulated`` -> ``arm.backend``), as :func:`apply_overrides` reads them.

    Raises:
      ConfigError: a word that is not an override, or an override without a value.
    """
    return {key for key, _ in _pairs(overrides)}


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
