"""`wiprig`: the command line mirrors the library, one subcommand per job.

Each subcommand is a module of this package with a `register(subparsers)`
function (`COMMANDS` lists them, in the order `wiprig --help` shows them);
the helpers they share (scenario, bus and telemetry options) are in
`rig.cli.options`. Errors are caught once, here: every `WiprigError` is a
one-line message and its exit status, never a traceback.
"""

from __future__ import annotations

import argparse
import faulthandler
import importlib
import signal
import sys
import threading

from can_dbc.mf4 import import_can_without_mf4
from rig.errors import WiprigError

COMMANDS = (
    "build_fmu",
    "run",
    "scenario",
    "telemetry",
    "dashboard",
    "bench",
    "compare",
    "fault_matrix",
    "campaign",
    "cross_check",
)
"""The subcommand modules of this package (`rig.cli.<name>`), in `--help` order."""


def parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The whole command line; given `argv` naming a subcommand, only that subcommand's module
    is imported (`wiprig telemetry` need not import the loop, the FMU and python-can's loggers:
    seconds of start-up on a slow machine, and a recorder that starts late misses the run)."""
    p = argparse.ArgumentParser(prog="wiprig", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    words = [w.replace("-", "_") for w in (argv or []) if not w.startswith("-")]
    chosen = [n for n in COMMANDS if words and words[0] == n]
    for name in chosen or COMMANDS:
        importlib.import_module(f"rig.cli.{name}").register(sub)
    return p


def dump_stacks_on_sigusr1() -> None:
    """`kill -USR1 <pid>` prints every thread's Python stack on the process's stderr: what a
    wiprig that does not end (a Ctrl-C that hangs, a run that stalls) is doing, without a
    debugger. The process's own stderr, not sys.stderr: a caller may have swapped that for an
    object with no file descriptor (pytest's capsys), which faulthandler cannot write to.

    A Python-level handler that calls faulthandler, not faulthandler's own C-level handler
    (`faulthandler.register`): that one reads the other threads' frames while they run, without
    the GIL, and once crashed a real-time run with SIGSEGV. This one runs in the main thread with
    the GIL held, as soon as it is between two bytecodes or its blocking call (a sleep, a lock, a
    socket) is interrupted by the signal; a main thread spinning inside C code would answer only
    when it comes back."""
    if sys.__stderr__ is not None and threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGUSR1, lambda *_: faulthandler.dump_traceback(sys.__stderr__, all_threads=True))


def main(argv: list[str] | None = None) -> int:
    dump_stacks_on_sigusr1()
    import_can_without_mf4()  # a second less of start-up for every command (can_dbc/mf4.py)
    argv = sys.argv[1:] if argv is None else argv
    p = parser(argv)
    p.add_argument("--debug", action="store_true", help="show the traceback of an error, not just its message")
    args = p.parse_args(argv)
    try:
        return args.func(args)
    except WiprigError as e:
        if args.debug:
            raise
        print(f"wiprig {args.command}: {e}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
