"""Swim dynamics against thesis eq. (22)–(28) and Table 3.4."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from fishdrake.swim_dynamics import SwimDynamics, SwimParams, steady_speed, thrust_for_speed

# Table 3.4, typed here independently of the module; N_am with the added-mass sign (the
# table prints +1.0413e-4: added inertia would reduce J_bz).
X_AM, Y_AM, N_AM, J_BZ, C_D, S_A, RHO = -0.0621, -0.2299, -1.0413e-4, 5.0797e-4, 0.09, 0.0102, 997.0
M_B = 1.1876
# The documented sway/yaw damping: a strip of the body ahead of the tail (252.54 mm, side
# area π/4·l·√(4 S_A/π)) centred on the centre of mass, C = 1, linear part equal to the
# quadratic one at 0.25 m/s; the centre of mass half that strip ahead of joint 1.
L_B = 0.25254
S_L = np.pi / 4 * L_B * np.sqrt(4 * S_A / np.pi)
Q = 0.5 * RHO * 1.0 * S_L
X_G = L_B / 2


def expected_derivatives(s, Fx, Fy, Mz):
    x, y, psi, u, v, r = s
    drag = 0.5 * C_D * RHO * u * abs(u) * S_A
    sway_damping = -Q * (0.25 + abs(v)) * v
    yaw_damping = -Q * (0.25 * L_B**2 / 12 + L_B**3 / 32 * abs(r)) * r
    return np.array([
        u * np.cos(psi) - v * np.sin(psi),
        u * np.sin(psi) + v * np.cos(psi),
        r,
        ((M_B - Y_AM) * v * r + Fx - drag) / (M_B - X_AM),
        (-(M_B - X_AM) * u * r + Fy + sway_damping) / (M_B - Y_AM),
        ((Y_AM - X_AM) * u * v + Mz - X_G * Fy + yaw_damping) / (J_BZ - N_AM),
    ])


def test_ports():
    system = SwimDynamics()
    assert [system.get_input_port(i).get_name() for i in range(3)] == ["thrust", "lateral_force", "yaw_moment"]
    assert [system.get_input_port(i).size() for i in range(3)] == [1, 1, 1]
    assert [system.get_output_port(i).get_name() for i in range(3)] == ["state", "forward_speed", "flow_velocity"]
    assert [system.get_output_port(i).size() for i in range(3)] == [6, 1, 2]
    assert system.num_continuous_states() == 6


@pytest.mark.parametrize("state,forces", [
    ([0, 0, 0, 0.2, 0, 0], (0.03, 0, 0)),
    ([1.0, -0.5, 0.4, 0.25, 0.03, 0.2], (0.02, 0.01, 1e-4)),
    ([0, 0, -1.2, -0.1, -0.05, -0.3], (0.0, -0.02, -2e-4)),
])
def test_derivatives_equal_eq_22_to_28(state, forces):
    system = SwimDynamics()
    context = system.CreateDefaultContext()
    context.SetContinuousState(state)
    for port, value in zip(("thrust", "lateral_force", "yaw_moment"), forces):
        system.GetInputPort(port).FixValue(context, [value])
    derivatives = system.EvalTimeDerivatives(context).CopyToVector()
    np.testing.assert_allclose(derivatives, expected_derivatives(state, *forces), rtol=1e-12, atol=1e-15)


def test_optional_inputs_default_to_zero():
    system = SwimDynamics()
    context = system.CreateDefaultContext()
    state = [0, 0, 0.1, 0.2, 0.02, 0.1]
    context.SetContinuousState(state)
    system.GetInputPort("thrust").FixValue(context, [0.01])
    np.testing.assert_allclose(system.EvalTimeDerivatives(context).CopyToVector(),
                               expected_derivatives(state, 0.01, 0, 0))


def _simulate(thrust, duration, initial_speed=0.0):
    builder = DiagramBuilder()
    swim = builder.AddSystem(SwimDynamics(initial_state=[0, 0, 0, initial_speed, 0, 0]))
    source = builder.AddSystem(ConstantVectorSource([thrust]))
    builder.Connect(source.get_output_port(), swim.GetInputPort("thrust"))
    logger = LogVectorOutput(swim.GetOutputPort("state"), builder, 0.05)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(duration)
    return logger.FindLog(simulator.get_context()).data()


def test_constant_thrust_settles_at_the_eq28_speed():
    thrust = 0.0298  # the trevally's measured mean thrust (Table 5.1)
    expected = np.sqrt(2 * thrust / (RHO * C_D * S_A))
    assert expected == pytest.approx(0.2552, abs=1e-4)  # DESIGN.md: about 25.5 cm/s
    assert steady_speed(thrust, SwimParams()) == pytest.approx(expected)
    assert thrust_for_speed(expected, SwimParams()) == pytest.approx(thrust)
    data = _simulate(thrust, 80.0)
    assert data[3, -1] == pytest.approx(expected, rel=1e-4)
    assert np.all(np.diff(data[3]) >= -1e-12)  # accelerating from rest never overshoots


@pytest.mark.parametrize("thrust_mN,printed_cm_s,expected_cm_s", [
    (29.8, 25.2, 25.5), (19.81, 20.7, 20.8), (6.46, 10.2, 11.9)])
def test_table_5_1_speeds_from_its_thrusts(thrust_mN, printed_cm_s, expected_cm_s):
    """DESIGN.md's check: eq. (28) with the measured thrusts gives about 25.5, 20.8 and
    11.9 cm/s against the printed 25.2, 20.7 and 10.2 cm/s."""
    speed = steady_speed(thrust_mN * 1e-3, SwimParams()) * 100
    assert speed == pytest.approx(expected_cm_s, abs=0.05)
    assert speed == pytest.approx(printed_cm_s, rel=0.17)  # the boxfish's printed speed is 14 % low


def test_coasting_only_slows_down():
    data = _simulate(0.0, 20.0, initial_speed=0.3)
    u = data[3]
    assert np.all(np.diff(u) < 0)
    assert np.all(u > 0)  # quadratic drag never reverses the motion
    # Kinetic energy of the surge motion, with its added mass, only decreases.
    energy = 0.5 * (M_B - X_AM) * u**2
    assert np.all(np.diff(energy) < 0)


def test_thesis_model_without_damping_or_offset():
    """cross_flow_cd = 0 and x_g = 0 are eq. (22)–(24) as printed (M_D = 0, at joint 1)."""
    from fishdrake.swim_dynamics import swim_derivatives

    params = SwimParams(cross_flow_cd=0.0, center_of_mass_ahead_m=0.0)
    state, (fx, fy, mz) = [0.3, -0.2, 0.5, 0.2, 0.05, 0.4], (0.02, 0.01, 1e-3)
    _, _, _, u, v, r = state
    np.testing.assert_allclose(swim_derivatives(state, fx, fy, mz, params)[3:], [
        ((M_B - Y_AM) * v * r + fx - 0.5 * C_D * RHO * S_A * u * abs(u)) / (M_B - X_AM),
        (-(M_B - X_AM) * u * r + fy) / (M_B - Y_AM),
        ((Y_AM - X_AM) * u * v + mz) / (J_BZ - N_AM)], rtol=1e-13)


def test_damping_never_adds_energy_and_keeps_a_straight_course_stable():
    from fishdrake.swim_dynamics import lateral_damping

    params = SwimParams()
    rng = np.random.default_rng(7)
    for v, r in rng.normal(scale=[0.3, 3.0], size=(200, 2)):
        sway, yaw = lateral_damping(v, r, params)
        assert sway * v <= 0 and yaw * r <= 0
    # Linearised sway–yaw about a straight course at u: stable (both eigenvalues in the
    # left half plane) below the speed the module docstring states, unstable above it.
    y_v, _, n_r, _ = params.damping_coefficients
    critical = np.sqrt(y_v * n_r / ((M_B - X_AM) * (X_AM - Y_AM)))
    assert critical == pytest.approx(0.45, abs=0.01)
    for u, stable in ((0.9 * critical, True), (1.1 * critical, False)):
        K = np.array([[y_v, (M_B - X_AM) * u], [(X_AM - Y_AM) * u, n_r]])
        A = -np.diag([1 / (M_B - Y_AM), 1 / (J_BZ - N_AM)]) @ K
        assert (np.linalg.eigvals(A).real.max() < 0) == stable


def test_bad_params_are_refused():
    with pytest.raises(ValueError, match="body_mass_kg"):
        SwimParams(body_mass_kg=-1.0)
    with pytest.raises(ValueError, match="J_bz − N_am"):
        SwimParams(N_am_kg_m2=1.0)
    with pytest.raises(ValueError, match="cross_flow_cd"):
        SwimParams(cross_flow_cd=-1.0)
    with pytest.raises(ValueError, match="initial_state"):
        SwimDynamics(initial_state=[0, 0, 0])


def test_a_missing_thrust_sample_counts_as_zero():
    system = SwimDynamics()
    context = system.CreateDefaultContext()
    state = [0, 0, 0, 0.2, 0, 0]
    context.SetContinuousState(state)
    system.GetInputPort("thrust").FixValue(context, [float("nan")])
    np.testing.assert_allclose(system.EvalTimeDerivatives(context).CopyToVector(),
                               expected_derivatives(state, 0.0, 0, 0))


def test_simulate_swim_follows_the_closed_form_surge_response():
    # Constant thrust T from rest, no sway: m u̇ = T − k u², whose solution is
    # u(t) = U tanh(t √(T k) / m) with U = √(T/k).
    from fishdrake.swim_dynamics import simulate_swim

    params = SwimParams()
    thrust, k, m = 0.03, params.drag_factor, params.surge_mass
    times = np.arange(0.0, 20.0 + 1e-9, 0.01)
    states = simulate_swim(params, times, np.full(times.size, thrust), np.zeros(6), times)
    expected = np.sqrt(thrust / k) * np.tanh(times * np.sqrt(thrust * k) / m)
    np.testing.assert_allclose(states[:, 3], expected, rtol=0, atol=1e-7 * expected.max())
    # x is the integral of u: (m/k) ln cosh(t √(T k) / m)
    np.testing.assert_allclose(states[:, 0], m / k * np.log(np.cosh(times * np.sqrt(thrust * k) / m)),
                               rtol=0, atol=1e-6 * states[-1, 0])
    # Samples off a uniform grid are stepped to one by one: the same response
    irregular = np.sort(np.random.default_rng(0).uniform(0.0, 20.0, 50))
    some = simulate_swim(params, times, np.full(times.size, thrust), np.zeros(6), irregular)
    np.testing.assert_allclose(some[:, 3], np.sqrt(thrust / k) * np.tanh(irregular * np.sqrt(thrust * k) / m),
                               rtol=0, atol=1e-7 * expected.max())


def test_simulate_swim_matches_a_tight_reference_under_a_swinging_thrust():
    # The tethered tail's thrust swings at twice the beat; the fixed-step integrator must
    # agree with SciPy's adaptive solver at 1e-11 on the same piecewise-linear input.
    from scipy.integrate import solve_ivp

    from fishdrake.swim_dynamics import simulate_swim, swim_derivatives

    params = SwimParams()
    times = np.arange(0.0, 10.0 + 1e-9, 0.01)
    thrust = 0.03 * (1.0 + np.cos(2 * np.pi * 1.2 * times)) * np.minimum(times, 1.0)
    states = simulate_swim(params, times, thrust, np.zeros(6), times)
    reference = solve_ivp(lambda t, s: swim_derivatives(s, np.interp(t, times, thrust), 0.0, 0.0, params),
                          (0.0, times[-1]), np.zeros(6), t_eval=times, rtol=1e-11, atol=1e-13, max_step=0.01)
    np.testing.assert_allclose(states[:, 3], reference.y[3], rtol=0, atol=1e-6 * reference.y[3].max())


def test_simulate_swim_refuses_times_that_do_not_increase():
    from fishdrake.swim_dynamics import simulate_swim

    with pytest.raises(ValueError, match="step_s"):
        simulate_swim(SwimParams(), [0.0, 0.0, 0.1], [0.0, 0.0, 0.0], np.zeros(6), [0.0])


def test_symbolic_swim_dynamics_are_swim_dynamics():
    # The tethered path integrates the C++ symbolic form; it must be the same equations
    # as the LeafSystem the free-swimming diagram runs.
    from fishdrake.swim_dynamics import symbolic_swim_dynamics

    params = SwimParams()
    symbolic = symbolic_swim_dynamics(params)
    python = SwimDynamics(params)
    rng = np.random.default_rng(3)
    for _ in range(20):
        state = rng.normal(scale=[1, 1, 2, 0.3, 0.1, 0.5])
        thrust = rng.normal(scale=0.05)
        derivatives = []
        for system in (symbolic, python):
            context = system.CreateDefaultContext()
            context.SetContinuousState(state)
            system.get_input_port(0).FixValue(context, [thrust])
            derivatives.append(system.EvalTimeDerivatives(context).CopyToVector())
        np.testing.assert_allclose(derivatives[0], derivatives[1], rtol=1e-14, atol=1e-15)


def test_periodic_surge_is_the_swim_integrators_periodic_state_and_its_mean_falls_below_eq28():
    # A thrust swinging ±9 N at 2f about a 0.2 N mean (a load cell on the thrust front): the periodic
    # surge equals what simulate_swim (Drake's integrator on eq. 22) settles to from rest, and the drag's
    # convexity puts its mean below eq. (28)'s speed of the mean thrust (a constant thrust: equal).
    from fishdrake.swim_dynamics import SwimParams, periodic_surge, simulate_swim, steady_speed

    params, period, k = SwimParams(), 0.5, 200
    times = np.arange(k) * period / k
    thrust = 0.2 + 9.0 * np.sin(4 * np.pi * times / period) + 0.5 * np.cos(2 * np.pi * times / period)
    u = periodic_surge(thrust, period, params)
    periods = 160  # ~25 time constants of m/(2 k u)
    long_t = np.arange(periods * k + 1) * period / k
    long_f = np.concatenate([np.tile(thrust, periods), thrust[:1]])
    state = simulate_swim(params, long_t, long_f, [0, 0, 0, 0, 0, 0], long_t[-k - 1:-1])
    assert np.max(np.abs(state[:, 3] - u)) < 1e-5
    # To second order in the swing: u = ū + δu with m δu̇ = F − F̄ (the drag's swing is small beside it), and
    # the mean drag k·mean(u²) = k(ū² + mean δu²) balances F̄: ū ≈ U − mean(δu²)/(2U), U = eq. (28)'s speed.
    U, m = float(steady_speed(thrust.mean(), params)), params.surge_mass
    swing = 0.5 * (9.0 / (m * 4 * np.pi / period)) ** 2 + 0.5 * (0.5 / (m * 2 * np.pi / period)) ** 2
    assert u.mean() == pytest.approx(U - swing / (2 * U), rel=3e-3)
    assert u.mean() < 0.96 * U
    assert periodic_surge(np.full(k, 0.2), period, params).mean() == pytest.approx(float(steady_speed(0.2, params)),
                                                                                    rel=1e-9)


def test_simulate_swims_compiled_surge_path_is_drakes_rk3(monkeypatch):
    """The tethered case (no sway, yaw or heading; the state asked at the thrust's samples)
    runs compiled (``loads_kernel.surge_on_hold_rk3``): the same Kutta RK3 on the same
    first-order hold as Drake's ``runge_kutta3`` simulator, so the two agree to rounding
    (1e-13 of the state) under a swinging thrust, from rest and from a moving start."""
    import fishdrake.swim_dynamics as swim_dynamics

    params = SwimParams()
    times = np.arange(0.0, 10.0 + 1e-9, 0.01)
    thrust = 0.03 * (1.0 + np.cos(2 * np.pi * 1.2 * times)) * np.minimum(times, 1.0)
    for initial in ([0, 0, 0, 0, 0, 0], [0.1, 0, 0, 0.2, 0, 0]):
        assert swim_dynamics._surge_only_on_samples(times, np.asarray(initial, float), times, 0.01)
        compiled = swim_dynamics.simulate_swim(params, times, thrust, initial, times)
        with monkeypatch.context() as patch:
            patch.setattr(swim_dynamics, "_surge_only_on_samples", lambda *args: False)
            drake = swim_dynamics.simulate_swim(params, times, thrust, initial, times)
        assert np.ptp(drake[:, 3]) > 0.05  # the body sped up (or slowed) by centimetres per second
        np.testing.assert_allclose(compiled, drake, rtol=0, atol=1e-13 * np.abs(drake).max())
    # A sway, yaw or heading at the start, or other sample times, take Drake's simulator.
    assert not swim_dynamics._surge_only_on_samples(times, np.array([0, 0, 0.1, 0.2, 0, 0.0]), times, 0.01)
    assert not swim_dynamics._surge_only_on_samples(times, np.zeros(6), times[::2], 0.01)
