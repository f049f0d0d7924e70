"""One exception hierarchy; the CLI maps it to exit codes in one place."""

from __future__ import annotations


class RodrunError(Exception):
    """Base class of every error rodrun raises on purpose.

    ``exit_code`` is what the CLI exits with; the message is one line that
    names the offending field or file and its value.
    """

    exit_code: int = 1


class ParameterError(RodrunError, ValueError):
    """An invalid model, controller or integrator parameter (names the field)."""

    exit_code = 2


class SpecError(RodrunError, ValueError):
    """An invalid experiment spec or --set override."""

    exit_code = 2


class LogError(RodrunError):
    """An unreadable, truncated or corrupt MCAP log."""

    exit_code = 2


class LogWriteError(LogError):
    """A run's files could not be written (disk full, ``ulimit -f``, permissions): names the file."""

    exit_code = 1


class OutputError(RodrunError):
    """A user-named output rodrun refuses to write (a device, FIFO or directory, a run's own files)."""

    exit_code = 2


class OutputWriteError(RodrunError):
    """A user-named output could not be written (disk full, ``ulimit -f``, permissions): names the file."""

    exit_code = 1


class ViewerError(RodrunError):
    """Rerun viewer could not be spawned / connected / served."""

    exit_code = 1


class ViewerUsageError(ViewerError):
    """A malformed Rerun option (--rerun value, mode, URL, fps): bad input."""

    exit_code = 2


class ConvergenceError(RodrunError):
    """An iterative solve (statics' Newton continuation) did not converge: says so, exit 3."""

    exit_code = 3


class DataError(RodrunError, ValueError):
    """Unusable measured data for `rodrun fit` (names the file, row and column)."""

    exit_code = 2


class Interrupted(RodrunError):
    """SIGINT/SIGTERM stopped a command at a point where it could stop cleanly (nothing half-written)."""

    exit_code = 130
