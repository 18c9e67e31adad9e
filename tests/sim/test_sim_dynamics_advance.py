"""Model.advance (the simulator's control step) equals `substeps` calls of Model.step, limits active or not."""

import numpy as np
import pytest

from sim_backend.dynamics import DoubleIntegrator, VelocityTracking


def _states(n=400, seed=3):
    rng = np.random.default_rng(seed)
    return (
        rng.normal(size=(n, 2)),
        rng.uniform(-0.38, 0.38, (n, 2)),
        rng.uniform(-0.9, 0.9, (n, 2)),
        rng.uniform(-0.7, 0.7, (n, 2)),
    )


def _substeps(model, p, v, u, v_cmd, dt, substeps):
    for _ in range(substeps):
        p, v = model.step(p, v, u, v_cmd, dt / substeps)
    return p, v


@pytest.mark.parametrize("substeps", [2, 10])
def test_double_integrator_advance_equals_substeps(substeps):
    model = DoubleIntegrator(v_max=0.4, u_max=0.7)
    p, v, u, v_cmd = _states()
    want_p, want_v = _substeps(model, p, v, u, v_cmd, 0.05, substeps)
    got_p, got_v = model.advance(p, v, u, v_cmd, 0.05, substeps)
    np.testing.assert_allclose(got_p, want_p, atol=1e-13)
    np.testing.assert_allclose(got_v, want_v, atol=1e-13)
    # Both kinds of rows occur: some end at the speed limit (stepped), most move in closed form.
    at_limit = np.isclose(np.linalg.norm(want_v, axis=1), 0.4)
    assert 0.05 < at_limit.mean() < 0.6


@pytest.mark.parametrize("substeps", [2, 10])
def test_velocity_tracking_advance_equals_substeps(substeps):
    model = VelocityTracking(v_max=0.4)
    p, v, u, v_cmd = _states()
    v_cmd = 2.0 * v_cmd  # commands up to 1.4 m/s: clipped to v_max, and far ones hit the acceleration limit
    want_p, want_v = _substeps(model, p, v, u, v_cmd, 0.05, substeps)
    got_p, got_v = model.advance(p, v, u, v_cmd, 0.05, substeps)
    np.testing.assert_allclose(got_p, want_p, atol=1e-13)
    np.testing.assert_allclose(got_v, want_v, atol=1e-13)
    dv = np.linalg.norm(want_v - v, axis=1)
    limited = dv > 1.5 * 0.05 * (1 - 1e-9)  # a_max·dt: the limit acted on every substep of these rows
    assert 0.0 < np.mean(dv >= 0.99 * 1.5 * 0.05) and not limited.all()


def test_advance_leaves_its_inputs_alone():
    model = DoubleIntegrator(v_max=0.4, u_max=0.7)
    p, v, u, v_cmd = _states(n=50)
    copies = [a.copy() for a in (p, v, u, v_cmd)]
    model.advance(p, v, u, v_cmd, 0.05, 10)
    for a, b in zip((p, v, u, v_cmd), copies, strict=True):
        np.testing.assert_array_equal(a, b)


def test_batch_velocity_tracker_is_the_simulated_tello():
    """The batch simulator's Tello-like model and the UDP-simulated Tello share their planar dynamics."""
    from sim_backend.dynamics import VelocityTracking
    from sim_backend.tello_model import TelloParams

    model, tello = VelocityTracking(v_max=0.4), TelloParams()
    assert (model.tau, model.a_max) == (tello.tau_xy, tello.a_max_xy)
