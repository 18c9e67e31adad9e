"""What a Tello's answer to its sticks may be: per channel a gain, a time constant τ and a dead time, under the
names `tello-fleet calibrate` writes (gain_xy, tau_xy, delay_xy, gain_z, …), and the range each must lie in.

A Tello reports no motion for ≈ 0.3 s after a command (DJITelloPy#96), and its velocity then follows with a lag of
some tenths of a second. A τ beyond TAU_MAX_S or a dead time beyond DELAY_MAX_S is no airframe this fleet can fly:
it is a mistake (a unit, a digit), refused wherever it is read — the lab config, the simulator's parameters, the
calibration fit — by `problem`, which names what is wrong.
"""

from __future__ import annotations

import math

AXES = ("xy", "z", "yaw")
KEYS = tuple(f"{kind}_{axis}" for axis in AXES for kind in ("gain", "tau", "delay"))
TAU_MAX_S = 3.0  # [s]
DELAY_MAX_S = 1.0  # [s]


def problem(key: str, value: object) -> str | None:
    """Why `value` cannot be `key` (one of KEYS), or None when it can: gains > 0, 0 < τ ≤ TAU_MAX_S,
    0 ≤ dead time ≤ DELAY_MAX_S, all finite numbers."""
    if key not in KEYS:
        return f"is not a response key (known: {', '.join(KEYS)})"
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        return f"must be a finite number, got {value!r}"
    kind = key.split("_", 1)[0]
    if kind == "gain" and not value > 0:
        return f"must be positive, got {value!r}"
    if kind == "tau" and not 0 < value <= TAU_MAX_S:
        return f"must be within (0, {TAU_MAX_S:g}] s, got {value!r}"
    if kind == "delay" and not 0 <= value <= DELAY_MAX_S:
        return f"must be within [0, {DELAY_MAX_S:g}] s, got {value!r}"
    return None
