"""World → body rc mapping, pure: the planner's planar world velocity plus altitude and yaw hold → Tello sticks.

Frames: world Z-up, mocap yaw ψ CCW-positive about +z [rad]. Body: forward = cos ψ·vx + sin ψ·vy,
left = −sin ψ·vx + cos ψ·vy. Sticks follow the SDK: a = +right = −k_v·left, b = +forward = k_v·forward,
c = +up = k_z·(z_ref − z), d = +clockwise = −k_yaw·wrap(ψ_ref − ψ). The planar pair is scaled down together
(keeping its direction) so that neither exceeds rc_max; c and d are clamped on their own.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from planner.errors import InputError

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class RcGains:
    """Gains of the rc mapping (the lab config carries one per drone).

    k_v   : rc units per m/s of planar velocity; 100 / gain_xy for a drone that flies gain_xy m/s at full stick
    k_z   : altitude hold, rc units per metre of height error
    k_yaw : yaw hold, rc units per radian of heading error
    rc_max: stick limit (the SDK's ±100)
    """

    k_v: float = 100.0
    k_z: float = 150.0
    k_yaw: float = 60.0
    rc_max: int = 100

    def __post_init__(self) -> None:
        for name in ("k_v", "k_z", "k_yaw"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise InputError(f"RcGains.{name} must be finite and ≥ 0, got {value!r}")
        if not 1 <= self.rc_max <= 100:
            raise InputError(f"RcGains.rc_max must be within 1..100, got {self.rc_max!r}")

    @classmethod
    def from_calibration(cls, gain_xy: float, **kwargs: Any) -> RcGains:
        """Gains for a drone calibrated to fly gain_xy m/s at full stick (`tello-fleet calibrate`)."""
        if not gain_xy > 0:
            raise InputError(f"calibrated gain_xy must be positive, got {gain_xy!r}")
        return cls(k_v=100.0 / gain_xy, **kwargs)


def rc_command(
    v_xy: Array, z: Array, yaw: Array, z_ref: float | Array, yaw_ref: float | Array, gains: RcGains
) -> npt.NDArray[np.int64]:
    """Sticks (M, 4) int a b c d for M drones.

    v_xy (M, 2) planar velocity command [m/s, world]; z (M,) height [m]; yaw (M,) mocap ψ [rad, CCW+];
    z_ref and yaw_ref scalars or (M,) — the held altitude [m] and heading [rad].
    """
    v_xy = np.asarray(v_xy, dtype=float)
    m = v_xy.shape[0] if v_xy.ndim == 2 else -1
    if v_xy.shape != (m, 2):
        raise InputError(f"rc_command: v_xy must have shape (M, 2), got {v_xy.shape}")
    z, yaw = np.asarray(z, float), np.asarray(yaw, float)
    if z.shape != (m,) or yaw.shape != (m,):
        raise InputError(f"rc_command: z and yaw must have shape ({m},), got {z.shape} and {yaw.shape}")
    z_ref, yaw_ref = np.asarray(z_ref, float), np.asarray(yaw_ref, float)
    c, s = np.cos(yaw), np.sin(yaw)
    out = np.empty((m, 4))
    out[:, 0] = -gains.k_v * (c * v_xy[:, 1] - s * v_xy[:, 0])  # a = −k_v·left
    out[:, 1] = gains.k_v * (c * v_xy[:, 0] + s * v_xy[:, 1])  # b = k_v·forward
    ab = out[:, :2]
    peak = np.abs(ab).max(axis=1, keepdims=True)
    ab *= np.minimum(1.0, gains.rc_max / np.maximum(peak, 1e-12))
    yaw_err = (yaw_ref - yaw + np.pi) % (2 * np.pi) - np.pi
    out[:, 2] = gains.k_z * (z_ref - z)
    out[:, 3] = -gains.k_yaw * yaw_err
    if not np.isfinite(out).all():  # any non-finite input makes a stick NaN or ±inf before the clamp below
        bad = [
            name
            for name, arr in (("v_xy", v_xy), ("z", z), ("yaw", yaw), ("z_ref", z_ref), ("yaw_ref", yaw_ref))
            if not np.isfinite(arr).all()
        ]
        raise InputError(f"rc_command: {' and '.join(bad)} {'is' if len(bad) == 1 else 'are'} not finite")
    cd = out[:, 2:]
    np.minimum(np.maximum(cd, -gains.rc_max, out=cd), gains.rc_max, out=cd)
    return np.rint(out, out=out).astype(np.int64)
