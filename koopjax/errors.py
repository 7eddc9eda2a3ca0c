"""Named exceptions raised on bad input, bad configuration and hardware faults.

Every exception says *what* was wrong, *where* (argument, file, row, field) and, where
possible, *what to do*. They all derive from :class:`KoopjaxError` so callers can catch the
family at once.
"""

from __future__ import annotations


class KoopjaxError(Exception):
    """Base class of every error koopjax raises on purpose."""


class ShapeError(KoopjaxError, ValueError):
    """An array has the wrong rank, length or trailing dimension."""


class DataError(KoopjaxError, ValueError):
    """Data are unusable: non-finite where they cannot be masked, too short, inconsistent."""


class DatasetFormatError(DataError):
    """A logged dataset on disk does not follow the format (file, row and field named)."""


class ConfigError(KoopjaxError, ValueError):
    """A configuration key, value, method or dictionary name does not exist or is invalid."""


class HardwareError(KoopjaxError, RuntimeError):
    """A device misbehaved: timeout, malformed reply, wrong identity, lost connection."""


class SafetyError(HardwareError):
    """A safety condition tripped (watchdog, stale mocap, out-of-range command)."""


class KoopjaxWarning(UserWarning):
    """Base class of every warning koopjax issues on purpose (the command line prints them in one line)."""


class UnusedSettingWarning(KoopjaxWarning):
    """A setting changed from its default that the method being run does not read, because a
    more specific key (its own block, or a plate's entry) sets the same thing."""


class PriorDataNote(KoopjaxWarning):
    """What :func:`koopjax.control.offline.read_unloaded_sets` merged into an offline prior, and
    what it skipped or kept flagged: one line each time the unloaded sets are read from a directory."""


class DataNote(KoopjaxWarning):
    """What :func:`koopjax.data.dataset.read_datasets` left out of a folder of runs, and which
    trials it kept although their run ended on a fault or an interrupt: one line per read."""


class RankWarning(KoopjaxWarning):
    """A least-squares fit discarded a direction its data has (numerical rank below
    ``min(pairs, features)``): the tolerance, not the data, decided part of the model.
    Issued once per host-level fit, never from jitted code."""


def listed(items, shown: int = 5) -> str:
    """``"a, b, c"``, or the first ``shown`` items and ``"and N more"``: lists in messages."""
    items = list(items)
    return ", ".join(items[:shown]) + (f" and {len(items) - shown} more" if len(items) > shown else "")
