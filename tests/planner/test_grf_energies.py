"""The GRF energies at hand-computed points (numbers worked in the comments)."""

import math

import numpy as np
import pytest

from planner import energies as E


def test_repulsion_at_zero_half_and_full_range():
    # k_a = 0.7, r_a = 0.3: d = 0 -> 0.7(1 − sin 0) = 0.7; d = 0.15 -> 0.7(1 − sin π/4) = 0.7·0.29289 = 0.20503;
    # d = r_a -> 0.7(1 − sin π/2) = 0; beyond r_a -> 0.
    got = E.psi_a(np.array([0.0, 0.15, 0.3, 0.5]), 0.7, 0.3)
    np.testing.assert_allclose(got, [0.7, 0.20502525, 0.0, 0.0], atol=1e-8)


def test_repulsion_keeps_float32_and_writes_in_place():
    d = np.array([0.0, 0.15, 0.6], dtype=np.float32)
    out = E.psi_a(d, 0.7, 0.3, out=d)
    assert out.dtype == np.float32 and out is d
    np.testing.assert_allclose(out, [0.7, 0.20502525, 0.0], atol=1e-6)


def test_alignment_grows_with_heading_difference():
    # v_i = (0.2, 0), t_p = 0.15 -> d_i = 0.03; k_l = 4, k_align = 0.2.
    # v_j ⟂ v_i: 0.2·exp(0.03·(π/2)/4) = 0.2·exp(0.011781) = 0.202370;
    # v_j opposite: 0.2·exp(0.03·π/4) = 0.2·exp(0.023562) = 0.204768; v_j = 0: Δθ := 0 -> 0.2.
    vi = np.array([0.2, 0.0])
    vj = np.array([[0.0, 0.3], [-0.1, 0.0], [0.0, 0.0]])
    np.testing.assert_allclose(E.psi_align(vi, vj, 0.2, 4.0, 0.15), [0.2023701, 0.2047683, 0.2], atol=1e-7)


def test_interaction_is_repulsion_plus_alignment():
    # p 0.15 apart (ψ_a = 0.20503 above), velocities parallel (ψ_align = 0.2): sum 0.40503.
    got = E.psi_inter([0.0, 0.0], [0.1, 0.0], [0.15, 0.0], [0.2, 0.0], 0.7, 0.3, 0.2, 4.0, 0.15)
    assert got == pytest.approx(0.40502525, abs=1e-8)


def test_bump_function_plateau_knee_and_zero():
    # h = 1/3: 1 on [0, 1/3); ½(1 + cos(π(2/3 − 1/3)/(2/3))) = ½(1 + cos π/2) = 0.5 at 2/3; 0 at 1, below 0, above 1.
    z = np.array([0.0, 0.2, 1 / 3, 2 / 3, 1.0, -0.1, 1.5])
    np.testing.assert_allclose(E.rho_h(z, 1 / 3), [1, 1, 1, 0.5, 0, 0, 0], atol=1e-12)


def test_sigma():
    # σ(1) = 1/√2; σ(−0.2) = −0.2/√1.04 = −0.196116.
    np.testing.assert_allclose(E.sigma([0.0, 1.0, -0.2]), [0.0, 0.70710678, -0.19611614], atol=1e-8)


def test_phi_beta_at_zero_half_and_d_beta():
    # d_β = 0.2, h = 1/3. z = 0: ρ = 1, σ(−0.2) − 1 = −1.196116. z = 0.1: ρ_h(0.5) = ½(1 + cos(π/4)) = 0.853553,
    # σ(−0.1) − 1 = −0.1/√1.01 − 1 = −1.099504, product −0.938485. z = d_β: ρ_h(1) = 0 -> 0.
    got = E.phi_beta(np.array([0.0, 0.1, 0.2, 0.3]), 0.2, 1 / 3)
    np.testing.assert_allclose(got, [-1.19611614, -0.93848513, 0.0, 0.0], atol=1e-8)
    assert E.phi_beta_range(0.2) == pytest.approx(1.19611614, abs=1e-8)  # 0 − φ_β(0)


