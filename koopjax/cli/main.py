"""Entry point of the ``koopjax`` command: one program, several sub-commands.

Each sub-command lives in its own module ``koopjax.cli.<name>`` exposing
``add_arguments(parser)`` and ``run(args) -> int``. Sub-command modules import only
``argparse`` at module level and keep heavy imports (JAX, MuJoCo, matplotlib) inside
``run``, so ``koopjax --help`` stays fast and optional dependencies stay optional.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import warnings

from koopjax.cli.interrupts import HeldInterrupt, caused_by_interrupt, redelivered_interrupts
from koopjax.errors import KoopjaxError, KoopjaxWarning

# name -> (module, one-line help). Order is the order shown by --help.
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "reproduce": ("koopjax.cli.reproduce", "run the paper's experiments and write REPORT.md"),
    "online": ("koopjax.cli.online", "online ACD-EDMD fit on a trajectory (demo)"),
    "simulate": ("koopjax.cli.simulate", "run a data-collection protocol on the simulator"),
    "evaluate": ("koopjax.cli.evaluate", "evaluate models on a logged dataset from a config"),
    "grasp": ("koopjax.cli.grasp", "the grasping experiment (paper Table III)"),
    "run": ("koopjax.cli.run", "run the controller on a plant at the sample rate"),
    "import": ("koopjax.cli.import_data", "convert CSV/NPZ/MAT files into a dataset"),
}


# What a sub-command imports before it runs, with Ctrl-C held; a module narrows it with its own
# ``STARTUP_IMPORTS`` (``koopjax import`` needs no JAX).
DEFAULT_STARTUP_IMPORTS = ("numpy", "jax")


OVERRIDES_HELP = ("Any key of the config can be overridden after the options: --config.KEY=VALUE or "
                  "--config.KEY VALUE, dotted for nested blocks (e.g. --config.steps=10; --config.mpc.horizon=4 "
                  "in the grasp config, --config.controller.mpc.horizon=4 in the rig configs). An unknown key is refused before anything runs and the "
                  "error lists the keys that exist.")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="koopjax", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as err:
            if err.name != module_name:
                raise
            sub.add_parser(name, help=help_text, description=help_text).set_defaults(_module=module_name,
                                                                                     _missing=True)
            continue
        p = sub.add_parser(name, help=help_text, description=help_text,
                           epilog=OVERRIDES_HELP if getattr(module, "ACCEPTS_OVERRIDES", False) else None)
        p.set_defaults(_module=module_name)
        module.add_arguments(p)
    return parser


def _one_line_warnings(command: str) -> None:
    """Prints koopjax's own warnings as ``koopjax <command>: warning: <message>`` (no source line);
    other warnings keep Python's format."""
    shown = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, KoopjaxWarning):
            print(f"koopjax {command}: warning: {message}", file=sys.stderr if file is None else file)
        else:
            shown(message, category, filename, lineno, file, line)

    warnings.showwarning = show


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    if getattr(args, "_missing", False):
        print(f"koopjax {args.command}: not available in this version", file=sys.stderr)
        return 2
    module = importlib.import_module(args._module)
    if extra and not getattr(module, "ACCEPTS_OVERRIDES", False):
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    args.overrides = extra
    # the sub-command's heavy imports (STARTUP_IMPORTS, default numpy and JAX) with Ctrl-C held:
    # an interrupt inside a C extension's initialisation comes out as an ImportError, or is swallowed
    with HeldInterrupt(f"koopjax {args.command}: Ctrl-C: stopping once start-up ends (Ctrl-C again quits at once)"
                       ) as held:
        for heavy in getattr(module, "STARTUP_IMPORTS", DEFAULT_STARTUP_IMPORTS):
            importlib.import_module(heavy)
    if held.received:
        print(f"koopjax {args.command}: interrupted (Ctrl-C) during start-up; nothing ran", file=sys.stderr)
        return 130
    try:
        return int(module.run(args) or 0)
    except KoopjaxError as err:
        print(f"koopjax {args.command}: error: {err}", file=sys.stderr)
        return 1
    except (KeyboardInterrupt, ImportError) as err:
        # a Ctrl-C while a C extension initialises (numpy's, jaxlib's) reaches here as an
        # ImportError caused by the KeyboardInterrupt: an interrupt all the same
        if not isinstance(err, KeyboardInterrupt) and not caused_by_interrupt(err):
            raise
        # what was finished is on disk (partial tables say so); no traceback
        print(f"koopjax {args.command}: interrupted (Ctrl-C); results written so far are kept", file=sys.stderr)
        return 130


def console() -> int:
    """The installed ``koopjax`` command: :func:`main`, with koopjax's warnings in one line each
    and a Ctrl-C that a callback swallowed raised again (:func:`redelivered_interrupts`)."""
    command = next((word for word in sys.argv[1:] if word in SUBCOMMANDS), "")
    _one_line_warnings(command)
    try:
        with redelivered_interrupts():
            return main()
    except KeyboardInterrupt:   # before a sub-command started (its parser, its import): nothing ran
        print(f"koopjax{' ' + command if command else ''}: interrupted (Ctrl-C) before anything ran",
              file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(console())
