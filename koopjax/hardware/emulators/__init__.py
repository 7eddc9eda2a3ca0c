"""Emulated hardware on loopback/pty, speaking the real protocols (tests and ``--plant emulated``).

* :mod:`~koopjax.hardware.emulators.firmware`: KJPA firmware over ``socket://`` or a pty;
* :mod:`~koopjax.hardware.emulators.avr`: the firmware's ATmega328P build in simavr, on a pty
  (needs the checkout's ``firmware/`` and Debian's AVR toolchain and simavr);
* :mod:`~koopjax.hardware.emulators.natnet_server`: a NatNet 3.1 stream on 127.0.0.1 UDP;
* :mod:`~koopjax.hardware.emulators.rig`: both, driven by a physics model (``GripperSim``).
"""
