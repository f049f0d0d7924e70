"""Reading files named by user input, and writing user-named outputs: the one reader and the one writer.

A spec can name any path (a ``csv`` reference, a baseline, an MCAP log to replay or re-run), and
the error it fails with ends up in a terminal or a CI log. So every such read goes through
:func:`read_user_file` / :func:`open_user_file`:

* the file is opened with ``O_NONBLOCK`` (a FIFO cannot block the open) and must be a regular
  file by ``fstat`` of the open descriptor (no TOCTOU between a check and the open): FIFOs,
  sockets and devices (``/dev/zero``, ``/dev/stdin``) are refused by their kind;
* at most ``max_bytes`` are read (``/proc`` files report size 0, so the cap is enforced on the
  bytes actually read, not on ``st_size`` alone);
* JSON files (:func:`read_user_json`: metrics.json, baselines, sweep.json) and journals read line by
  line (:func:`iter_user_lines`: results.jsonl) get the same checks, plus a depth and line bound;
* error messages name the file and what is wrong with it, never its content; where a line must
  be quoted, :func:`excerpt` returns it only when it is short and made of characters a numeric
  CSV line may hold (so ``/etc/shadow`` or ``/proc/self/environ`` are never echoed).

Every user-named output (``export -o``, ``plot -o``, ``check --update``, ``fit --out``, ``sweep --out``'s
tables, ``replay --save``) is written by :func:`write_atomically`, or prepared by
:func:`prepare_stream_target` where a library streams into the file itself (Rerun): regular files
only (no devices, FIFOs, directories or symlinks), never a run's or a sweep's own files, replaced
by an atomic rename (or, streamed, as a new file).
"""

from __future__ import annotations

import itertools
import os
import stat
from pathlib import Path
from typing import Any, BinaryIO, Callable, Iterator

MiB = 1 << 20

#: characters a numeric CSV line (or a header of short column names) may hold
_SAFE = frozenset("0123456789+-.,;eE \tnaNAifIFtxyTXY#_")
EXCERPT_CHARS = 40


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


def open_user_file(path: str | os.PathLike, what: str, error: Callable[[str], Exception]) -> BinaryIO:
    """Open ``path`` for binary reading if it is a regular file; else raise ``error(message)``.

    ``what`` names the file's role in the message (``"CsvTrajectory.path"``, ``"baseline"``, ...).
    """
    path = Path(path)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise error(f"{what} {str(path)!r}: cannot read: file not found") from None
    except IsADirectoryError:
        raise error(f"{what} {str(path)!r}: cannot read: a directory, not a file") from None
    except OSError as exc:
        raise error(f"{what} {str(path)!r}: cannot read: {exc.strerror or type(exc).__name__}") from None
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            raise error(f"{what} {str(path)!r}: cannot read: {_kind(mode)} (only regular files are read)")
        os.set_blocking(fd, True)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def read_user_file(path: str | os.PathLike, what: str, error: Callable[[str], Exception], *,
                   max_bytes: int) -> bytes:
    """The bytes of a regular file of at most ``max_bytes``; anything else raises ``error(message)``."""
    with open_user_file(path, what, error) as f:
        try:
            data = f.read(max_bytes + 1)
        except OSError as exc:
            raise error(f"{what} {str(path)!r}: cannot read: {exc.strerror or type(exc).__name__}") from None
    if len(data) > max_bytes:
        raise error(f"{what} {str(path)!r}: cannot read: larger than the {_size(max_bytes)} limit")
    return data


def read_user_text(path: str | os.PathLike, what: str, error: Callable[[str], Exception], *,
                   max_bytes: int) -> str:
    """:func:`read_user_file` decoded as UTF-8 text; a binary file (NUL bytes, bad UTF-8) is refused
    without quoting it."""
    data = read_user_file(path, what, error, max_bytes=max_bytes)
    if b"\0" in data:
        raise error(f"{what} {str(path)!r}: cannot read: not a text file (it holds NUL bytes)")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{what} {str(path)!r}: cannot read: not UTF-8 text (bad byte at offset {exc.start})") from None


