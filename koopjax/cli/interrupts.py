"""Ctrl-C in the ``koopjax`` command: held across code that must not be interrupted half-way,
re-delivered when a callback swallowed it, recognised behind the ImportError it can become.

Not jittable: signal handlers and threads (main thread only; elsewhere a no-op).
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading


class HeldInterrupt:
    """SIGINT held while a block runs: counted in ``received``, not raised.

    A ``KeyboardInterrupt`` raised in the middle of a JAX compile can leave the interpreter
    exiting while XLA's compile threads still run (a segmentation fault at exit); raised while
    a C extension initialises it comes out as an ``ImportError``; raised in a callback (JAX's
    garbage-collection hook) it is swallowed and the command goes on. Held, it takes effect when
    the block returns: the caller checks ``received``. The first Ctrl-C prints ``note`` and
    restores the default action, so a second one ends the process at once.

    Args:
      note: one line printed on the first Ctrl-C (what happens next).
    """

    def __init__(self, note: str):
        self.note = ("\n" + note + "\n").encode()

    def __enter__(self):
        self.received = False
        self._old = None
        if threading.current_thread() is threading.main_thread():
            self._old = signal.getsignal(signal.SIGINT)
            signal.signal(signal.SIGINT, self._handle)
        return self

    def _handle(self, signum, _frame):
        self.received = True
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        try:
            os.write(2, self.note)   # not print(): the handler may run in the middle of one
        except OSError:
            pass

    def __exit__(self, *exc):
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)


@contextlib.contextmanager
def redelivered_interrupts():
    """Re-delivers a Ctrl-C that a callback swallowed.

    A ``KeyboardInterrupt`` raised while a garbage-collection callback or a finaliser runs
    (JAX registers one, ``_xla_gc_callback``, that runs often) cannot propagate: Python prints
    "Exception ignored in ..." with a traceback and goes on, so the command kept running.
    Inside this context the same signal is sent to the main thread again, 10 ms later from a
    timer thread (at once, it would land in the same callback), and nothing is printed for it;
    one that lands in a callback again is sent again. Other unraisable exceptions are reported
    as before.
    """
    previous = sys.unraisablehook
    main_thread = threading.main_thread().ident   # a real signal: it also ends a blocking call there

    def hook(unraisable):
        if unraisable.exc_type is not None and issubclass(unraisable.exc_type, KeyboardInterrupt):
            name = str(unraisable.exc_value.args[0]) if getattr(unraisable.exc_value, "args", ()) else ""
            signum = signal.Signals[name] if name in ("SIGINT", "SIGTERM") else signal.SIGINT  # runloop's names
            while True:
                try:
                    timer = threading.Timer(0.01, signal.pthread_kill, args=(main_thread, signum))
                    timer.daemon = True
                    timer.start()
                    return
                except KeyboardInterrupt:   # the re-sent one arrived while this hook still ran: send again
                    continue
        previous(unraisable)

    sys.unraisablehook = hook
    try:
        yield
    finally:
        sys.unraisablehook = previous


def caused_by_interrupt(err: BaseException) -> bool:
    """Whether a ``KeyboardInterrupt`` is among ``err``'s causes or contexts."""
    seen = set()
    while err is not None and id(err) not in seen:
        if isinstance(err, KeyboardInterrupt):
            return True
        seen.add(id(err))
        err = err.__cause__ or err.__context__
    return False
