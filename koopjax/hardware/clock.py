"""Clocks for the hardware shell: the wall clock, and a simulated clock that moves only on demand.

Not jittable: this is the impure shell's notion of time.

Everything in the shell that waits or judges a deadline (the sample clock of
:class:`~koopjax.hardware.rig_plant.RigPlant`, the NatNet client's stall limit, the emulated
boards' watchdogs, the emulated physics and mocap stream) reads one :class:`Clock`. On the rig
that is :data:`WALL_CLOCK`. The emulated rig can instead run on a :class:`SimulatedClock`: time
then advances only when the run loop sleeps on it, and every periodic job of the emulators (a
physics step, a mocap frame) runs inside that sleep, in time order, at its exact simulated due
time. A trial on a simulated clock is therefore the same sequence of events on an idle machine
and on a loaded one; only how fast it finishes changes.
"""

from __future__ import annotations

import heapq
import itertools
import math
import threading
import time
from typing import Callable, Protocol, runtime_checkable

from koopjax.errors import ConfigError


@runtime_checkable
class Clock(Protocol):
    """What the shell needs from a clock: read it, and wait on it (seconds)."""

    def now(self) -> float:
        """Current time, seconds (monotonic; the origin is arbitrary)."""
        ...

    def sleep(self, seconds: float) -> None:
        """Returns once ``seconds`` have passed on this clock."""
        ...


class WallClock:
    """``time.monotonic`` and ``time.sleep``: real time, the rig's clock."""

    def now(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)

    def __repr__(self) -> str:
        return "WallClock()"


WALL_CLOCK = WallClock()


class Timer:
    """A periodic job on a :class:`SimulatedClock` (see :meth:`SimulatedClock.every`).

    Attributes:
      period: seconds between calls; calls: how many times it has run.
    """

    def __init__(self, period: float, fn: Callable[[], None], first: float):
        self.period, self.fn, self.first = period, fn, first
        self.calls = 0
        self.cancelled = False
        self.order = 0

    @property
    def due(self) -> float:
        # due times are first + k * period, never a running sum, so they do not drift
        return self.first + self.calls * self.period

    def cancel(self) -> None:
        """Stops the job; it is not called again."""
        self.cancelled = True


class SimulatedClock:
    """A clock that stands still until someone sleeps on it.

    :meth:`sleep` (or :meth:`advance`) moves time forward and, on the way, runs every periodic
    job registered with :meth:`every` that falls due, in order of due time (ties in order of
    registration), with :meth:`now` reading exactly that due time while the job runs. One
    thread at a time should move the clock (the run loop); others may read it.

    Args:
      start: initial time, seconds.
    """

    def __init__(self, start: float = 0.0):
        self._t = float(start)
        self._heap: list[tuple[float, int, Timer]] = []
        self._order = itertools.count()
        self._lock = threading.RLock()

    def now(self) -> float:
        return self._t

    __call__ = now  # usable wherever a zero-argument time function is expected

    def every(self, period: float, fn: Callable[[], None], *, first: float | None = None) -> Timer:
        """Runs ``fn()`` every ``period`` seconds of this clock, from ``first`` (default: now + period).

        Raises:
          ConfigError: a period that is not a positive finite number.
        """
        period = float(period)
        if not (math.isfinite(period) and period > 0):
            raise ConfigError(f"SimulatedClock.every: period must be a positive number of seconds, got {period}")
        with self._lock:
            timer = Timer(period, fn, self._t + period if first is None else float(first))
            timer.order = next(self._order)  # ties between jobs go by registration, always
            heapq.heappush(self._heap, (timer.due, timer.order, timer))
        return timer

    def advance(self, seconds: float) -> None:
        """Moves time forward by ``seconds``, running the jobs that fall due on the way.

        Raises:
          ConfigError: a negative or non-finite step.
        """
        seconds = float(seconds)
        if not (math.isfinite(seconds) and seconds >= 0):
            raise ConfigError(f"SimulatedClock: cannot advance by {seconds} s (time only moves forward)")
        with self._lock:
            end = self._t + seconds
            while self._heap and self._heap[0][0] <= end:
                due, _, timer = heapq.heappop(self._heap)
                if timer.cancelled:
                    continue
                self._t = max(self._t, due)
                timer.calls += 1
                heapq.heappush(self._heap, (timer.due, timer.order, timer))
                timer.fn()
            self._t = max(self._t, end)

    def sleep(self, seconds: float) -> None:
        """Same as :meth:`advance`; a non-positive ``seconds`` returns at once (as ``time.sleep(0)``)."""
        if seconds > 0:
            self.advance(seconds)

    def __repr__(self) -> str:
        return f"SimulatedClock(t={self._t:.6f})"
