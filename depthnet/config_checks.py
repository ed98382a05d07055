"""Start-of-run checks of config values: a value that can only produce nothing, or a wrong result,
fails before any file is read or any network is built, with a `ConfigError` naming the key.

The helpers take the value and its full key (``"data.augment.hflip"``) and return the value
converted (``float`` / ``int``), so a caller checks and reads in one step. Booleans are never
numbers here (``hflip: true`` is refused, not read as 1.0), NaN is never in a range.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

from depthnet.errors import InputError


class ConfigError(InputError, ValueError):
    """An invalid config value; the message names the key and the value."""


def _fmt(value: Any) -> str:
    return repr(value) if isinstance(value, str) else str(value)


def number(
    value: Any,
    key: str,
    lo: float | None = None,
    hi: float | None = None,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
    allow_none: bool = False,
) -> float | None:
    """`value` as a finite float within [lo, hi] (``lo_open`` / ``hi_open``: the bound excluded)."""
    if value is None and allow_none:
        return None
    bad = isinstance(value, bool) or not isinstance(value, (int, float))
    if not bad:
        value = float(value)
        bad = not math.isfinite(value)
    if not bad and lo is not None:
        bad = value <= lo if lo_open else value < lo
    if not bad and hi is not None:
        bad = value >= hi if hi_open else value > hi
    if bad:
        bounds = [
            f"{'>' if lo_open else '>='} {lo:g}" if lo is not None else "",
            f"{'<' if hi_open else '<='} {hi:g}" if hi is not None else "",
        ]
        what = " and ".join(b for b in bounds if b)
        raise ConfigError(
            f"{key} must be a finite number{' ' + what if what else ''}{' or null' if allow_none else ''}, "
            f"got {_fmt(value)}"
        )
    return value


def probability(value: Any, key: str, allow_none: bool = False) -> float | None:
    """A probability: a number in [0, 1]."""
    if value is None and allow_none:
        return None
    try:
        return number(value, key, 0.0, 1.0)
    except ConfigError:
        raise ConfigError(f"{key} is a probability: it must be in [0, 1], got {_fmt(value)}") from None


def integer(value: Any, key: str, minimum: int | None = None, allow_none: bool = False) -> int | None:
    """An integer (not a bool, not 2.5) >= `minimum`."""
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or (minimum is not None and value < minimum):
        at_least = f" >= {minimum}" if minimum is not None else ""
        raise ConfigError(
            f"{key} must be an integer{at_least}{' or null' if allow_none else ''}, got {_fmt(value)}"
        )
    return int(value)


def depth_range(lo: Any, hi: Any, prefix: str) -> tuple[float, float]:
    """``prefix.min_depth`` > 0 and ``prefix.max_depth`` finite and above it (metres).

    A minimum of 0 would let the prediction be clipped to 0 and every log metric become
    infinite; a minimum at or above the maximum leaves no valid pixel."""
    lo = number(lo, f"{prefix}.min_depth", 0.0, lo_open=True)
    hi = number(hi, f"{prefix}.max_depth", 0.0, lo_open=True)
    if not lo < hi:
        raise ConfigError(
            f"{prefix}.min_depth={lo:g} must be below {prefix}.max_depth={hi:g}: "
            "no depth can be valid in that range"
        )
    return lo, hi


def choice(value: Any, key: str, options) -> Any:
    if value not in options:
        raise ConfigError(f"{key} must be one of {', '.join(map(str, options))}, got {_fmt(value)}")
    return value


def output_path(path: Any, key: str, directory: bool = False) -> Path:
    """`path` as an output a command can write (a file, or with `directory` a folder), checked
    before any work: an existing one of the other kind, an ancestor that is a file, or a folder
    without write permission is a `ConfigError` naming `key` and the path. Creates nothing."""
    path = Path(os.path.expanduser(str(path)))
    kind = "folder" if directory else "file"
    if path.exists() and path.is_dir() != directory:
        raise ConfigError(f"{key}: {path} exists and is not a {kind}")
    if path.exists() and not os.access(path, os.W_OK):
        raise ConfigError(f"{key}: {path} is not writable")
    parent = path.parent if not path.exists() else None
    while parent is not None and not parent.exists():
        parent = parent.parent
    if parent is not None:
        if not parent.is_dir():
            raise ConfigError(f"{key}: cannot write {path}: {parent} is a file, not a folder")
        if not os.access(parent, os.W_OK | os.X_OK):
            raise ConfigError(f"{key}: cannot write {path}: no write permission in {parent}")
    return path


__all__ = ["ConfigError", "choice", "depth_range", "integer", "number", "output_path", "probability"]
