"""World → body rc mapping, pure: the planner's planar world velocity plus altitude and yaw hold → Tello sticks.

Frames: world Z-up, mocap yaw ψ CCW-positive about +z [rad]. Body: forward = cos ψ·vx + sin ψ·vy,
left = −sin ψ·vx + cos ψ·vy. Sticks follow the SDK: a = +right = −k_v·left, b = +forward = k_v·forward,
c = +up = k_z·(z_ref − z), d = +clockwise = −k_yaw·wrap(ψ_ref − ψ). The planar pair is scaled down together
(keeping its direction) so that neither exceeds rc_max; c and d are clamped on their own.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NoReturn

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
    if z_ref.shape not in ((), (m,)) or yaw_ref.shape not in ((), (m,)):
        raise InputError(
            f"rc_command: z_ref and yaw_ref must be scalars or ({m},), got {z_ref.shape} and {yaw_ref.shape}"
        )
    columns = (np.broadcast_to(a, (m,)).tolist() for a in (v_xy[:, 0], v_xy[:, 1], z, yaw, z_ref, yaw_ref))
    sticks = [
        rc_sticks(vx, vy, h, psi, h_ref, psi_ref, gains)
        for vx, vy, h, psi, h_ref, psi_ref in zip(*columns, strict=True)
    ]
    return np.array(sticks, dtype=np.int64).reshape(m, 4)


def rc_sticks(
    vx: float, vy: float, z: float, yaw: float, z_ref: float, yaw_ref: float, gains: RcGains
) -> tuple[int, int, int, int]:
    """One drone's sticks a b c d (module docstring; rc_command's row), in Python floats: a planner sends one a
    tick, and numpy's calls on (1, 4) arrays cost more than the arithmetic. InputError naming a non-finite input."""
    if not all(map(math.isfinite, (vx, vy, z, yaw, z_ref, yaw_ref))):
        _not_finite(("v_xy", vx, vy), ("z", z), ("yaw", yaw), ("z_ref", z_ref), ("yaw_ref", yaw_ref))
    c, s = math.cos(yaw), math.sin(yaw)
    a = -gains.k_v * (c * vy - s * vx)  # a = −k_v·left
    b = gains.k_v * (c * vx + s * vy)  # b = k_v·forward
    scale = min(1.0, gains.rc_max / max(abs(a), abs(b), 1e-12))
    yaw_err = (yaw_ref - yaw + math.pi) % (2 * math.pi) - math.pi
    up, turn = gains.k_z * (z_ref - z), -gains.k_yaw * yaw_err
    if not all(map(math.isfinite, (a, b, up, turn))):
        _not_finite(("sticks (inputs too large)", math.inf))
    lim = gains.rc_max
    return round(a * scale), round(b * scale), round(min(max(up, -lim), lim)), round(min(max(turn, -lim), lim))


def _not_finite(*named: tuple[Any, ...]) -> NoReturn:
    bad = [name for name, *values in named if not all(map(math.isfinite, values))]
    raise InputError(f"rc_command: {' and '.join(bad)} {'is' if len(bad) == 1 else 'are'} not finite")


def parse_gains(items: list[str]) -> RcGains:
    """['k_v=50', 'k_z=150', …] (or comma-joined) → RcGains; InputError naming an unknown or bad gain."""
    known = {"k_v": float, "k_z": float, "k_yaw": float, "rc_max": int}
    values: dict[str, float | int] = {}
    for item in (part for text in items for part in text.split(",") if part.strip()):
        name, sep, raw = item.partition("=")
        name = name.strip()
        if not sep or name not in known:
            raise InputError(f"rc gain {item!r} must be NAME=VALUE with NAME one of {', '.join(known)}")
        try:
            values[name] = known[name](raw)
        except ValueError:
            raise InputError(f"rc gain {name!r}: cannot read {raw!r} as a number") from None
    return RcGains(**values)  # type: ignore[arg-type]
