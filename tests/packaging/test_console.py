"""The ``koopjax`` command's start-up and its Ctrl-C: ``import koopjax`` and the parser do not
import JAX, every public name resolves, and an interrupt a callback swallowed is raised again."""

import gc
import signal
import subprocess
import sys
import time

import pytest

import koopjax


def test_every_public_name_resolves_to_its_module_s_object():
    import importlib

    for name in koopjax.__all__:
        value = getattr(koopjax, name)
        module = koopjax._LAZY.get(name, "koopjax.errors")
        assert value is getattr(importlib.import_module(module), name), name
    assert set(koopjax.__all__) <= set(dir(koopjax))
    assert koopjax.estimators.edmd.fit_edmd is koopjax.fit_edmd        # sub-packages as attributes too
    with pytest.raises(AttributeError, match="has no attribute 'fit_edmdd'"):
        koopjax.fit_edmdd   # noqa: B018


def test_the_command_starts_without_jax():
    """The parser (every sub-command's options) is built before any heavy import, so ``--help``
    is quick and a Ctrl-C during JAX's import happens inside ``main``, which reports it in one line."""
    code = ("import sys, koopjax.cli.main as m; m.build_parser(); import koopjax; "
            "print(sorted(k for k in ('jax', 'mujoco', 'matplotlib') if k in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


def _swallowing_gc_callback(exc):
    """A gc callback that raises ``exc`` once, as JAX's ``_xla_gc_callback`` does when a Ctrl-C
    lands in it (Python prints 'Exception ignored' and drops it)."""
    def callback(phase, info):
        if phase == "start" and callback in gc.callbacks:
            gc.callbacks.remove(callback)
            raise exc
    gc.callbacks.append(callback)
    return callback


@pytest.mark.parametrize("name, signum", [("", signal.SIGINT), ("SIGTERM", signal.SIGTERM)])
def test_a_ctrl_c_a_gc_callback_swallowed_is_raised_again(name, signum):
    from koopjax.cli.main import redelivered_interrupts

    seen = []

    def handler(sig, frame):   # as koopjax.hardware.runloop's: the exception names the signal
        seen.append(sig)
        raise KeyboardInterrupt(signal.Signals(sig).name)

    old = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    callback = _swallowing_gc_callback(KeyboardInterrupt(name) if name else KeyboardInterrupt())
    hook = sys.unraisablehook
    try:
        t0 = time.monotonic()
        with pytest.raises(KeyboardInterrupt):
            with redelivered_interrupts():
                gc.collect()                 # the callback's interrupt is dropped here ...
                for _ in range(3000):        # ... and sent again 10 ms later, while Python code runs
                    time.sleep(0.01)
        assert time.monotonic() - t0 < 10
        # each time it lands in a callback (JAX's gc callback too) it is sent again, as the same signal
        assert seen and set(seen) == {signum}
        assert sys.unraisablehook is hook    # restored on the way out
    finally:
        if callback in gc.callbacks:
            gc.callbacks.remove(callback)
        for sig, handler_before in old.items():
            signal.signal(sig, handler_before)


def test_without_the_hook_the_interrupt_is_lost():
    """The failure the hook mends: the interrupt is printed and dropped, the code goes on."""
    reported = []
    callback = _swallowing_gc_callback(KeyboardInterrupt())
    old_hook, sys.unraisablehook = sys.unraisablehook, reported.append
    try:
        gc.collect()
    finally:
        sys.unraisablehook = old_hook
        if callback in gc.callbacks:
            gc.callbacks.remove(callback)
    assert len(reported) == 1 and reported[0].exc_type is KeyboardInterrupt


def test_a_held_ctrl_c_is_counted_not_raised_and_the_handler_comes_back(capfd):
    import os

    from koopjax.cli.interrupts import HeldInterrupt

    before = signal.getsignal(signal.SIGINT)
    with HeldInterrupt("held: stopping once this returns") as held:
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.05)                                    # the handler runs here, and raises nothing
        assert signal.getsignal(signal.SIGINT) is signal.SIG_DFL   # a second Ctrl-C would end the process
    assert held.received and signal.getsignal(signal.SIGINT) is before
    assert "held: stopping once this returns" in capfd.readouterr().err


def test_an_import_error_an_interrupt_caused_is_an_interrupt():
    from koopjax.cli.interrupts import caused_by_interrupt

    def failing_import():
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as err:
            raise ImportError("numpy._core.multiarray failed to import") from err

    try:
        try:
            failing_import()
        except ImportError as err:
            raise ImportError("Encountered an error while initializing the extension.") from err
    except ImportError as err:
        assert caused_by_interrupt(err)
    assert not caused_by_interrupt(ImportError("No module named 'mujoco'"))


def test_koopjax_import_starts_without_jax(tmp_path):
    """The start-up imports follow the sub-command: converting files needs numpy only."""
    (tmp_path / "log.csv").write_text("t,a,b,u\n0,1,2,0.2\n0.5,1.1,2.1,0.25\n1.0,1.2,2.2,0.3\n")
    code = (f"import sys; from koopjax.cli.main import main; "
            f"code = main(['import', {str(tmp_path / 'log.csv')!r}, '--out', {str(tmp_path / 'ds')!r}, '--time', 't', "
            f"'--states', 'a,b', '--inputs', 'u']); print(code, 'jax' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip().splitlines()[-1] == "0 False", out.stdout + out.stderr
