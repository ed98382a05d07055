"""The one validation of the controller and safety settings, for every front end.

The values live in the dataclasses (`depthnet.follow.controller.ControllerConfig`,
`depthnet.follow.safety.SafetyConfig`): their field defaults are the only place a default is
written. ``depthnet simulate`` reads its ``controller.*`` / ``safety.*`` keys (configs/control/
default.yaml lists the keys, each null: "the dataclass's default") and ``depthnet ground-station``
its flags (argparse defaults taken from the same fields); both hand the values they were given to
`control_configs`, which checks types, ranges and finiteness and builds the two dataclasses.

A bad value is a `ControlConfigError` whose message starts with the key as the user wrote it:
``controller.k_p: ...`` from the simulator, ``--k-p: ...`` from the ground station (the ``key``
callback maps a (group, field) pair to that name). Booleans are never numbers here, strings
never numbers (``k_p=abc`` is refused, not parsed), NaN and infinities never in range.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import fields
from typing import Any

from depthnet.follow.checks import (  # noqa: F401 - re-exported: the one validation's names
    ControlConfigError,
    check_controller_values,
    check_safety_values,
    default_key,
)
from depthnet.follow.controller import ControllerConfig
from depthnet.follow.safety import SafetyConfig


def control_configs(
    controller: Mapping[str, Any] | None = None,
    safety: Mapping[str, Any] | None = None,
    *,
    key: Callable[[str, str], str] = default_key,
    preset: str = "default",
):
    """(ControllerConfig, SafetyConfig) from the given values (missing or None: the dataclass's
    default); `ControlConfigError` naming the key (``key(group, field)``) for a bad or unknown one."""
    built = []
    for group, cls, values in (
        ("controller", ControllerConfig, controller),
        ("safety", SafetyConfig, safety),
    ):
        given = {k: v for k, v in dict(values or {}).items() if v is not None}
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(given) - known - ({"preset"} if group == "controller" else set()))
        if unknown:
            raise ControlConfigError(
                f"{key(group, unknown[0])}: unknown {group} setting; known: {', '.join(sorted(known))}"
            )
        if group == "controller":
            preset = given.pop("preset", preset)
            if isinstance(given.get("offset"), list):
                given["offset"] = tuple(given["offset"])
            checked = check_controller_values(given, lambda n: key("controller", n))
            try:
                built.append(cls.preset(preset, **checked))
            except ValueError as e:  # the structural checks (frame, offset, preset)
                field_name = next((n for n in ("offset", "frame", "target") if n in str(e)), "preset")
                raise ControlConfigError(f"{key('controller', field_name)}: {e}") from None
        else:
            built.append(cls(**check_safety_values(given, lambda n: key("safety", n))))
    return tuple(built)
