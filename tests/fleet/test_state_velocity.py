"""The constant-velocity Kalman filter on known trajectories with the mocap noise model (σ = 0.5 mm, 120 Hz)."""

from __future__ import annotations

import numpy as np
import pytest

from fleet.hub.velocity import CVState, VelocityFilterParams, cv_step, cv_step_reference
from planner.errors import InputError

HZ, N, R, W = 120.0, 10, 1.0, 1.0  # 10 drones on a 1 m circle at 1 rad/s: |v| = 1 m/s, |a| = 1 m/s²


def circle(t: float) -> tuple[np.ndarray, np.ndarray]:
    ang = W * t + np.linspace(0, 2 * np.pi, N, endpoint=False)
    p = np.stack([R * np.cos(ang), R * np.sin(ang), 1.0 + 0.2 * np.sin(ang)], -1)
    v = np.stack([-R * W * np.sin(ang), R * W * np.cos(ang), 0.2 * W * np.cos(ang)], -1)
    return p, v


def run(sigma: float, drop: float = 0.0, seconds: float = 8.0, seed: int = 0):
    """Filter the circle; return (estimates, truth, finite differences), each (T, N, 3), from t = 1 s on."""
    rng = np.random.default_rng(seed)
    st, params = CVState.empty(N), VelocityFilterParams()
    est, true, fd = [], [], []
    last = None
    for k in range(int(seconds * HZ)):
        t = k / HZ
        p, v = circle(t)
        z = p + rng.normal(0.0, sigma, p.shape)
        st = cv_step(st, t, z, rng.random(N) >= drop, params)
        if t >= 1.0:
            est.append(st.velocity.copy()), true.append(v), fd.append((z - last) * HZ)
        last = z
    return np.array(est), np.array(true), np.array(fd)


def rms(err: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(err**2, axis=-1))))


def test_rms_error_on_circle_with_noise():
    est, true, fd = run(sigma=0.0005)
    err, err_fd = rms(est - true), rms(fd - true)
    assert err < 0.04  # measured 0.032 m/s
    assert err_fd / err > 3.5  # a finite difference: 0.15 m/s


def test_lag_on_noise_free_circle():
    est, true, _ = run(sigma=0.0)
    heading = np.angle(np.exp(1j * (np.arctan2(true[..., 1], true[..., 0]) - np.arctan2(est[..., 1], est[..., 0]))))
    lag = float(np.mean(heading)) / W
    assert 0.010 < lag < 0.025  # measured 17 ms
    assert np.allclose(np.linalg.norm(est[..., :2], axis=-1), R * W, atol=0.01)


def test_dropped_frames_use_actual_dt():
    est, true, _ = run(sigma=0.0005, drop=0.3)  # 30 % of samples missing per drone, at random
    assert rms(est - true) < 0.045  # measured 0.034 m/s


def test_short_loss_holds_then_resumes_without_reset():
    params = VelocityFilterParams()
    st = CVState.empty(1)
    v = np.array([0.5, -0.3, 0.1])
    for k in range(240):
        st = cv_step(st, k / HZ, (v * k / HZ)[None], np.array([True]), params)
    held_v, held_p = st.velocity.copy(), st.position.copy()
    for k in range(240, 252):  # 0.1 s untracked (NaN rows too)
        st = cv_step(st, k / HZ, np.full((1, 3), np.nan), np.array([k % 2 == 0]), params)
    np.testing.assert_array_equal(st.velocity, held_v)
    np.testing.assert_array_equal(st.position, held_p)
    st = cv_step(st, 252 / HZ, (v * 252 / HZ)[None], np.array([True]), params)
    np.testing.assert_allclose(st.velocity[0], v, atol=0.005)
    assert st.t_last[0] == 252 / HZ


