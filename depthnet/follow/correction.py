"""The linear correction on the deployment side: read-out distances, never the depth map (torch-free).

The network's paper corrects the distance read out for a detection, D_c = c_o + c_s * D
[Part 2 §2.3, eq. 3]. Applied to the whole map before the read-out, a correction with
c_s < 0 (the paper's own c_o = 1.29, c_s = -0.89) would turn every pixel deeper than
-c_o / c_s = 1.45 m into an invalid (<= 0) one and change what min / median / the 17-point
mean pick; applied to the read-out it is eq. 3 exactly, for every read-out method. A
corrected distance <= 0 is no distance: it is reported as null with a note, never negative.
"""

from __future__ import annotations

import math
from typing import Any

NOTE_OUTSIDE = "box empty or outside the frame"
NOTE_NO_DEPTH = "no valid depth in the box"
NOTE_NOT_POSITIVE = "corrected distance <= 0"


def corrected_distance(raw: float | None, correction) -> tuple[float | None, str | None]:
    """(D_c = c_o + c_s * raw, None), or (None, why) when D_c is not a positive finite distance."""
    if raw is None or correction is None:
        return raw, None
    d = float(correction.c_o) + float(correction.c_s) * raw
    if math.isfinite(d) and d > 0:
        return d, None
    return None, f"{NOTE_NOT_POSITIVE}: c_o + c_s * D = {d:.4g} m for D = {raw:.4g} m"


def resolve_correction(model, correction, source: str | None = None) -> tuple[Any, str]:
    """The one correction of the read-out distances: the model's (metadata) or `correction`.

    Returns ``(correction or None, description)``. The model's metadata carries the
    coefficients given at export (``calibration=...``); the model itself outputs the raw
    depth (`OnnxDepthModel.predict` undoes an in-graph correction, ``correction_embedded``). A
    --calibration equal to the model's is the same correction, applied once; a different one
    is refused (ValueError): one of the two is stale.
    """
    stored = model.meta.correction
    if stored is not None:
        desc = (
            f"from the model's metadata (c_o={stored.c_o:g}, c_s={stored.c_s:g}), on the read-out distances"
        )
        if correction is not None:
            same = math.isclose(correction.c_o, stored.c_o, abs_tol=1e-9) and math.isclose(
                correction.c_s, stored.c_s, abs_tol=1e-9
            )
            if not same:
                raise ValueError(
                    f"{model.path} carries the correction c_o={stored.c_o:g}, c_s={stored.c_s:g}; "
                    f"--calibration{' ' + source if source else ''} gives c_o={correction.c_o:g}, c_s={correction.c_s:g}. "
                    "Applying both would correct twice: drop --calibration or export the model without calibration=..."
                )
            desc += "; --calibration is the same and is not applied again"
        return stored, desc
    if correction is not None:
        where = f" from {source}" if source else ""
        return correction, f"c_o={correction.c_o:g}, c_s={correction.c_s:g}{where}, on the read-out distances"
    return None, "none"


def inverted_correction_warning(correction, source: str) -> str | None:
    """The warning for a correction with c_s <= 0 (None otherwise), naming `source`."""
    if correction is None or correction.c_s > 0:
        return None
    c_o, c_s = float(correction.c_o), float(correction.c_s)
    if c_s == 0:
        effect = f"every distance is the constant c_o = {c_o:g} m"
    elif c_o > 0:
        effect = (
            f"a farther raw read-out D gives a nearer distance, and every D >= -c_o / c_s = {-c_o / c_s:.3g} m "
            "gives D_c <= 0, reported as a null distance"
        )
    else:
        effect = "every distance D_c = c_o + c_s * D is <= 0, reported as null"
    return (
        f"WARNING: {source}: the correction c_o={c_o:g}, c_s={c_s:g} has c_s <= 0: {effect}. Coefficients like "
        "the network's paper's (1.29, -0.89) fit its own raw output; fit your own (depthnet calibrate fit)"
    )
