"""Fixtures of the hardware-shell tests: an emulated rig over the first-order finger model."""

import pytest

from hw_fakes import TIME_SCALE, FirstOrderFingers
from koopjax.hardware.emulators.rig import EmulatedRig


@pytest.fixture
def fingers():
    return FirstOrderFingers()


@pytest.fixture
def rig(fingers):
    r = EmulatedRig(fingers, time_scale=TIME_SCALE, natnet_rate=100.0)
    yield r
    r.close()


@pytest.fixture
def plant(rig):
    p = rig.make_plant(watchdog_ms=400)
    yield p
    p.close()
