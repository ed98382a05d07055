"""The run directory a training writes into: a new training never destroys a run.

* `check_new_run`: a training without ``resume=`` (or resuming another directory's checkpoint)
  into a directory that already holds a run's checkpoints or ``metrics.json`` is refused with
  `RunDirError`, naming ``resume=RUN/checkpoints/last.pt``, a new directory and
  ``overwrite=true``, the only way through (`clear_run` then removes the old run's outputs).
* `RunLock`: ``RUN/.train.lock`` holds the pid and host of the training that writes there; a
  second training in the same directory is refused with `RunLockedError` while that process
  lives. A lock whose process is gone (kill -9, a crash of the host) is stale and taken over.
* `remove_stale_temporaries`: the temporary files an atomic write leaves when the process is
  killed mid-write (``checkpoints/.last.pt.*.tmp``), removed when the next training starts.

Standard library only: ``depthnet/cli.py`` runs `check_new_run` and `lock_holder` before hydra
writes ``RUN/.hydra/``.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import socket
import time
from pathlib import Path
from typing import Any

from depthnet.errors import InputError

log = logging.getLogger(__name__)

LOCK_NAME = ".train.lock"
#: what a training writes into its run directory, removed by ``overwrite=true``
RUN_OUTPUTS = ("checkpoints", "tb", "metrics.json", "metrics.json.corrupt")
#: the temporary names of the atomic writes (depthnet.checkpoint.save_checkpoint, the best.pt
#: carried on resume, append_metrics_json): (folder under RUN, glob)
TEMPORARIES = (("checkpoints", ".*.pt.*.tmp"), (".", ".metrics.json.*.tmp"))  # depthnet.files.atomic_path
#: an unreadable lock younger than this may be one being written right now
_UNREADABLE_GRACE_S = 10.0


class RunDirError(InputError, ValueError):
    """The run directory holds another run: refused before anything is written."""


class RunLockedError(RunDirError):
    """Another training holds the run directory's lock."""


# --------------------------------------------------------------------------- existing runs
def run_outputs(run_dir: str | Path) -> list[str]:
    """The training outputs `run_dir` holds: checkpoint files and ``metrics.json`` (relative names)."""
    run_dir = Path(run_dir)
    found = sorted(f"checkpoints/{p.name}" for p in (run_dir / "checkpoints").glob("*.pt") if p.is_file())
    if (run_dir / "metrics.json").is_file():
        found.append("metrics.json")
    return found


def is_training_run(run_dir: str | Path) -> bool:
    """A directory a training wrote into: its outputs, its lock, or hydra's ``train.log``."""
    run_dir = Path(run_dir)
    return bool(run_outputs(run_dir)) or any((run_dir / n).is_file() for n in (LOCK_NAME, "train.log"))


def resumes_in(run_dir: str | Path, resume: str | Path | None) -> bool:
    """True when ``resume`` is a checkpoint inside `run_dir` (continuing that run)."""
    if not resume:
        return False
    try:
        return Path(resume).resolve().is_relative_to(Path(run_dir).resolve())
    except OSError:
        return False


def check_new_run(run_dir: str | Path, resume: str | Path | None = None, overwrite: bool = False) -> None:
    """Refuse (`RunDirError`) a training into a `run_dir` that holds a run, unless it resumes
    that run's own checkpoint or ``overwrite`` is set."""
    found = run_outputs(run_dir)
    if not found or overwrite or resumes_in(run_dir, resume):
        return
    last = Path(run_dir) / "checkpoints" / "last.pt"
    if resume:
        what = (
            f"resume={resume} is another run's checkpoint: resuming it here would replace this run's "
            f"outputs ({', '.join(found)})"
        )
    else:
        what = f"it holds a training run ({', '.join(found)}) that a new training would overwrite"
    hint = (
        f"continue it with resume={last} (and the same overrides)"
        if last.is_file()
        else "it has no checkpoints/last.pt to resume from"
    )
    raise RunDirError(
        f"run directory {run_dir}: {what}. To {hint}; to start a new run, pass another hydra.run.dir "
        "(or leave it out for a fresh time-stamped one); to replace this run, add overwrite=true"
    )


