"""Fixtures of the hardware-shell tests: an emulated rig over the first-order finger model.

``rig`` runs on a :class:`~koopjax.hardware.clock.SimulatedClock` (its time moves only when the
run loop, or a test, sleeps on ``rig.clock``), so what a trial does never depends on how loaded
the machine is. ``wall_rig`` runs on the wall clock, for the tests that need real time (another
process talking to the rig, the real-time checks marked ``realtime``).
"""

import pytest

from hw_fakes import REPLY_TIMEOUT, TIME_SCALE, FirstOrderFingers
from koopjax.hardware.clock import SimulatedClock
from koopjax.hardware.emulators.rig import EmulatedRig


@pytest.fixture
def fingers():
    return FirstOrderFingers()


@pytest.fixture
def rig(fingers):
    r = EmulatedRig(fingers, time_scale=TIME_SCALE, natnet_rate=100.0, clock=SimulatedClock())
    yield r
    r.close()


@pytest.fixture
def wall_rig(fingers):
    r = EmulatedRig(fingers, time_scale=TIME_SCALE, natnet_rate=100.0)
    yield r
    r.close()


@pytest.fixture
def plant(rig):
    p = rig.make_plant(watchdog_ms=400, reply_timeout=REPLY_TIMEOUT)
    yield p
    p.close()
