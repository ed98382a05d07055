"""Output paths checked before the work: a typo or a read-only folder costs a second, not a run (torch-free).

`check_output_path` changes nothing on disk: a file that exists is not opened (so not
truncated), missing folders are not created, and writability of the folder is tested with a
temporary file that is removed at once.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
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
