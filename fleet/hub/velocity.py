"""Velocity from mocap poses: a constant-velocity Kalman filter, vectorised over N drones (3 axes each).

Model per axis (white-noise acceleration, Bar-Shalom §6.2): state [p, v], p' = p + v·dt, v' = v + w,
Q = q·[[dt³/3, dt²/2], [dt²/2, dt]], measurement z = p + e, e ~ N(0, σ²). The step uses the actual dt between
a drone's frame timestamps, so dropped frames just lengthen one predict. Untracked drones are held (no update);
a drone unseen for longer than `reset_after_s` is re-initialised on reacquire (p = z, v = 0, wide velocity
prior), as is one whose measurement jumps more than `gate_m` from its prediction (a mocap swap or flip) or
whose timestamp goes backwards (Motive restarted).

Tuning, for 120 Hz OptiTrack (σ ≈ 0.5 mm) and Tello manoeuvres (|a| ≲ 2 m/s²). With dt = 1/120 s the
tracking index λ = √(q·dt³)/σ sets the trade-off: q = 0.05 m²/s³ (λ ≈ 0.35) lags a manoeuvre by about 17 ms
and leaves about 2.7 cm/s of velocity noise; on a 1 m/s, 1 m/s² circle with σ = 0.5 mm the RMS error is about
0.03 m/s (tests/fleet/test_state_velocity.py), against 0.15 m/s for a finite difference. Raise q for less lag
(q = 2: 5 ms, 0.10 m/s RMS), lower it for less noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from numba import njit

from planner.errors import InputError

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class VelocityFilterParams:
    """Tuning of the constant-velocity Kalman filter (see the module docstring)."""

    sigma_pos_m: float = 0.0005  # mocap position noise σ [m]
    accel_psd: float = 0.05  # q, white acceleration spectral density [m²/s³]
    sigma_v0: float = 2.0  # velocity prior σ on (re)initialisation [m/s]
    reset_after_s: float = 0.25  # re-initialise a drone unseen for longer than this [s]
    gate_m: float = 0.3  # re-initialise when the innovation exceeds this [m]

    def __post_init__(self) -> None:
        for name in ("sigma_pos_m", "accel_psd", "sigma_v0", "reset_after_s", "gate_m"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0):
                raise InputError(f"VelocityFilterParams.{name} must be positive and finite, got {value!r}")


@dataclass(frozen=True)
class CVState:
    """Filter state of N drones.

    t_last   : (N,) timestamp of the last update [s, mocap clock]; NaN until the first measurement
    position : (N, 3) filtered position [m, world]
    velocity : (N, 3) velocity estimate [m/s, world]
    cov      : (N, 2, 2) [p, v] covariance, shared by the 3 axes (same dt and noise) [m², m²/s, m²/s²]
    """

    t_last: Array
    position: Array
    velocity: Array
    cov: Array

    @classmethod
    def empty(cls, n: int) -> CVState:
        """N drones, none measured yet."""
        return cls(np.full(n, np.nan), np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 2, 2)))

    @property
    def initialised(self) -> npt.NDArray[np.bool_]:
        """(N,) the drone has had at least one measurement."""
        return ~np.isnan(self.t_last)


def cv_step(state: CVState, t: float, z: Array, valid: npt.NDArray[np.bool_], params: VelocityFilterParams) -> CVState:
    """One mocap frame: predict each measured drone to `t` and fuse its position; hold the others.

    t     : frame timestamp [s, mocap clock], shared by all drones of the frame
    z     : (N, 3) measured positions [m, world]; rows where `valid` is False are ignored
    valid : (N,) bool, the body was tracked in this frame (non-finite rows are treated as untracked)

    Compiled (numba, a loop over the drones: it runs on every mocap frame, on the frame → rc path);
    cv_step_reference is the same filter in numpy.
    """
    z, valid = _checked(state, z, valid)
    out = CVState(state.t_last.copy(), state.position.copy(), state.velocity.copy(), state.cov.copy())
    _cv_kernel(
        float(t),
        z,
        valid,
        out.t_last,
        out.position,
        out.velocity,
        out.cov,
        float(params.accel_psd),
        float(params.sigma_pos_m) ** 2,
        float(params.reset_after_s),
        float(params.gate_m) ** 2,
        float(params.sigma_v0) ** 2,
    )
    return out


def _checked(state: CVState, z: Array, valid: npt.NDArray[np.bool_]) -> tuple[Array, npt.NDArray[np.bool_]]:
    n = state.t_last.shape[0]
    z = np.ascontiguousarray(z, dtype=np.float64)
    if z.shape != (n, 3) or np.shape(valid) != (n,):
        raise InputError(f"cv_step: z must be ({n}, 3) and valid ({n},), got {z.shape} and {np.shape(valid)}")
    return z, np.ascontiguousarray(valid, dtype=bool)


@njit(cache=True, nogil=True)
def _cv_kernel(
    t: float,
    z: Array,
    valid: npt.NDArray[np.bool_],
    t_last: Array,
    pos: Array,
    vel: Array,
    cov: Array,
    q: float,
    r: float,
    reset_after_s: float,
    gate2: float,
    v0_var: float,
) -> None:  # pragma: no cover - compiled; tests/fleet/test_state_velocity.py checks it against the reference
    """cv_step on its arrays, in place: drone by drone, the reference's arithmetic in the same order."""
    for i in range(z.shape[0]):
        if not (valid[i] and np.isfinite(z[i, 0]) and np.isfinite(z[i, 1]) and np.isfinite(z[i, 2])):
            continue  # held
        dt = t - t_last[i]
        fresh = not (dt >= 0 and dt <= reset_after_s)  # never seen (NaN), unseen too long, clock restarted
        if not fresh and dt > 0:
            h = dt
            c00 = cov[i, 0, 0] + 2 * h * cov[i, 0, 1] + h * h * cov[i, 1, 1] + q * h**3 / 3
            c01 = cov[i, 0, 1] + h * cov[i, 1, 1] + q * h * h / 2
            c11 = cov[i, 1, 1] + q * h
            gain = 1.0 / (c00 + r)
            k0, k1 = c00 * gain, c01 * gain
            jump = 0.0
            for a in range(3):
                p_pred = pos[i, a] + vel[i, a] * h
                innov = z[i, a] - p_pred
                jump += innov * innov
                pos[i, a] = p_pred + k0 * innov
                vel[i, a] = vel[i, a] + k1 * innov
            cov[i, 0, 0] = (1 - k0) * c00
            cov[i, 0, 1] = cov[i, 1, 0] = (1 - k0) * c01
            cov[i, 1, 1] = c11 - k1 * c01
            t_last[i] = t
            fresh = jump > gate2  # a jump: re-initialise
        if fresh:
            for a in range(3):
                pos[i, a], vel[i, a] = z[i, a], 0.0
            cov[i, 0, 0], cov[i, 0, 1], cov[i, 1, 0], cov[i, 1, 1] = r, 0.0, 0.0, v0_var
            t_last[i] = t


