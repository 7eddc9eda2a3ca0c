"""The impure hardware shell: Programmable-Air boards, OptiTrack NatNet, the arm, the run loop.

Nothing here is imported by the pure core. Modules:

* :mod:`~koopjax.hardware.protocol`: the KJPA line protocol (spec + codec, pure);
* :mod:`~koopjax.hardware.clock`: the wall clock and a simulated clock the shell can run on;
* :mod:`~koopjax.hardware.programmable_air`: host driver (pyserial) and the 2-board bank;
* :mod:`~koopjax.hardware.natnet`: NatNet 3.x codec, unicast client, fingertip tracker;
* :mod:`~koopjax.hardware.arm`: ReactorX 150 (Interbotix, imported lazily) and a simulated arm;
* :mod:`~koopjax.hardware.rig_plant`: boards + mocap + arm as a ``Plant``;
* :mod:`~koopjax.hardware.runloop`: the safe sample-rate loop around a jitted controller;
* :mod:`~koopjax.hardware.emulators`: firmware, NatNet and whole-rig emulators.

Importing this package imports nothing heavy; import the submodules you need.
"""

__all__ = ["arm", "clock", "emulators", "natnet", "programmable_air", "protocol", "rig_plant", "runloop"]