def test_obstacle_energy_and_weight():
    # ψ_o = k_o·exp(−φ_β): at 0: e^1.196116 = 3.307247; at 0.1: e^0.938485 = 2.556106; at d_β: e^0 = 1.
    np.testing.assert_allclose(
        E.psi_o(np.array([0.0, 0.1, 0.2]), 1.0, 0.2, 1 / 3), [3.3072470, 2.5561063, 1.0], atol=1e-6
    )
    # w_o = 1 − |φ|/range: 1 − 1.196116/1.196116 = 0 at contact; 1 − 0.938485/1.196116 = 0.215390; 1 beyond d_β.
    phi = E.phi_beta(np.array([0.0, 0.1, 0.2, 0.05, 0.15]), 0.2, 1 / 3)
    w = E.w_o(phi, 0.2, 1 / 3)
    np.testing.assert_allclose(w[:3], [0.0, 0.2153896, 1.0], atol=1e-6)
    assert np.all((w >= 0) & (w <= 1)) and np.all(np.diff(w[[0, 3, 1, 4, 2]]) > 0)  # rising with distance


def test_acceleration_cost_magnitude_and_direction():
    # k_acc = 10, k_c = 7, k_d = 15. u = (0.5, 0) after u_last = (0, 0.3): δθ = 90°:
    # 10(exp(0.5/7) + exp((π/2)/15)) = 10(1.074041 + 1.110399) = 21.84441.
    assert E.psi_acc([0.5, 0.0], [0.0, 0.3], 10, 7, 15) == pytest.approx(21.844408, abs=1e-5)
    # u = 0: δθ := 0 -> 10(1 + 1) = 20; u_last = 0: δθ := 0 -> 10(1.074041 + 1) = 20.74041.
    assert E.psi_acc([0.0, 0.0], [0.0, 0.3], 10, 7, 15) == pytest.approx(20.0)
    assert E.psi_acc([0.5, 0.0], [0.0, 0.0], 10, 7, 15) == pytest.approx(20.740414, abs=1e-5)


def test_velocity_cost():
    # ‖v − v_d‖ = 0.3, k_v = 2: 0.07(e^0.15 − 1) = 0.07·0.161834 = 0.0113284; 0 at v = v_d.
    assert E.psi_vel([0.3, 0.0], [0.0, 0.0], 0.07, 2.0) == pytest.approx(0.01132840, abs=1e-8)
    assert E.psi_vel([0.1, 0.2], [0.1, 0.2], 0.07, 2.0) == 0.0


def test_region_energies_and_linear_continuation():
    # ψ_ro at 1 m, k_ro = 25: 25(e − 1) = 42.95705; linear beyond 0.5 m: 25(e^0.5·(1 + 0.5) − 1) = 36.82705.
    assert E.psi_ro([1.0, 0.0], [0.0, 0.0], 25.0) == pytest.approx(42.957046, abs=1e-5)
    assert E.psi_ro([1.0, 0.0], [0.0, 0.0], 25.0, ro_lin=0.5) == pytest.approx(36.827048, abs=1e-5)
    # Continuous at the knee, and equal to the exponential below it.
    near = E.psi_ro([[0.5 - 1e-9, 0.0], [0.4, 0.0]], [0.0, 0.0], 25.0, ro_lin=0.5)
    assert near[0] == pytest.approx(25 * math.expm1(0.5), abs=1e-6) and near[1] == pytest.approx(25 * math.expm1(0.4))
    # ψ_ri at ‖(0.3, 0.4)‖ = 0.5, k_ri = 10: 10(e^0.5 − 1) = 6.487213.
    assert E.psi_ri([0.3, 0.4], [0.0, 0.0], 10.0) == pytest.approx(6.4872127, abs=1e-6)


def test_raised_cosine():
    # f = 1 for z ≤ 0, ½(1 + cos πz) on (0, 1): 0.853553 at 0.25, 0.5 at 0.5; 0 from 1 on.
    got = E.raised_cosine(np.array([-1.0, 0.0, 0.25, 0.5, 1.0, 2.0]))
    np.testing.assert_allclose(got, [1.0, 1.0, 0.85355339, 0.5, 0.0, 0.0], atol=1e-8)


def test_angle_between_is_unsigned_and_zero_for_null_vectors():
    a = [[1.0, 0.0], [1.0, 0.0], [0.0, 0.0], [1e-12, 0.0]]
    got = E.angle_between(a, [[0.0, -2.0], [-1.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    np.testing.assert_allclose(got, [math.pi / 2, math.pi, 0.0, 0.0], atol=1e-12)
