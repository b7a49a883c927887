"""Exact gradients of S_sum (eq. 7) against central finite differences of the same
discretized functions: the wave-following chain's d(S_sum)/dL by implicit
differentiation of the circle–wave intersection (eq. 8), and the driven chain's
gradient in (L, A, φ) used by the link study."""

import numpy as np
import pytest

from fishdrake.kinematics import discretize, period_times, s_sum_length_gradient
from fishdrake.species import get_species
from fishdrake.study import driven_s_sum, driven_s_sum_gradient
from fishdrake.waves import HarmonicDrive


def _times(wave, samples=16):
    # Off the instants where a symmetric wave is flat (h ≡ 0 there): a link lying on it has
    # every node's gap at zero, a kink of |h − g| where only one-sided derivatives exist.
    return period_times(wave, samples) + 0.0137 * wave.period_s


def _lengths(wave, n, fraction=0.95):
    ratios = np.linspace(1.2, 0.8, n)
    return ratios / ratios.sum() * wave.tail_length_m * fraction


@pytest.mark.parametrize("species", ["trevally", "butterfish", "boxfish"])
@pytest.mark.parametrize("base", ["follow", "pinned"])
@pytest.mark.parametrize("n", [2, 3, 5])
def test_s_sum_length_gradient_matches_central_differences(species, base, n):
    wave = get_species(species).wave
    lengths, times = _lengths(wave, n), _times(wave)
    value, gradient = s_sum_length_gradient(wave, lengths, times, base)
    assert value == pytest.approx(discretize(wave, lengths, times, base).mean_s_sum, rel=1e-14)
    step = 1e-6  # m; the joints are bisected to 1e-15 m
    central = np.array([(discretize(wave, lengths + step * e, times, base).mean_s_sum
                         - discretize(wave, lengths - step * e, times, base).mean_s_sum) / (2 * step)
                        for e in np.eye(n)])
    assert np.max(np.abs(gradient - central)) <= 1e-7 * np.max(np.abs(central))


def test_one_link_gradient_by_hand_on_a_straight_wave():
    # A wave that is a straight line y = c x through the base: the link lies on it for any L,
    # S_sum = 0 and its gradient is 0; the joint moves along the line, ∂x_e/∂L = 1/√(1 + c²).
    from fishdrake.kinematics import joint_length_derivatives

    wave = get_species("trevally").wave
    lengths, times = np.array([0.1]), _times(wave, 4)
    chain = discretize(wave, lengths, times, "follow")
    d = joint_length_derivatives(wave, chain)
    # d|p_e − p_b|/dL = 1 whatever the wave: the joint stays on the circle of radius L.
    delta = chain.points[:, 1] - chain.points[:, 0]
    assert np.allclose(np.einsum("tk,tk->t", delta, d[:, 1, :, 0]) / lengths[0], 1.0, rtol=1e-12)
    assert np.allclose(d[:, 0], 0.0)


@pytest.mark.parametrize("species", ["trevally", "butterfish", "boxfish"])
@pytest.mark.parametrize("base", ["follow", "pinned"])
@pytest.mark.parametrize("n", [2, 3, 5])
def test_driven_s_sum_gradient_matches_central_differences(species, base, n):
    wave = get_species(species).wave
    f = wave.frequency_hz
    z = np.concatenate([_lengths(wave, n, 1.0), np.linspace(0.2, 0.5, n), np.linspace(-0.5, 0.3, n)])
    times = (np.arange(16) + 0.37) / (16 * f)

    def s_sum(v):
        return driven_s_sum(wave, v[:n], HarmonicDrive(v[n:2 * n], v[2 * n:], f).positions(times), times, base)

    value, gradient = driven_s_sum_gradient(wave, z[:n], HarmonicDrive(z[n:2 * n], z[2 * n:], f), times, base)
    assert value == pytest.approx(s_sum(z), rel=1e-14)
    step = 1e-7
    central = np.array([(s_sum(z + step * e) - s_sum(z - step * e)) / (2 * step) for e in np.eye(3 * n)])
    assert np.max(np.abs(gradient - central)) <= 1e-7 * np.max(np.abs(central))


