"""Atomic file writes: write to a temporary name in the target's folder, then rename.

A reader (or a later run) sees either the previous file or the complete new one, never a
truncated file, even when the writer is interrupted (Ctrl-C, an exception, a full disk). The
temporary file lives in the same directory as the target, so the final :func:`os.replace` is a
rename on one file system; it is hidden (leading dot), ends in ``.tmp`` plus the target's suffix
(``.cstr-pi.3f9a1c2e.tmp.png``), so writers that pick a format from the file name, such as
matplotlib's ``savefig``, still work, and it is removed when the write fails.

Files are not fsync'ed: the writes are atomic with respect to other processes and to
interruptions, not durable across a power cut. The parent directory must exist. A write that
fails for want of room (a full disk) raises an ``OSError`` that names the target, not the hidden
temporary file. A process killed outright (``SIGKILL``, a power cut) cannot remove its temporary
file: :func:`remove_stale_temporaries` deletes such leftovers from a folder.
"""

from __future__ import annotations

import os
import re
import secrets
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

__all__ = ["atomic_path", "atomic_write_bytes", "atomic_write_text", "remove_stale_temporaries"]

#: The name :func:`_reserve_temp` gives a temporary file: ``.STEM.XXXXXXXX.tmpSUFFIX`` (8 hex digits).
_TEMPORARY_NAME = re.compile(r"^\..+\.[0-9a-f]{8}\.tmp(\.[^.]*)?$")


def _reserve_temp(path: Path) -> Path:
    """Create a new, empty, hidden file next to ``path`` and return its name.

    ``os.open`` with ``O_EXCL`` and mode 0o666 gives the permissions an ordinary ``open(..., "w")``
    would (the umask applies), unlike :func:`tempfile.mkstemp`'s 0o600.
    """
    for _ in range(100):
        tmp = path.with_name(f".{path.stem}.{secrets.token_hex(4)}.tmp{path.suffix}")
        try:
            os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
        except FileExistsError:
            continue
        return tmp
    raise FileExistsError(f"could not create a temporary file next to {path}")  # pragma: no cover


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; rename it onto ``path`` when the block succeeds.

    For writers that take a file name (``Figure.savefig``, ``open``, CSV writers): write the
    complete file to the yielded path and close it inside the block. On any exception, Ctrl-C
    (``KeyboardInterrupt``) included, the temporary file is removed, ``path`` is left as it was,
    and the exception propagates.

    Parameters
    ----------
    path : str or path-like
        The final file. Its directory must exist; an existing file is replaced.

    Yields
    ------
    pathlib.Path
        The temporary file (created empty), in the same directory, with the same suffix.

    Examples
    --------
    >>> import tempfile
    >>> from pathlib import Path
    >>> scratch = tempfile.TemporaryDirectory()
    >>> folder = Path(scratch.name)
    >>> with atomic_path(folder / "table.csv") as tmp:
    ...     with open(tmp, "w") as fh:
    ...         _ = fh.write("a,b\\n1,2\\n")
    >>> (folder / "table.csv").read_text()
    'a,b\\n1,2\\n'
    >>> try:
    ...     with atomic_path(folder / "table.csv") as tmp:
    ...         _ = tmp.write_text("half a fi")
    ...         raise KeyboardInterrupt
    ... except KeyboardInterrupt:
    ...     pass
    >>> (folder / "table.csv").read_text()          # unchanged
    'a,b\\n1,2\\n'
    >>> sorted(p.name for p in folder.iterdir())     # no temporary file left
    ['table.csv']
    >>> scratch.cleanup()
    """
    path = Path(path)
    tmp = _reserve_temp(path)
    try:
        yield tmp
        os.replace(tmp, path)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        if err.filename is None or Path(err.filename) == tmp:  # name the file the caller asked for
            raise OSError(err.errno, err.strerror or str(err), str(path)) from err
        raise
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def remove_stale_temporaries(folder: str | os.PathLike) -> list[Path]:
    """Delete the temporary files of :func:`atomic_path` left in ``folder`` by a killed writer.

    Only regular files directly in ``folder`` whose names have the temporary pattern
    (``.STEM.XXXXXXXX.tmpSUFFIX``) are removed; subfolders are not searched. Call it before a
    writer starts in a folder no other writer is using at the same time (a running writer's
    temporary file would be removed under it).

    Parameters
    ----------
    folder : str or path-like
        The folder; a missing one holds nothing to remove.

    Returns
    -------
    list of pathlib.Path
        The removed files, sorted.

    Examples
    --------
    >>> import tempfile
    >>> from pathlib import Path
    >>> scratch = tempfile.TemporaryDirectory()
    >>> folder = Path(scratch.name)
    >>> _ = (folder / ".summary.0a1b2c3d.tmp.md").write_text("half a ta")   # left by a killed run
    >>> _ = (folder / "summary.md").write_text("# kept")
    >>> [p.name for p in remove_stale_temporaries(folder)], sorted(p.name for p in folder.iterdir())
    (['.summary.0a1b2c3d.tmp.md'], ['summary.md'])
    >>> scratch.cleanup()
    """
    folder = Path(folder)
    if not folder.is_dir():
        return []
    removed = []
    for entry in sorted(folder.iterdir()):
        if _TEMPORARY_NAME.match(entry.name) and entry.is_file() and not entry.is_symlink():
            entry.unlink(missing_ok=True)
            removed.append(entry)
    return removed


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_path`); returns ``path``.

    Examples
    --------
    >>> import tempfile
    >>> from pathlib import Path
    >>> scratch = tempfile.TemporaryDirectory()
    >>> atomic_write_bytes(Path(scratch.name) / "blob.bin", b"\\x00\\x01").read_bytes()
    b'\\x00\\x01'
    >>> scratch.cleanup()
    """
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return path


def atomic_write_text(path: str | os.PathLike, text: str, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically (see :func:`atomic_path`); returns ``path``.

    Like :meth:`pathlib.Path.write_text` (newlines are translated the same way), but UTF-8 by
    default rather than the locale's encoding.

    Examples
    --------
    >>> import tempfile
    >>> from pathlib import Path
    >>> scratch = tempfile.TemporaryDirectory()
    >>> atomic_write_text(Path(scratch.name) / "note.md", "# 18 µs\\n").read_text(encoding="utf-8")
    '# 18 µs\\n'
    >>> scratch.cleanup()
    """
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding=encoding)
    return path