def cv_step_reference(
    state: CVState, t: float, z: Array, valid: npt.NDArray[np.bool_], params: VelocityFilterParams
) -> CVState:
    """cv_step in numpy, vectorised over the drones: the compiled filter's oracle."""
    z, valid = _checked(state, z, valid)
    valid = valid & np.isfinite(z).all(axis=1)
    dt = t - state.t_last  # NaN where uninitialised (comparisons with NaN are False, without a warning)
    fresh = valid & ~((dt >= 0) & (dt <= params.reset_after_s))  # never seen, unseen too long, clock restarted
    track = valid & (dt > 0) & ~fresh  # dt = 0 (a repeated frame) is no update

    # Predict, then fuse, the tracked drones: with h = 0 and zero gains the same update holds the others as they
    # are, so it runs over all N at once (no gathers: it runs on every mocap frame); the 2x2 covariance stays symmetric.
    h, q, r = np.where(track, dt, 0.0), params.accel_psd, params.sigma_pos_m**2
    c00, c01, c11 = state.cov[:, 0, 0], state.cov[:, 0, 1], state.cov[:, 1, 1]
    c00 = c00 + 2 * h * c01 + h * h * c11 + q * h**3 / 3
    c01 = c01 + h * c11 + q * h * h / 2
    c11 = c11 + q * h
    gain = track / (c00 + r)
    k0, k1 = c00 * gain, c01 * gain
    p_pred = state.position + state.velocity * h[:, None]
    innov = np.where(track[:, None], z - p_pred, 0.0)
    pos = p_pred + k0[:, None] * innov
    vel = state.velocity + k1[:, None] * innov
    cov = np.empty_like(state.cov)
    cov[:, 0, 0] = (1 - k0) * c00
    cov[:, 0, 1] = cov[:, 1, 0] = (1 - k0) * c01
    cov[:, 1, 1] = c11 - k1 * c01
    fresh |= np.add.reduce(innov * innov, axis=1) > params.gate_m**2  # a jump: re-initialise

    # (Re)initialise.
    t_last = np.where(track | fresh, t, state.t_last)
    if fresh.any():
        pos[fresh], vel[fresh] = z[fresh], 0.0
        cov[fresh] = np.diag([r, params.sigma_v0**2])
    return CVState(t_last, pos, vel, cov)
