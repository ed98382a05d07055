"""The checks of controller and safety values: numbers, integers, choices, and the two groups'
field checks. A leaf: the dataclasses (`depthnet.follow.controller.ControllerConfig`,
`depthnet.follow.safety.SafetyConfig`) call it in their ``__post_init__``, and
`depthnet.follow.config.control_configs` builds them from a front end's values.

A bad value is a `ControlConfigError` whose message starts with the key as the user wrote it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any


class ControlConfigError(ValueError):
    """An invalid controller or safety setting; the message starts with the key that holds it."""


def default_key(group: str, name: str) -> str:
    """The config key of a field: ``controller.k_p``, ``safety.max_speed``."""
    return f"{group}.{name}"


def _fmt(value: Any) -> str:
    return repr(value) if isinstance(value, str) else str(value)


def number(value: Any, key: str, *, positive: bool = True, minimum: float | None = None) -> float:
    """``value`` as a finite float; > 0 (``positive``) or >= ``minimum``."""
    ok = not isinstance(value, bool) and isinstance(value, (int, float)) and math.isfinite(float(value))
    if not ok:
        raise ControlConfigError(f"{key}: expected a finite number, got {_fmt(value)}")
    value = float(value)
    if positive and not value > 0:
        raise ControlConfigError(f"{key}: must be > 0, got {_fmt(value)}")
    if minimum is not None and value < minimum:
        raise ControlConfigError(f"{key}: must be >= {minimum:g}, got {_fmt(value)}")
    return value


def integer(value: Any, key: str, minimum: int = 1) -> int:
    """``value`` as an int >= ``minimum`` (not a bool, not 2.5, not a string)."""
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ControlConfigError(f"{key}: expected an integer >= {minimum}, got {_fmt(value)}")
    return int(value)


def choice(value: Any, key: str, options: tuple[str, ...]) -> str:
    if value not in options:
        raise ControlConfigError(f"{key}: must be one of {', '.join(options)}, got {_fmt(value)}")
    return value


#: ControllerConfig fields checked as numbers: name -> (positive, minimum)
CONTROLLER_NUMBERS: dict[str, tuple[bool, float | None]] = {
    "k_psi": (True, None),
    "k_p": (True, None),
    "d_desired": (True, None),
    "search_yaw_deg": (True, None),
    "search_wait_s": (False, 0.0),
    "iou_keep": (False, 0.0),
}
CONTROLLER_INTEGERS = ("detect_threshold", "lost_threshold")


def check_controller_values(values: Mapping[str, Any], key: Callable[[str], str]) -> dict[str, Any]:
    """The numeric ControllerConfig fields of ``values`` checked and converted (others unchanged)."""
    out = dict(values)
    for name, (positive, minimum) in CONTROLLER_NUMBERS.items():
        if name in out:
            out[name] = number(out[name], key(name), positive=positive, minimum=minimum)
    if "iou_keep" in out and out["iou_keep"] > 1.0:
        raise ControlConfigError(f"{key('iou_keep')}: must be <= 1, got {out['iou_keep']:g}")
    for name in CONTROLLER_INTEGERS:
        if name in out:
            out[name] = integer(out[name], key(name))
    return out


def check_safety_values(values: Mapping[str, Any], key: Callable[[str], str]) -> dict[str, Any]:
    """Every SafetyConfig field of ``values``: a finite number > 0 (a limit of 0 or below means
    nothing, NaN never), and ``link_land_s`` >= ``frame_timeout_s`` (the hold comes first)."""
    out = {name: number(v, key(name)) for name, v in values.items()}
    if "link_land_s" in out and "frame_timeout_s" in out and out["link_land_s"] < out["frame_timeout_s"]:
        raise ControlConfigError(
            f"{key('link_land_s')}: must be >= {key('frame_timeout_s')} ({out['frame_timeout_s']:g}), "
            f"got {out['link_land_s']:g}"
        )
    return out