@pytest.mark.parametrize("a, b, expected", [(1.0, -1.0, 0.5), (2.0, -1.0, 5.0 / 6.0), (0.3, 0.7, 0.5),
                                            (-0.4, -0.2, 0.3), (0.0, 0.0, 0.0)])
def test_interpolated_abs_segment_by_hand(a, b, expected):
    # ∫₀¹ |(1 − s) a + s b| ds: e.g. a = 2, b = −1 crosses at s = 2/3: 2·(2/3)/2 + 1·(1/3)/2 = 5/6.
    from fishdrake.kinematics import _interpolated_abs_segments

    value, d_a, d_b = _interpolated_abs_segments(np.array(a), np.array(b))
    assert value == pytest.approx(expected, abs=1e-15)
    if a * b != 0 or a != b:
        step = 1e-7
        for d, bump in ((d_a, (step, 0.0)), (d_b, (0.0, step))):
            plus = _interpolated_abs_segments(np.array(a + bump[0]), np.array(b + bump[1]))[0]
            minus = _interpolated_abs_segments(np.array(a - bump[0]), np.array(b - bump[1]))[0]
            assert d == pytest.approx((plus - minus) / (2 * step), rel=1e-7, abs=1e-9)


def test_linear_quadrature_agrees_with_the_trapezoid_rule_to_quadrature_error():
    from fishdrake.kinematics import link_error_area_gradients, link_error_areas

    wave = get_species("trevally").wave
    chain = discretize(wave, _lengths(wave, 3), _times(wave), "pinned")
    fine = link_error_areas(wave, chain.points, chain.times, 1025).sum()
    linear, _ = link_error_area_gradients(wave, chain.points, np.zeros(chain.points.shape + (0,)), chain.times,
                                          65, "linear")
    trapezoid = link_error_areas(wave, chain.points, chain.times, 65).sum()
    assert abs(linear.sum() - fine) < 2e-3 * fine
    assert abs(trapezoid - fine) < 2e-3 * fine


@pytest.mark.parametrize("species, n", [("trevally", 3), ("butterfish", 4)])
def test_design_problem_jacobians_match_central_differences(species, n):
    # Every function SNOPT sees in the thrust front: S_sum, Lighthill's and the net mean thrust,
    # the motor line's faces, the headings and the command's amplitude, in z = (L / 0.1 m, A, φ, f / f_ref).
    from fishdrake.planar_dynamics import PlanarTailParams
    from fishdrake.scenario import HydroConfig
    from fishdrake.study import DesignProblem, ServoLimits
    from fishdrake.tail_model import TailDesign

    wave = get_species(species).wave
    lengths = _lengths(wave, n, 1.0)
    params = PlanarTailParams.from_design(TailDesign(link_lengths_m=tuple(lengths)), HydroConfig(), 27.85)
    # The servo loop too: the command's amplitude² (servo_model), one joint with an I gain.
    gains = [(800, 120, 0)] + [(800, 0, 0)] * (n - 2) + [(3000, 0, 250)]
    problem = DesignProblem(wave, n, params, ServoLimits(), 12, wave.frequency_hz, gains=gains)
    z = problem.pack(lengths, np.linspace(0.2, 0.5, n), np.linspace(-0.5, 0.3, n) + 0.037, 1.3 * wave.frequency_hz)
    exact = problem.evaluate(z)
    step = 1e-7
    for j in range(problem.size):
        e = np.zeros(problem.size)
        e[j] = step
        plus, minus = dict(problem.evaluate(z + e)), dict(problem.evaluate(z - e))
        for key in ("s_sum", "thrust", "net_thrust"):
            central = (plus[key][0] - minus[key][0]) / (2 * step)
            assert exact[key][1][j] == pytest.approx(central, rel=1e-6, abs=1e-9 * abs(exact[key][0])), (key, j)
        for key in ("line", "heading", "command"):
            central = (plus[key] - minus[key]) / (2 * step)
            assert np.max(np.abs(exact[key + "_jacobian"][:, j] - central)) <= 1e-6 * max(np.max(np.abs(central)),
                                                                                          1e-3), (key, j)
