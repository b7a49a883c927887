"""The link study's swimming speed (``study.measures.swimming_speed``): the fixed point of the
surge's period mean under the tail's loads at the swimmer's own speed, against closed forms,
its invariants and finite differences."""

import numpy as np
import pytest

from fishdrake.planar_dynamics import Dual, chain_inverse_dynamics, harmonic_motion
from fishdrake.scenario import HydroConfig
from fishdrake.study.measures import free_swim_params, surge_mean_speed, swimming_speed
from fishdrake.study.models import PlanarTail
from fishdrake.swim_dynamics import SwimParams

LENGTHS = np.array([0.10752, 0.07756, 0.06746])
AMPLITUDES, PHASES, FREQUENCY = np.deg2rad([17.6, 17.0, 39.0]), np.deg2rad([0.0, -12.0, -7.0]), 0.75


def _motion(samples=64):
    psi = 2 * np.pi * np.arange(samples) / samples
    return harmonic_motion(AMPLITUDES, PHASES, FREQUENCY, psi)


def test_without_drag_on_a_heavy_body_the_speed_is_eq_20s_closed_form_balance():
    # Thesis form, panels' drag off: T(U) = (m/2)(<ẏ²> − U² <tan² γ>) exactly, and a body so heavy
    # that its surge does not swing makes the periodic mean the mean balance T(U) = k U²:
    # U = sqrt((m/2)<ẏ²> / (k + (m/2)<tan² γ>)), with k = ½ ρ C_D S_A. (1000 kg: the swing's share
    # of the drag is ~1e-7; much heavier and periodic_surge's map is too flat, slope 1 − 2kUT/m,
    # for its 1e-9 m/s stop to pin the fixed point.)
    m = 0.63
    tail = PlanarTail(LENGTHS, HydroConfig(enable_drag=False), m)
    q, v, vdot = _motion(256)
    chain = tail.chain_loads(q, v, vdot)
    heavy = SwimParams(body_mass_kg=1e3)
    k = heavy.drag_factor
    tan2 = np.mean(np.tan(np.asarray(chain.tip_slope_angle)) ** 2)
    expected = np.sqrt(0.5 * m * np.mean(np.asarray(chain.tip_lateral_velocity) ** 2) / (k + 0.5 * m * tan2))
    speed, gradient, thrust, net = swimming_speed(LENGTHS, q, v, vdot, FREQUENCY, tail.params, heavy)
    assert speed == pytest.approx(expected, rel=1e-4)
    assert gradient.size == 0
    assert net == pytest.approx(thrust) and thrust == pytest.approx(k * speed**2, rel=2e-4)


def test_the_speed_is_the_periodic_surge_with_the_force_at_the_instants_own_speed():
    # The reference: eq. (22) in continuous time, (m_b − X_am + m_tail) u̇ = F(t, u) − k u|u|, the
    # tail's force evaluated at each instant on the exact harmonic motion with the water at the
    # body's own u(t) (no samples, no quadratic in u), its periodic orbit found by shooting with
    # solve_ivp; the period mean of u is the swimming speed.
    from scipy.integrate import solve_ivp
    from scipy.optimize import brentq

    tail = PlanarTail(LENGTHS, None, 0.63)
    q, v, vdot = _motion(64)
    speed, _, thrust, net = swimming_speed(LENGTHS, q, v, vdot, FREQUENCY, tail.params)
    swim = free_swim_params(tail.params)
    assert swim.body_mass_kg == pytest.approx(SwimParams().body_mass_kg + tail.params.total_mass_kg)
    period = 1.0 / FREQUENCY

    def rhs(t, y):
        qt, vt, at = harmonic_motion(AMPLITUDES, PHASES, FREQUENCY, np.array([2 * np.pi * FREQUENCY * t]))
        force = chain_inverse_dynamics(LENGTHS, qt, vt, at, tail.params, y[0]).rig_thrust[0]
        return [(force - swim.drag_factor * y[0] * abs(y[0])) / swim.surge_mass, y[0]]

    def one_period(u0):
        return solve_ivp(rhs, (0.0, period), [u0, 0.0], rtol=1e-10, atol=1e-12)

    u0 = brentq(lambda u: one_period(u).y[0, -1] - u, 0.5 * speed, 1.5 * speed, xtol=1e-10)
    reference = one_period(u0).y[1, -1] / period  # the distance swum over the period / T
    assert speed == pytest.approx(reference, rel=5e-4)  # measured −1.9e-4 at K = 64
    # Swimming costs thrust and adds drag: below the tethered rig's speed (the load cell's force at
    # U = 0 on the same body); the mean net thrust at U is what the body's drag takes, k<u|u|> ≥ kU².
    tethered = surge_mean_speed(tail.chain_loads(q, v, vdot).rig_thrust, FREQUENCY, swim)[0]
    assert 0 < speed < 0.8 * tethered
    assert thrust > net > 0


