"""The `rig` command: one entry point, one line per error, never a traceback.

Exit statuses (README, "Exit status"): 0 completed; 1 stopped (the run ended early and said
why, a check failed, a move missed its target); 2 bad input or cannot start (configuration,
arguments, files, bus, run folder, shared memory), with nothing sent; 70 internal error, the
traceback saved to a file the one line names; 128 + the signal's number (130 SIGINT, 143
SIGTERM) when a signal ends a command outside a run (a run stops safely on it and exits 1).
"""

from __future__ import annotations

import _signal  # the C module: `import signal` builds its enums first, ~40 ms on a slow host
import os
import sys

SIGNALS = (_signal.SIGINT, _signal.SIGTERM)
_NAMES = {_signal.SIGINT: "SIGINT", _signal.SIGTERM: "SIGTERM"}


def _early_interrupt(signum: int, _frame: object) -> None:
    """Before main() runs nothing needs cleaning up: say so on one line and exit."""
    os.write(2, f"rig: interrupted ({_NAMES[signum]})\n".encode())
    os._exit(128 + signum)


def install_signal_handlers(handler=None) -> dict[int, object]:
    """Route SIGINT and SIGTERM to `handler` (default: raise Interrupted); returns the
    handlers they had.

    A signal its starter ignores (nohup, a shell's background job) stays ignored.
    """
    previous = {}
    for s in SIGNALS:
        if _signal.getsignal(s) is not _signal.SIG_IGN:
            previous[s] = _signal.signal(s, handler or _interrupt)
    return previous


# When this module is the `rig` command (the console script or `python -m rig.cli`), as soon
# as it is imported, before anything heavier: a signal while the rest of it imports must not
# kill the process silently or with a traceback. (Only the interpreter's own start-up, before
# this line, is left to the default handlers.) Not when a program or a test imports it, nor in
# the helper processes multiprocessing spawns (they import it with the command's script, under
# the command's argv, and handle signals their own way).
if ((__name__ == "__main__" or os.path.basename(sys.argv[0]) == "rig")
        and "multiprocessing.spawn" not in sys.modules):
    install_signal_handlers(_early_interrupt)

import argparse  # noqa: E402 - after the handlers, on purpose
import signal  # noqa: E402
from collections.abc import Callable  # noqa: E402
from functools import partial  # noqa: E402
from pathlib import Path  # noqa: E402

from rig import __version__  # noqa: E402
from rig.commands import EXIT_INTERNAL, EXIT_USAGE  # noqa: E402
from rig.errors import Interrupted, RigError  # noqa: E402


class _Parser(argparse.ArgumentParser):
    """argparse with its errors on one line: `rig: error: <reason>`."""

    def error(self, message: str) -> None:  # type: ignore[override]
        print(f"{self.prog}: error: {message}", file=sys.stderr)
        raise SystemExit(EXIT_USAGE)


