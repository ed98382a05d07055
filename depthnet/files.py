"""Output files: paths checked before the work, and the one atomic write (torch-free).

A typo or a read-only folder costs a second, not a run.

`check_output_path` changes nothing on disk: a file that exists is not opened (so not
truncated), missing folders are not created, and writability of the folder is tested with a
temporary file that is removed at once.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path

from depthnet.errors import OutputPathError


def _nearest_existing(path: Path) -> Path:
    folder = path.parent
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    return folder


def check_output_path(path: str | Path, what: str, *, replace: bool = False) -> Path:
    """`path` if it can be written, else OutputPathError naming `what` (the option) and the path.

    ``replace``: the file is written under a temporary name in the same folder and renamed
    into place (the exporter), so the folder itself must be writable even when the file
    exists. Missing parent folders are fine when the nearest existing one is writable (they
    are created when the output is written).
    """
    path = Path(path)
    if str(path) in ("", "."):
        raise OutputPathError(f"{what}: empty path")
    if path.is_dir():
        raise OutputPathError(f"{what} {path}: is a directory, expected a file path")
    folder = _nearest_existing(path)
    if not folder.is_dir():
        raise OutputPathError(f"{what} {path}: {folder} is not a directory")
    if path.exists() and not replace:
        if not os.access(path, os.W_OK):
            raise OutputPathError(f"{what} {path}: the file is not writable (permission denied)")
        return path
    try:
        fd, probe = tempfile.mkstemp(prefix=".depthnet-write-check-", dir=folder)
    except OSError as e:
        raise OutputPathError(f"{what} {path}: cannot create files in {folder} ({e.strerror})") from e
    os.close(fd)
    with contextlib.suppress(OSError):
        os.unlink(probe)
    return path


@contextlib.contextmanager
def atomic_path(path: str | Path, *, suffix: str = ".tmp", fsync: bool = True) -> Iterator[Path]:
    """A temporary file beside ``path`` to write; renamed over ``path`` when the block ends
    without an exception, removed when it raises (Ctrl-C included). A reader of ``path`` sees the
    old file or the new one, never half of one. Missing parent folders are created.

    The temporary is ``.<name>.<random><suffix>`` in the same folder (a rename within one file
    system is atomic); ``suffix`` keeps an extension a writer needs (OpenCV picks the format by it).
    The file gets the permissions of an ordinary new file (umask), not mkstemp's 0600.
    ``fsync``: flush the data to disk before the rename, so a power cut leaves one of the two.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        if fsync:
            with open(tmp, "rb+") as f:
                os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_atomic(path: str | Path, write: Callable[[Path], None], **options) -> Path:
    """``write(tmp)`` into `atomic_path` (``options`` as there); returns ``path``."""
    with atomic_path(path, **options) as tmp:
        write(tmp)
    return Path(path)


def write_text_atomic(path: str | Path, text: str, **options) -> Path:
    """``text`` written to ``path`` by `write_atomic`."""
    return write_atomic(path, lambda tmp: tmp.write_text(text), **options)
