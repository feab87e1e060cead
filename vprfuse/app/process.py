"""The ``vprfuse`` process: signals, a closed pipe, exit codes and the one ``vprfuse: error:`` line.

Exit codes: 0 success; 2 a user error (one line on stderr saying what and how to fix it; checked before any heavy
work where it can be); 3 (:data:`EXIT_UNSCORED`) ``smooth``/``compare`` ran and wrote their outputs but nothing could
be scored (``metrics.json`` field ``not_scored`` and stderr say why; ``--allow-unscored`` makes that 0); 4 ``sweep``
ran but some pairs failed; 128+n interrupted by signal n (SIGINT, SIGTERM, SIGHUP: temporaries removed, one line
saying what is on disk); 1 an internal error.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from vprfuse.errors import VprfuseError
from vprfuse.fileio import INTERRUPT_SIGNALS

#: Exit code of a run that wrote its outputs but could not be scored.
EXIT_UNSCORED = 3


class Interrupted(KeyboardInterrupt):
    """SIGINT, SIGTERM or SIGHUP arrived: unwinds like Ctrl-C so that every temporary is removed."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def _on_signal(signum: int, frame: Any) -> None:
    raise Interrupted(signum)


class PipeGuard:
    """A stdout/stderr that treats a closed reader (``| head``) as the end of output rather than an error."""

    def __init__(self, stream: Any):
        self._stream = stream
        self.closed_reader = False

    def _closed(self) -> None:
        self.closed_reader = True
        try:  # later writes, and the interpreter's last flush, go nowhere instead of failing
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, self._stream.fileno())
            os.close(devnull)
        except (OSError, ValueError, AttributeError):
            pass

    def write(self, text: str) -> int:
        if not self.closed_reader:
            try:
                return self._stream.write(text)
            except BrokenPipeError:
                self._closed()
        return len(text)

    def flush(self) -> None:
        if not self.closed_reader:
            try:
                self._stream.flush()
            except BrokenPipeError:
                self._closed()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stream, name)


def interrupted(signum: int, outputs: Sequence[str | None], mark: int) -> int:
    """Remove what is left of this run's temporaries; say truthfully what is on disk; exit code 128+n.

    ``outputs``: the run's output paths (``--out``, ``--out-bag``); each is reported, as each is committed alone.
    """
    from vprfuse import fileio

    states = []
    for out in (o for o in outputs if o):
        if fileio.committed(out, since=mark):
            states.append(f"{out} holds the complete new output")
        elif os.path.lexists(out):
            states.append(f"{out} was left as it was")
        else:
            states.append(f"{out} was not written")
    return report_interrupt(signum, "; ".join(states) or "no output was written")


def report_interrupt(signum: int, state: str) -> int:
    """Remove what is left of this run's temporaries, say ``state`` (what is on disk) in one line; 128+n."""
    from vprfuse import fileio

    fileio.cleanup()
    print(f"vprfuse: interrupted by {signal.Signals(signum).name}; {state}; temporary files removed", file=sys.stderr)
    return 128 + signum


@contextlib.contextmanager
def guarded_streams() -> Iterator[None]:
    """stdout and stderr as :class:`PipeGuard` while the command runs, flushed while still guarded, then restored."""
    streams = sys.stdout, sys.stderr
    sys.stdout, sys.stderr = (None if s is None else PipeGuard(s) for s in streams)
    try:
        yield
    finally:
        if sys.stdout is not None:  # flushed while guarded: a reader that left after the last write is no error
            sys.stdout.flush()
        sys.stdout, sys.stderr = streams


def interruptible(run: Callable[[], int], args: argparse.Namespace, as_program: bool) -> int:
    """``run()`` with SIGINT, SIGTERM and SIGHUP unwinding like Ctrl-C (:class:`Interrupted`); its exit code, or
    128+n and one line saying what is on disk when signal n arrived.

    Parameters
    ----------
    run : callable
        The command, returning its exit code.
    args : argparse.Namespace
        Its arguments: ``command`` names it in the output markers, ``out`` and ``out_bag`` are reported on an
        interrupt.
    as_program : bool
        The process is the program (argv from the command line): the signals stay ignored after ``run`` instead of
        getting their earlier handlers back.
    """
    from vprfuse.fileio import commit_mark, set_command

    mark = commit_mark()
    set_command(args.command)
    handlers = {}
    if threading.current_thread() is threading.main_thread():
        for s in INTERRUPT_SIGNALS:
            handlers[s] = signal.signal(s, _on_signal)
    try:
        return run()
    except KeyboardInterrupt as exc:
        for s in handlers:  # a second Ctrl-C must not cut the clean-up short
            signal.signal(s, signal.SIG_IGN)
        outputs = (getattr(args, "out", None), getattr(args, "out_bag", None))
        return interrupted(getattr(exc, "signum", signal.SIGINT), outputs, mark)
    finally:
        # as the program the outputs are complete and only the exit is left: a signal now must not end the process
        # with 128+n and no line, so it is ignored; blocked meanwhile, so that none lands half-way through the swap
        # of handlers
        blocked = signal.pthread_sigmask(signal.SIG_BLOCK, list(handlers)) if handlers else None
        for s, h in handlers.items():
            signal.signal(s, signal.SIG_IGN if as_program else signal.SIG_DFL if h is None else h)
        if blocked is not None:
            signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
        set_command(None)


def report_errors(command: Callable[[argparse.Namespace], int], args: argparse.Namespace) -> int:
    """``command(args)``'s exit code; a user's error (:class:`~vprfuse.errors.VprfuseError`, a missing or clashing
    path) is one ``vprfuse: error: ...`` line and exit 2, any other a traceback, one line and exit 1."""
    try:
        return command(args)
    except (VprfuseError, FileNotFoundError, FileExistsError, NotADirectoryError, IsADirectoryError) as exc:
        msg = " ".join(str(exc).split())
        print(f"vprfuse: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        raise
    except Exception as exc:  # an internal error: say so plainly, keep the traceback for a bug report
        import traceback

        traceback.print_exc()
        print(
            f"vprfuse: internal error ({type(exc).__name__}); please report it with the traceback above",
            file=sys.stderr,
        )
        return 1