def test_long_loss_resets_on_reacquire_and_reconverges():
    params = VelocityFilterParams()
    st = CVState.empty(1)
    v = np.array([1.0, 0.0, 0.0])
    for k in range(120):
        st = cv_step(st, k / HZ, (v * k / HZ)[None], np.array([True]), params)
    k0 = 120 + 60  # 0.5 s gap > reset_after_s = 0.25 s; the drone now flies the other way
    st = cv_step(st, k0 / HZ, np.array([[2.0, 0.0, 0.0]]), np.array([True]), params)
    np.testing.assert_array_equal(st.velocity[0], 0.0)
    np.testing.assert_array_equal(st.position[0], [2.0, 0.0, 0.0])
    for k in range(1, 31):  # 0.25 s at -1 m/s
        st = cv_step(st, (k0 + k) / HZ, np.array([[2.0 - k / HZ, 0.0, 0.0]]), np.array([True]), params)
    np.testing.assert_allclose(st.velocity[0], [-1.0, 0.0, 0.0], atol=0.05)


def test_jump_or_clock_restart_resets_and_repeated_frame_is_no_update():
    params = VelocityFilterParams()
    st = CVState.empty(2)
    for k in range(60):
        st = cv_step(st, k / HZ, np.array([[k / HZ, 0, 0], [0, 0, 1.0]]), np.array([True, True]), params)
    same = cv_step(st, 59 / HZ, np.array([[5.0, 5, 5], [5, 5, 5]]), np.array([True, True]), params)
    np.testing.assert_array_equal(same.position, st.position)
    np.testing.assert_array_equal(same.velocity, st.velocity)
    st = cv_step(st, 60 / HZ, np.array([[60 / HZ + 1.0, 0, 0], [0, 0, 1.0]]), np.array([True, True]), params)
    np.testing.assert_array_equal(st.velocity[0], 0.0)  # 1 m jump: re-initialised
    assert st.position[0, 0] == pytest.approx(60 / HZ + 1.0)
    assert np.linalg.norm(st.velocity[1]) < 1e-9  # the other drone kept filtering
    back = cv_step(st, 0.0, np.array([[0.0, 0, 0], [0, 0, 1.0]]), np.array([True, False]), params)
    assert back.t_last.tolist() == [0.0, 60 / HZ]  # the mocap clock restarted: re-initialised, not frozen


def test_bad_input_is_named():
    with pytest.raises(InputError, match=r"z must be \(2, 3\)"):
        cv_step(CVState.empty(2), 0.0, np.zeros((3, 3)), np.ones(2, bool), VelocityFilterParams())
    with pytest.raises(InputError, match="accel_psd"):
        VelocityFilterParams(accel_psd=-1.0)


def test_the_compiled_filter_is_the_numpy_reference():
    """cv_step (numba) against cv_step_reference over 4000 frames with dropped and repeated frames, pauses past
    reset_after_s, a clock going back, jumps past the gate and NaN rows: equal to rounding, the same NaNs."""
    rng, params = np.random.default_rng(3), VelocityFilterParams()
    fast, ref, t = CVState.empty(N), CVState.empty(N), 0.0
    kinds = {"jump": 0, "pause": 0, "back": 0, "repeat": 0}
    for k in range(4000):
        u = rng.random()
        if u < 0.01:
            t, kinds["pause"] = t + 0.5, kinds["pause"] + 1
        elif u < 0.015:
            t, kinds["back"] = t - 0.1, kinds["back"] + 1
        elif u < 0.03:
            kinds["repeat"] += 1  # the same timestamp again: no update
        else:
            t += 1 / HZ
        z = circle(k / HZ)[0] + rng.normal(0.0, 5e-4, (N, 3))
        if rng.random() < 0.02:
            z[rng.integers(N)] += 0.5
            kinds["jump"] += 1
        if rng.random() < 0.02:
            z[rng.integers(N)] = np.nan
        valid = rng.random(N) > 0.05
        fast, ref = cv_step(fast, t, z, valid, params), cv_step_reference(ref, t, z, valid, params)
        for name in ("t_last", "position", "velocity", "cov"):
            a, b = getattr(fast, name), getattr(ref, name)
            assert np.array_equal(np.isnan(a), np.isnan(b))
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
    assert min(kinds.values()) >= 10, kinds  # every branch was taken, often