# Each command's module, in --help's order, with the command names it adds: `rig X ...` imports
# X's module alone (`rig emulate` must not load the host, `rig runs` not the study); `rig`,
# `rig --help` or an unknown command import them all, to list them.
COMMANDS = (
    ("rig.commands.run", ("run",)),
    ("rig.emulator.cli", ("emulate",)),
    ("rig.commands.replay", ("replay",)),
    ("rig.commands.report", ("report",)),
    ("rig.commands.monitor", ("monitor",)),
    ("rig.compare", ("compare",)),
    ("rig.bench", ("check", "goto", "center", "calibrate", "config")),
    ("rig.commands.export", ("export",)),
    ("rig.identify", ("identify",)),
    ("rig.margins", ("margins",)),
    ("rig.tune", ("tune",)),
    ("rig.commands.runs", ("runs",)),
)


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The `rig` parser: each command module adds its own subparser (cantools' way).

    The modules are imported here, not above: the signal handlers come first, and a program
    that imports rig.cli for main() pays for the commands only when it parses. With `command`
    (a name of COMMANDS), only the module that adds it is imported.
    """
    import importlib

    parser = _Parser(prog="rig", description="Hydraulic servo-actuator bench driver over CAN.")
    parser.add_argument("--version", action="version", version=f"rig {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for module, names in COMMANDS:
        if command is None or command in names:
            importlib.import_module(module).add_subparser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one command; every way it can end is one line at most and an exit status."""
    signals = SIGNALS
    previous = install_signal_handlers()
    hook, sys.unraisablehook = sys.unraisablehook, partial(_unraisable, sys.unraisablehook)
    try:
        return _dispatch(sys.argv[1:] if argv is None else list(argv))
    except KeyboardInterrupt as exc:  # Interrupted (SIGTERM or SIGINT) or Python's own SIGINT
        _ignore(signals)
        signum = getattr(exc, "signum", signal.SIGINT)
        print(f"rig: interrupted ({signal.Signals(signum).name})", file=sys.stderr)
        return 128 + signum
    except RigError as exc:
        print(f"rig: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:  # the machine refused (disk full, permissions): not rig's bug
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"rig: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return EXIT_USAGE
    except Exception as exc:  # the last resort: one line, the traceback kept in a file
        _ignore(signals)
        print(f"rig: internal error: {_one_line(exc)} ({_saved(exc)})", file=sys.stderr)
        return EXIT_INTERNAL
    finally:
        sys.unraisablehook = hook
        for s, handler in previous.items():
            signal.signal(s, handler)


def _dispatch(argv: list[str]) -> int:
    known = {name for _, names in COMMANDS for name in names}
    parser = build_parser(argv[0] if argv and argv[0] in known else None)
    args = parser.parse_args(argv)
    _refuse_empty(parser, args)
    func: Callable[[argparse.Namespace], int] = args.func
    return func(args)


def _refuse_empty(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """An empty argument (`--out ''`, `--storage "$UNSET"`) is refused: taken as absent it
    silently gave the default (a run folder under runs/, the study's SQLite, no --json file),
    and as a path it meant the working folder. No argument of rig's takes an empty text."""
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    command = sub.choices[args.command]
    for action in command._actions:
        if getattr(args, action.dest, None) == "":
            name = "/".join(action.option_strings) or action.dest
            command.error(f"argument {name}: an empty value (leave the argument out for "
                          "its default)")


# A signal taken while a module is imported must not raise there: in a module lock's weakref
# callback it is printed as "Exception ignored" and dropped, and the command goes on; in a
# class body's __set_name__ (a dataclass field of a library being imported) Python wraps it
# in a RuntimeError, an internal error. It is raised again this much later, to whatever
# handler is then in place (a run that has started since stops safely on it).
DEFER_S = 0.005


def _in_import_system(frame) -> bool:
    """Whether a module is being imported anywhere up the stack from `frame`."""
    while frame is not None:
        if frame.f_code.co_filename.startswith("<frozen importlib"):
            return True
        frame = frame.f_back
    return False


def _defer(signum: int) -> None:
    """Take signum again DEFER_S from now, and again after that while the import runs."""
    def again(_alarm: int, frame) -> None:
        if _in_import_system(frame):
            signal.setitimer(signal.ITIMER_REAL, DEFER_S)
        else:
            signal.raise_signal(signum)

    signal.signal(signal.SIGALRM, again)
    signal.setitimer(signal.ITIMER_REAL, DEFER_S)


def _interrupt(signum: int, frame) -> None:
    """SIGINT and SIGTERM outside a run (which installs its own, safe-stopping handler)."""
    if _in_import_system(frame):
        _defer(signum)
        return
    raise Interrupted(signum)


def _unraisable(previous: Callable, args) -> None:
    """An exception raised where Python cannot pass it on (a weakref callback, a finalizer,
    anywhere the collector runs) is printed as "Exception ignored" and dropped: an Interrupted
    of `_interrupt` there would lose the Ctrl-C, and the command went on (`rig tune --jobs`, in
    a WeakKeyDictionary's callback). Its signal is taken again instead."""
    if isinstance(args.exc_value, Interrupted):
        _defer(args.exc_value.signum)
    else:
        previous(args)


def _ignore(signals: tuple[signal.Signals, ...]) -> None:
    """A second signal while the last line is printed must not become a traceback."""
    for s in signals:
        signal.signal(s, signal.SIG_IGN)


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text[:300]}" if text else type(exc).__name__


def _saved(exc: BaseException) -> str:
    """Write exc's traceback to the run folder (when a run had one) or rig's state folder
    ($XDG_STATE_HOME/rig, ~/.local/state/rig, else the temporary folder); say where."""
    import tempfile
    import traceback
    from datetime import datetime

    from rig.host import rundir

    text = "".join(traceback.format_exception(exc))
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    name = f"traceback-{stamp}-{os.getpid()}.txt"
    state = Path(os.environ.get("XDG_STATE_HOME") or Path.home() / ".local" / "state") / "rig"
    candidates = [Path(tempfile.gettempdir()) / "rig" / name, state / name]
    if rundir.ACTIVE is not None:
        candidates.append(rundir.RunFolder(rundir.ACTIVE).traceback)
    for path in reversed(candidates):
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text)
        except OSError:
            continue
        return f"traceback saved in {path}"
    return "the traceback could not be saved anywhere"


if __name__ == "__main__":
    raise SystemExit(main())