def clear_run(run_dir: str | Path) -> list[str]:
    """Remove the previous run's outputs (`RUN_OUTPUTS`) from `run_dir`: ``overwrite=true``."""
    removed = []
    for name in RUN_OUTPUTS:
        path = Path(run_dir) / name
        if path.is_dir():
            shutil.rmtree(path)
        elif path.exists():
            path.unlink()
        else:
            continue
        removed.append(name)
    if removed:
        log.warning("overwrite=true: removed the previous run's %s from %s", ", ".join(removed), run_dir)
    return removed


def remove_stale_temporaries(run_dir: str | Path) -> list[Path]:
    """Delete the temporary files interrupted atomic writes left in `run_dir` (call it only
    while holding the run's lock: a live training's temporaries are not stale)."""
    removed = []
    for folder, pattern in TEMPORARIES:
        for path in sorted((Path(run_dir) / folder).glob(pattern)):
            if path.is_file():
                path.unlink()
                removed.append(path)
    if removed:
        names = ", ".join(str(p.relative_to(run_dir)) for p in removed)
        log.info("removed %d temporary file(s) an interrupted write left: %s", len(removed), names)
    return removed


# --------------------------------------------------------------------------- the lock
def _process_start(pid: int) -> str | None:
    """The start time of process `pid` in clock ticks since boot (Linux ``/proc``), or None."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat.rsplit(")", 1)[-1].split()[19]  # field 22, counted after the command name


def _alive(holder: dict[str, Any]) -> bool:
    """Whether the process that wrote `holder` still runs. A lock from another host cannot be
    checked and counts as alive; a pid now used by another process (its start time differs)
    does not."""
    if holder.get("host") != socket.gethostname():
        return True
    pid = int(holder["pid"])
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # a process of another user
        return True
    started = holder.get("process_start")
    return started is None or _process_start(pid) in (None, started)


def _read_lock(path: Path) -> dict[str, Any] | None:
    try:
        holder = json.loads(path.read_text())
        int(holder["pid"])
        return holder
    except (OSError, ValueError, KeyError, TypeError):
        return None


def lock_holder(run_dir: str | Path) -> dict[str, Any] | None:
    """The live holder of `run_dir`'s lock (``pid``, ``host``, ``since``), or None when there is
    no lock or it is stale."""
    path = Path(run_dir) / LOCK_NAME
    if not path.exists():
        return None
    holder = _read_lock(path)
    if holder is None:  # being written right now, or left half-written by a kill
        young = time.time() - path.stat().st_mtime < _UNREADABLE_GRACE_S
        return {"pid": "?", "host": "?", "since": "just now"} if young else None
    return holder if _alive(holder) else None


def locked_message(run_dir: str | Path, holder: dict[str, Any]) -> str:
    return (
        f"run directory {run_dir} is in use by another training (pid {holder['pid']} on {holder['host']}, "
        f"since {holder['since']}): wait for it, stop it, or pass another hydra.run.dir. If no training "
        f"runs there, delete {Path(run_dir) / LOCK_NAME}"
    )


class RunLock:
    """``with RunLock(run_dir):`` holds ``run_dir/.train.lock`` (created atomically); raises
    `RunLockedError` when a live process holds it, takes over a stale one (warned)."""

    def __init__(self, run_dir: str | Path) -> None:
        self.run_dir = Path(run_dir)
        self.path = self.run_dir / LOCK_NAME
        self.held = False

    def acquire(self) -> RunLock:
        self.run_dir.mkdir(parents=True, exist_ok=True)
        me = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "since": time.strftime("%Y-%m-%d %H:%M:%S"),
            "process_start": _process_start(os.getpid()),
        }
        for _ in range(2):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                holder = lock_holder(self.run_dir)
                if holder is not None:
                    raise RunLockedError(locked_message(self.run_dir, holder)) from None
                stale = _read_lock(self.path) or {}
                log.warning(
                    "%s: stale lock of pid %s (no such process), taken over", self.path, stale.get("pid", "?")
                )
                self.path.unlink(missing_ok=True)
                continue
            with os.fdopen(fd, "w") as f:
                json.dump(me, f)
            self.held = True
            return self
        raise RunLockedError(f"could not take {self.path}: another process keeps creating it")

    def release(self) -> None:
        if self.held:
            holder = _read_lock(self.path)
            if holder is not None and int(holder["pid"]) == os.getpid():
                self.path.unlink(missing_ok=True)
            self.held = False

    def __enter__(self) -> RunLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