def test_the_gradient_matches_central_differences():
    tail = PlanarTail(LENGTHS, None, 0.63)
    z = np.concatenate([LENGTHS, AMPLITUDES, PHASES, [FREQUENCY]])
    psi = 2 * np.pi * np.arange(32) / 32

    def speed(z, dual=False):
        x = Dual.seed(z, 0, z.size) if dual else z
        q, v, vdot = harmonic_motion(x[3:6], x[6:9], x[9], psi)
        return swimming_speed(x[:3], q, v, vdot, x[9], tail.params)

    value, gradient, _, _ = speed(z, dual=True)
    assert value == pytest.approx(speed(z)[0], abs=1e-12)
    step = 1e-6
    numeric = np.array([(speed(z + step * e)[0] - speed(z - step * e)[0]) / (2 * step) for e in np.eye(z.size)])
    assert np.max(np.abs(gradient - numeric)) <= 1e-6 * np.max(np.abs(gradient))


def test_still_tail_does_not_swim():
    tail = PlanarTail(LENGTHS, None, 0.63)
    zeros = np.zeros((16, 3))
    assert swimming_speed(LENGTHS, zeros, zeros, zeros, FREQUENCY, tail.params)[0] == 0.0


def test_a_tip_past_ninety_degrees_has_no_steady_speed_under_the_thesis_form():
    # Eq. (20)'s −(m/2) U² tan² γ grows without bound as the tip turns through 90° (the README's
    # swimmer driven backwards): no periodic orbit, said by name; the solver's objective
    # gets a poor finite value instead (DesignProblem.speed), the fine check a nan.
    from fishdrake.study.measures import NoSteadySwimming

    tail = PlanarTail(LENGTHS, None, 0.63)
    psi = 2 * np.pi * np.arange(32) / 32
    q, v, vdot = harmonic_motion(np.deg2rad([5.0, 60.0, 60.0]), np.zeros(3), FREQUENCY, psi)
    with pytest.raises(NoSteadySwimming, match="no root"):
        swimming_speed(LENGTHS, q, v, vdot, FREQUENCY, tail.params)


def test_the_compiled_surge_period_is_the_python_one():
    # The root searches run the compiled period (_surge_period_kernel); the gradient runs the
    # Python one on Duals: the same operations, so the same numbers, the range clamp included.
    from fishdrake.study.measures import SURGE_FLOW_RANGE_M_S, _surge_period, _surge_period_kernel

    rng = np.random.default_rng(3)
    c0, c1, c2 = rng.normal(0.1, 2.0, 48), rng.normal(-0.5, 1.0, 48), rng.normal(-1.0, 2.0, 48)
    for start, offset in ((0.2, 0.2), (0.05, 0.3), (0.9, 0.1)):  # the last far off U: clamped
        out = []
        end = _surge_period(start, (c0, c1, c2), offset, 0.03, 2.5, 0.46, out)
        compiled = _surge_period_kernel(start, c0, c1, c2, offset, 0.03, 2.5, 0.46, SURGE_FLOW_RANGE_M_S)
        assert compiled[0] == pytest.approx(float(end), rel=1e-13, abs=1e-15)
        assert compiled[1] == pytest.approx(float(np.mean(out)), rel=1e-13, abs=1e-15)
