"""SIGINT/SIGTERM handling of the ``rodrun`` command, installed first thing (``rodrun.__main__.main``,
before the CLI itself is imported; again, idempotently, in :func:`rodrun.cli.main`).

Light on purpose (standard library only): it is installed before numpy, numba, pydantic or the
spec are imported, so a signal at *any* moment of a command ends it the same way -- exit code
130 and one line on stderr -- never with a traceback, a wrapped ``KeyboardInterrupt`` (e.g.
``RuntimeError: Error calling __set_name__`` when it lands inside an import) or a bare 143.

Two phases:

* **immediate** (the default: start-up, spec validation, reading inputs): nothing of the
  command's output exists yet, so the handler prints the line and ends the process at once
  (``os._exit(130)``; no half-done import or clean-up code runs after it);
* **deferred** (inside :func:`deferred`: the run loop, finalizing the log, writing metrics): the
  signal is only recorded; the run loop polls :func:`requested` and stops at the next tick, the
  log is finalized, and the command exits 130. A third signal in this phase forces the exit
  (escape hatch for a hung sink), saying that the log may lack its end record.
  ``deferred(after_start=True)`` (around ``rodrun sim``) is deferred only once
  :func:`mark_started` was called (by rodrun.runner.StopFlag, before the run directory exists).

Before an immediate exit the registered cleanups run (:func:`on_immediate_exit`: e.g. stopping
the ``rerun`` process that serves a viewer). When the command returns, :func:`block_at_exit`
blocks both signals: interpreter shutdown would otherwise restore the default handlers, and a
late signal would end the process as -2 with no message.

SIGPIPE keeps Python's default (ignored: a closed pipe raises BrokenPipeError, handled at the CLI
edge) and SIGXFSZ is ignored, so a write over ``ulimit -f`` raises EFBIG naming the file instead
of killing the process with no message.
"""

from __future__ import annotations

import os
import signal
import sys
from contextlib import contextmanager
from typing import Iterator

EXIT_INTERRUPTED = 130
SIGNALS = (signal.SIGINT, signal.SIGTERM)
FORCE_AFTER = 3  # signals in the deferred phase before the process is ended regardless

_installed = False
_depth = 0  # nesting of deferred()
_armed = 0  # nesting of deferred(after_start=True)
_started = False  # mark_started() was called: a run (and its log) exists from here on
_received: list[int] = []
_cleanups: list = []  # callables run before an immediate exit (e.g. stop a viewer process)


def _name(signum: int) -> str:
    try:
        return signal.Signals(signum).name
    except ValueError:  # pragma: no cover
        return f"signal {signum}"


def _say(line: str) -> None:
    try:
        os.write(2, (line + "\n").encode())  # no Python buffering: safe inside a handler
    except OSError:
        pass


def _exit_now(line: str) -> None:
    for cleanup in list(_cleanups):
        try:
            cleanup()
        except Exception:  # noqa: BLE001 - exiting anyway
            pass
    _say(line)
    os._exit(EXIT_INTERRUPTED)


def _handle(signum: int, frame: object) -> None:
    _received.append(signum)
    if _depth == 0 and not (_armed and _started):
        _exit_now(f"interrupted: {_name(signum)} (stopped before any run log was started)")
    if len(_received) >= FORCE_AFTER:
        _exit_now(f"interrupted: forced by a {len(_received)}rd signal; the log may lack its end record")


def on_immediate_exit(cleanup) -> None:
    """Run ``cleanup()`` if a signal ends the process at once (os._exit skips atexit handlers)."""
    _cleanups.append(cleanup)


def forget_cleanup(cleanup) -> None:
    if cleanup in _cleanups:
        _cleanups.remove(cleanup)


def install() -> None:
    """Install the handlers (main thread only; idempotent)."""
    global _installed
    for sig in SIGNALS:
        signal.signal(sig, _handle)
    if hasattr(signal, "SIGXFSZ"):
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    _installed = True


def block_at_exit() -> int | None:
    """Block SIGINT/SIGTERM for the rest of the process (interpreter shutdown restores the default
    handlers, and a signal then would end it as -2 with no message); returns a signal that is
    already recorded or pending, which the caller reports."""
    try:
        signal.pthread_sigmask(signal.SIG_BLOCK, SIGNALS)
        pending = [s for s in SIGNALS if s in signal.sigpending()]
    except (AttributeError, OSError, ValueError):  # pragma: no cover - not POSIX
        pending = []
    if pending and not _received:
        _received.append(int(pending[0]))
    return requested()


def installed() -> bool:
    """True in the ``rodrun`` command (handlers installed), False for library use."""
    return _installed


def requested() -> int | None:
    """The first signal received, or None."""
    return _received[0] if _received else None


def consume() -> int | None:
    """Forget the signals received (e.g. the Ctrl-C that ends ``--serve``); returns the first."""
    first = requested()
    _received.clear()
    return first


def describe() -> str:
    first = requested()
    return "" if first is None else _name(first)


@contextmanager
def deferred(*, after_start: bool = False) -> Iterator[None]:
    """Within this block a signal is recorded, not acted on (see the module docstring).

    ``after_start``: only once :func:`mark_started` was called (before that the phase stays
    immediate), e.g. around a whole ``rodrun sim``: a signal before the run exits at once with
    nothing written, one after it was started lets the log be finalized and the summary printed.
    """
    global _depth, _armed
    if after_start:
        _armed += 1
    else:
        _depth += 1
    try:
        yield
    finally:
        if after_start:
            _armed -= 1
        else:
            _depth -= 1


def mark_started() -> None:
    """A run is starting (called by rodrun.runner.StopFlag): outputs exist from here on."""
    global _started
    _started = True


def stdout_closed() -> None:
    """Standard output went away (``rodrun schema | head -1``): end quietly, like ``cat`` would.

    Python would report the BrokenPipeError again when it flushes stdout at exit; pointing stdout
    at /dev/null first avoids that.
    """
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass
