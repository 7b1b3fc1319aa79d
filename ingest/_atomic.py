"""Atomic file output: readers see the previous file or the complete new one, never half.

The bytes go to a temporary file beside the target (same folder, so the same file system),
are flushed and ``fsync``-ed, and the temporary file is renamed over the target with
:func:`os.replace` (atomic on POSIX and Windows); the folder is ``fsync``-ed too so the
rename survives a power cut. When the writer raises — any exception, a full disk
(``OSError(ENOSPC)``), Ctrl-C (``KeyboardInterrupt``) — the temporary file is removed and the
previous file is untouched. A process killed outright (SIGKILL) can leave only a hidden
temporary file (``.<name>.tmp-…``), never a partial target.

This lives in :mod:`ingest`, the lowest package that does I/O, so :mod:`replay` and
:mod:`nearcubic` share one implementation.
"""

from __future__ import annotations

import contextlib
import os
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import IO

__all__ = ["TEMPORARY_PREFIX", "atomic_path", "atomic_write"]

#: Temporary files start with this (hidden; ``pyarrow.dataset`` ignores names starting with
#: "." so a dataset being rewritten never shows them).
TEMPORARY_PREFIX = "."


def _temporary_name(target: Path) -> Path:
    return target.with_name(
        f"{TEMPORARY_PREFIX}{target.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    )


def _fsync_folder(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # e.g. Windows: folders cannot be opened; the rename is still atomic
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary path to write to; it replaces `path` when the block ends without error.

    For writers that insist on a file name (e.g. some library ``save`` functions). The
    temporary file is ``fsync``-ed before the rename.

    Parameters
    ----------
    path : path
        The target. Its folder must exist.

    Yields
    ------
    pathlib.Path
        Where to write (same folder as `path`).
    """
    target = Path(path)
    tmp = _temporary_name(target)
    try:
        yield tmp
        if not tmp.exists():
            raise FileNotFoundError(f"the writer did not create the temporary file {str(tmp)!r}")
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, target)
    except BaseException:  # KeyboardInterrupt too: nothing partial stays behind
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    _fsync_folder(target.parent)


@contextlib.contextmanager
def atomic_write(
    path: str | os.PathLike,
    mode: str = "w",
    *,
    encoding: str | None = None,
    newline: str | None = None,
) -> Iterator[IO]:
    """Open a temporary file beside `path`; it replaces `path` when the block ends cleanly.

    Parameters
    ----------
    path : path
        The target. Its folder must exist.
    mode : {"w", "wb"}
        Text or binary.
    encoding, newline : str, optional
        As :func:`open` (text mode).

    Yields
    ------
    file object
        Open for writing. On leaving the block it is flushed, ``fsync``-ed and renamed over
        `path`; on an exception it is removed and `path` keeps its previous content.

    Examples
    --------
    >>> with atomic_write("out.csv", encoding="ascii", newline="") as f:  # doctest: +SKIP
    ...     f.write("t_s\\n0.0\\n")
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"Expected `mode` 'w' or 'wb', got {mode!r}")
    with atomic_path(path) as tmp:
        with open(tmp, mode, encoding=encoding, newline=newline) as f:
            yield f
            f.flush()
