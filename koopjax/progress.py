"""Progress lines of long jobs (CLI commands, evaluation sweeps): a rewritten line on a terminal, few in a log.

On a terminal a counter is redrawn in place (``\\r``); written to a file or a pipe (a job's
log, ``nohup``, CI) the same ``\\r`` updates pile up into one unreadable line, so there each
counter prints a line only when it passes a tenth of its total, and at the end.
"""

from __future__ import annotations

import sys


def is_terminal(stream) -> bool:
    """True when ``stream`` is an interactive terminal."""
    isatty = getattr(stream, "isatty", None)
    try:
        return bool(isatty and isatty())
    except ValueError:  # a closed stream
        return False


class Progress:
    """Callable ``progress(label, done, total)`` that prints ``  label: done/total unit``.

    Args:
      unit: the word after the counts (``"trials"``, ``"steps"``).
      stream: where to print; default ``sys.stderr`` at call time.
      enabled: False prints nothing (``--quiet``).
    """

    def __init__(self, unit: str, *, stream=None, enabled: bool = True):
        self.unit = unit
        self.stream = stream
        self.enabled = enabled
        self._tenths: dict = {}

    def __call__(self, label: str, done: int, total: int) -> None:
        if not self.enabled:
            return
        stream = self.stream if self.stream is not None else sys.stderr
        line = f"  {label}: {done}/{total} {self.unit}"
        if is_terminal(stream):
            print(f"\r{line}", end="\n" if done >= total else "", file=stream, flush=True)
            return
        tenth = (10 * done) // max(total, 1)
        if done >= total or tenth > self._tenths.get(label, 0):
            self._tenths[label] = tenth
            print(line, file=stream, flush=True)
