"""Reading files named by user input: regular files only, bounded size, no content echoed.

A spec can name any path (a ``csv`` reference, a baseline, an MCAP log to replay or re-run), and
the error it fails with ends up in a terminal or a CI log. So every such read goes through
:func:`read_user_file` / :func:`open_user_file`:

* the file is opened with ``O_NONBLOCK`` (a FIFO cannot block the open) and must be a regular
  file by ``fstat`` of the open descriptor (no TOCTOU between a check and the open): FIFOs,
  sockets and devices (``/dev/zero``, ``/dev/stdin``) are refused by their kind;
* at most ``max_bytes`` are read (``/proc`` files report size 0, so the cap is enforced on the
  bytes actually read, not on ``st_size`` alone);
* error messages name the file and what is wrong with it, never its content; where a line must
  be quoted, :func:`excerpt` returns it only when it is short and made of characters a numeric
  CSV line may hold (so ``/etc/shadow`` or ``/proc/self/environ`` are never echoed).
"""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import BinaryIO, Callable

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


def excerpt(text: str) -> str:
    """``text`` quoted for an error message if it is short and looks like numeric CSV, else a note
    of its length only (file content of any other kind is never echoed)."""
    text = text.strip()
    if len(text) <= EXCERPT_CHARS and all(c in _SAFE for c in text):
        return repr(text)
    return f"<{len(text)} characters, not shown>"


def _size(n: int) -> str:
    return f"{n / MiB:g} MiB" if n >= MiB else f"{n} bytes"


def write_atomically(path: str | os.PathLike, write: Callable[[Path], object]) -> Path:
    """Call ``write(tmp)`` on a temporary file beside ``path``, then rename it to ``path``: a signal or a
    full disk mid-write leaves the old file (or none), never half a figure or baseline."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp{path.suffix}")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path