def parse_json(text: str, what: str, path: str | os.PathLike, error: Callable[[str], Exception]) -> Any:
    """JSON text -> data; invalid JSON, or JSON nested too deeply for the parser (a RecursionError),
    raises ``error`` naming the file and the line, never quoting it."""
    import json

    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise error(f"{what} {str(path)!r}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
    except RecursionError:
        raise error(f"{what} {str(path)!r}: not valid JSON (nested too deeply)") from None


def read_user_json(path: str | os.PathLike, what: str, error: Callable[[str], Exception], *,
                   max_bytes: int = MiB) -> Any:
    """The parsed JSON of a regular file of at most ``max_bytes`` (metrics.json, a baseline, sweep.json):
    every problem -- kind, size, encoding, syntax, depth -- is ``error(one line naming the file)``."""
    return parse_json(read_user_text(path, what, error, max_bytes=max_bytes), what, path, error)


def iter_user_lines(path: str | os.PathLike, what: str, error: Callable[[str], Exception], *,
                    max_bytes: int, max_line: int = MiB) -> Iterator[tuple[int, str]]:
    """(line number, text) of each line of a regular text file read in a bounded stream (a journal such
    as results.jsonl): more than ``max_bytes`` in all or ``max_line`` in one line raises ``error``; a
    line that is not UTF-8 raises too. The last line may lack its newline (a torn write): it is
    yielded as it is, for the caller to judge."""
    total = 0
    with open_user_file(path, what, error) as f:
        for number in itertools.count(1):
            try:
                raw = f.readline(max_line + 1)
            except OSError as exc:
                raise error(f"{what} {str(path)!r}: cannot read: {exc.strerror or type(exc).__name__}") from None
            if not raw:
                return
            total += len(raw)
            if len(raw) > max_line:
                raise error(f"{what} {str(path)!r}: line {number} is longer than the {_size(max_line)} limit")
            if total > max_bytes:
                raise error(f"{what} {str(path)!r}: cannot read: larger than the {_size(max_bytes)} limit")
            try:
                yield number, raw.decode("utf-8")
            except UnicodeDecodeError:
                raise error(f"{what} {str(path)!r}: line {number} is not UTF-8 text") from None


def excerpt(text: str) -> str:
    """``text`` quoted for an error message if it is short and looks like numeric CSV, else a note
    of its length only (file content of any other kind is never echoed)."""
    text = text.strip()
    if len(text) <= EXCERPT_CHARS and all(c in _SAFE for c in text):
        return repr(text)
    return f"<{len(text)} characters, not shown>"


def _size(n: int) -> str:
    return f"{n / MiB:g} MiB" if n >= MiB else f"{n} bytes"


# ----------------------------------------------------------------- outputs
#: a run directory's own files (rodrun.runner writes them; no user-named output may replace them)
RUN_FILES = ("run.mcap", "spec.resolved.yaml", "metrics.json")
#: a sweep directory's own records (rodrun.sweep): its definition, journal and lock
SWEEP_FILES = ("sweep.json", "results.jsonl", ".lock")


def _owned_by(target: Path) -> str | None:
    """'run' / 'sweep' when ``target`` (resolved) is one of the own files of a run / sweep directory."""
    parent = target.parent
    if target.name in RUN_FILES and any((parent / n).is_file() for n in ("run.mcap", "spec.resolved.yaml")):
        return "run"
    if target.name in SWEEP_FILES and (parent / "sweep.json").is_file():
        return "sweep"
    return None


def check_output_target(path: str | os.PathLike, what: str = "output") -> Path:
    """Refuse (OutputError, exit 2) an output ``path`` rodrun must not write, before anything is written:

    * an existing target that is not a regular file (``/dev/null``, ``/dev/full``, a FIFO, a socket, a
      directory): the rename would replace a device node or a pipe;
    * a symbolic link (to anything, or dangling): rodrun replaces only files it can see, never what
      a link planted in a shared directory points to;
    * one of a run directory's own files (``RUN/run.mcap``, ``RUN/metrics.json``,
      ``RUN/spec.resolved.yaml``) or a sweep directory's records (``sweep.json``, ``results.jsonl``),
      also reached through ``..`` or a symlinked directory: an export over ``run.mcap`` would destroy the run;
    * a target whose directory does not exist.

    Writers that stream (Rerun's ``save``) call :func:`prepare_stream_target`; everything else writes
    through :func:`write_atomically`, which calls this. ``what`` names the option in the message (``-o``).
    """
    from .errors import OutputError

    path = Path(path)
    real = Path(os.path.realpath(path.parent)) / path.name  # the directory resolved, the name as given
    try:
        mode = os.lstat(real).st_mode
    except (FileNotFoundError, NotADirectoryError):
        mode = None  # a new file (its directory is checked below)
    except OSError as exc:
        raise OutputError(f"{what} {path}: cannot write: {exc.strerror or type(exc).__name__}") from None
    if mode is not None and stat.S_ISLNK(mode):
        raise OutputError(f"{what} {path}: is a symbolic link (to {os.readlink(real)}); rodrun replaces only "
                          "regular files (give the file itself)")
    if mode is not None and not stat.S_ISREG(mode):
        raise OutputError(f"{what} {path}: exists and is {_kind(mode)}, not a regular file "
                          "(rodrun writes outputs only as regular files)")
    owner = _owned_by(real)
    if owner is not None:
        raise OutputError(f"{what} {path}: is the {owner} directory's own {real.name} "
                          f"(refusing to replace it; choose another file)")
    if not real.parent.is_dir():
        why = f"{path.parent} is not a directory" if real.parent.exists() else f"directory {path.parent} does not exist"
        raise OutputError(f"{what} {path}: {why}")
    return path


def prepare_stream_target(path: str | os.PathLike, what: str = "output") -> Path:
    """:func:`check_output_target`, then remove an existing (regular) file at ``path`` so that a writer
    that streams into it creates a new file: a hard link of the old one elsewhere (a run's ``run.mcap``)
    keeps its content instead of being truncated through the shared inode."""
    from .errors import OutputWriteError

    path = check_output_target(path, what)
    try:
        path.unlink(missing_ok=True)
    except OSError as exc:
        raise OutputWriteError(f"cannot write {path}: {exc.strerror or exc}") from None
    return path


def _umask() -> int:
    """The process umask, read without changing it (Linux's /proc; else the set-and-restore dance,
    which another thread could observe for a moment)."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def write_atomically(path: str | os.PathLike, write: Callable[[Path], object], what: str = "output") -> Path:
    """Call ``write(tmp)`` on a new temporary file beside ``path``, then rename it to ``path``: a signal or a
    full disk mid-write leaves the old file (or none), never half a figure or baseline.

    The target is checked first (:func:`check_output_target`: only regular files, never a run's own
    files; OutputError, exit 2). A failed write raises OutputWriteError naming ``path`` (exit 1) and
    leaves no temporary file. The temporary file is created exclusively (nothing planted at its name
    is followed); the result has the old file's permissions, or the umask's for a new one.
    """
    import tempfile

    from .errors import OutputWriteError

    path = check_output_target(path, what)
    real = Path(os.path.realpath(path.parent)) / path.name  # (not a symlink: check_output_target)
    try:
        old_mode = stat.S_IMODE(os.stat(real).st_mode)
    except OSError:
        old_mode = 0o666 & ~_umask()
    tmp = None
    try:
        fd, name = tempfile.mkstemp(prefix=f".{real.name}.", suffix=f".tmp{real.suffix}", dir=real.parent)
        tmp = Path(name)
        os.fchmod(fd, old_mode)
        os.close(fd)
        write(tmp)
        os.replace(tmp, real)
        tmp = None
    except OSError as exc:
        raise OutputWriteError(f"cannot write {path}: {exc.strerror or exc}") from None
    finally:
        if tmp is not None:
            tmp.unlink(missing_ok=True)
    return path
