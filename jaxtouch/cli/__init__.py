"""The `jaxtouch` command line: one module per subcommand in this package.

Each module `jaxtouch/cli/<name>.py` defines

    def register(subparsers) -> None     # adds its parser, with set_defaults(func=run)
    def run(args) -> int | None          # does the work by calling library code

and is found automatically. Modules import heavy libraries (jax, mujoco) inside `run`,
so `jaxtouch --help` stays fast.

`main` is the one error boundary of every subcommand (the README's error contract):

- before any work, the output flags a subcommand declares (`_args.declare_outputs`) and its
  `--seed` are checked, so a long run never ends in an output it cannot write;
- a user's mistake (a `JaxtouchError`, an operating-system error on a path, a parser limit such
  as an oversized CSV field or too deeply nested JSON) is one line `jaxtouch: error: ...` on
  stderr and exit status 2; argparse's own usage errors also exit 2;
- Ctrl-C (SIGINT) exits 130 and SIGTERM 143, each with one line, after the work in flight has
  cleaned up (no partial output; resumable state kept where a subcommand has one);
- anything else is a bug: its traceback is printed, then a line saying so, and the status is 1.
"""

from __future__ import annotations

import argparse
import csv
import importlib
import os
import pkgutil
import signal
import sys
import threading
import traceback

from jaxtouch.core import interrupts
from jaxtouch.core.errors import JaxtouchError, Terminated

EXIT_USER_ERROR = 2
EXIT_BUG = 1
EXIT_SIGINT = 128 + signal.SIGINT     # 130
EXIT_SIGTERM = 128 + signal.SIGTERM   # 143

PARSER_LIMITS = (csv.Error, RecursionError, UnicodeError)
"""Exceptions of input parsers that a user's file can cause; reported as user errors."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="jaxtouch",
        description="Reconstruct deformable objects from sparse touches and choose where to touch next.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{__name__}.{info.name}")
        if hasattr(module, "register"):
            module.register(subparsers)
    return parser


def flag_message(error: JaxtouchError, flags: dict[str, str] | None = None) -> str:
    """The error's message, with the library argument it starts with named as its flag
    (`flags` maps an argument to a flag spelled otherwise, e.g. learning_rate -> --lr)."""
    text, argument = str(error), getattr(error, "argument", None)
    if argument and text.startswith(argument) and not argument.startswith("-"):
        flag = (flags or {}).get(argument, "--" + argument.replace("_", "-"))
        return flag + text[len(argument):]
    return text


def os_error_message(error: OSError) -> str:
    """One line for an operating-system error: the path(s) and the system's reason."""
    reason = error.strerror or str(error) or type(error).__name__
    if error.filename is not None:
        paths = f"{error.filename}" + (f" -> {error.filename2}" if error.filename2 is not None else "")
        return f"{paths}: {reason}"
    return reason


def _one_line(text: str) -> str:
    return " ".join(str(text).split()) or "(no message)"


class _SignalsRaise:
    """While active (main thread only): SIGINT raises KeyboardInterrupt and SIGTERM `Terminated`,
    each also noted in `jaxtouch.core.interrupts` so an interrupt swallowed by native code is
    raised again at the next safe point of a long loop."""

    def __enter__(self):
        self.previous = {}
        self.hook = None
        if threading.current_thread() is threading.main_thread():
            interrupts.clear()
            for signum in (signal.SIGINT, signal.SIGTERM):
                if signal.getsignal(signum) is not signal.SIG_IGN:  # a signal the caller ignores stays ignored
                    self.previous[signum] = signal.signal(signum, self._raise)
            # An interrupt raised inside a garbage-collector callback (JAX has one) cannot propagate:
            # Python prints it as "unraisable" and drops it. It is noted and raised again later, so
            # its traceback is noise; every other unraisable exception still reaches the hook.
            previous_hook = sys.unraisablehook

            def hook(unraisable):
                if isinstance(unraisable.exc_value, KeyboardInterrupt) and interrupts.pending() is not None:
                    return
                previous_hook(unraisable)

            self.hook, self.previous_hook = hook, previous_hook
            sys.unraisablehook = hook
        return self

    @staticmethod
    def _raise(signum, frame):
        interrupts.note(signum)
        raise Terminated() if signum == signal.SIGTERM else KeyboardInterrupt()

    def __exit__(self, *exc):
        for signum, handler in self.previous.items():
            signal.signal(signum, handler)
        if self.hook is not None and sys.unraisablehook is self.hook:
            sys.unraisablehook = self.previous_hook
        return False  # the noted signal stays noted for `run_args`, which clears it


def _say_interrupted(text: str) -> None:
    """Print the interrupt's line with further SIGINT/SIGTERM held off, so a second Ctrl-C cannot
    break it into a traceback; the handlers are restored after (main may run in-process again)."""
    if threading.current_thread() is not threading.main_thread():
        print(text, file=sys.stderr)
        return
    previous = {s: signal.signal(s, signal.SIG_IGN) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        print(text, file=sys.stderr)
        sys.stderr.flush()
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


MUJOCO_STACK = "mujoco==4.2.0 mujoco-mjx==4.2.0 warp-lang==1.20.1"
"""The matched MuJoCo stack pyproject.toml pins (kept equal to it by tests/cli/test_error_boundary.py)."""


def missing_dependency_message(module: str) -> str:
    """The one line for a dependency that is not importable (an install without it, or a GPU host
    whose site folder lacks it)."""
    top = module.split(".")[0]
    if top in ("mujoco", "warp"):
        return (f"this command needs MuJoCo, but the module {module!r} is not installed; "
                f"install the pinned stack: pip install {MUJOCO_STACK}")
    return f"this command needs the module {module!r}, which is not installed; reinstall jaxtouch (pip install jaxtouch) to get its dependencies"


def run_args(args: argparse.Namespace) -> int:
    """Run a parsed subcommand behind the error boundary; returns the exit status."""
    from jaxtouch.cli import _args

    flags = getattr(args, "_flags", None)
    try:
        try:
            with _SignalsRaise():
                _args.check_up_front(args)
                return int(args.func(args) or 0)
        except BaseException as e:
            # An interrupt can surface as another error: a C extension whose import a pending
            # signal broke ("ImportError: initialization failed"). Once a signal was noted, the
            # run was interrupted, whatever exception unwound it.
            signum = interrupts.pending()
            if signum is not None and not isinstance(e, KeyboardInterrupt):
                raise (Terminated() if signum == signal.SIGTERM else KeyboardInterrupt()) from None
            raise
        finally:
            interrupts.clear()
    except JaxtouchError as e:
        print(f"jaxtouch: error: {_one_line(flag_message(e, flags))}", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt as e:  # Ctrl-C, or SIGTERM (Terminated)
        terminated = isinstance(e, Terminated)
        hint = getattr(args, "_on_interrupt", None)
        _say_interrupted(f"jaxtouch: {'terminated (SIGTERM)' if terminated else 'interrupted'}"
                         + (f"; {hint}" if hint else ""))
        return EXIT_SIGTERM if terminated else EXIT_SIGINT
    except OSError as e:
        print(f"jaxtouch: error: {_one_line(os_error_message(e))}", file=sys.stderr)
        return EXIT_USER_ERROR
    except PARSER_LIMITS as e:
        what = "input nested too deeply" if isinstance(e, RecursionError) else f"unreadable input ({_one_line(e)})"
        print(f"jaxtouch: error: {what}", file=sys.stderr)
        return EXIT_USER_ERROR
    except Exception as e:  # noqa: BLE001 (the boundary: a bug keeps its traceback)
        if isinstance(e, ModuleNotFoundError) and (e.name or "").split(".")[0] not in ("", "jaxtouch"):
            print(f"jaxtouch: error: {missing_dependency_message(e.name)}", file=sys.stderr)
            return EXIT_USER_ERROR   # a dependency this install lacks, not a bug
        traceback.print_exc()
        print("jaxtouch: internal error: this is a bug in jaxtouch, not a problem with your input; "
              "please report it with the traceback above", file=sys.stderr)
        return EXIT_BUG


def main(argv: list[str] | None = None) -> int:
    """The `jaxtouch` program. With `argv` None (run as the program) an interrupted run ends the
    process at once after its cleanup (`os._exit`): an interrupt that lands inside an XLA
    compilation leaves JAX in a state that crashes the interpreter's own teardown (SIGSEGV)."""
    status = run_args(build_parser().parse_args(argv))
    if argv is None and status in (EXIT_SIGINT, EXIT_SIGTERM):
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except Exception:  # noqa: BLE001 (a closed pipe: nothing more to say)
                pass
        os._exit(status)
    return status


if __name__ == "__main__":
    sys.exit(main())
