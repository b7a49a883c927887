"""The Dynamixel position controller in servo units (Table 3.3) and its Drake system."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, Sine

from fishdrake import ports, servo
from fishdrake.controllers import ServoPid, dynamixel_to_si_gains
from fishdrake.scenario import load_scenario
from fishdrake.station import command_lead_s, MakeTailStation, tail_design_from

DEG = np.pi / 180
PULSE_DEG = 360 / 4096  # 0.08789°


def test_unit_conversions():
    assert servo.radians_to_pulses(0.0) == 2048
    assert servo.radians_to_pulses(np.pi / 2) == pytest.approx(2048 + 1024)
    assert servo.pulses_to_radians(0) == pytest.approx(-np.pi)
    assert servo.NO_LOAD_SPEED_RAD_S == pytest.approx(4.817, abs=1e-3)
    g = servo.ServoGains(3000, 0, 250)
    assert (g.kp, g.ki, g.kd) == pytest.approx((23.4375, 0.0, 15.625))
    with pytest.raises(ValueError, match="P=20000"):
        servo.ServoGains(20000)


def _pid_outputs(gains, desired, estimated):
    system = ServoPid(gains)
    context = system.CreateDefaultContext()
    system.GetInputPort("desired_state").FixValue(context, desired)
    system.GetInputPort("estimated_state").FixValue(context, estimated)
    return {name: system.GetOutputPort(name).Eval(context) for name in ("control", "pwm", "current")}


def test_pwm_torque_and_current_by_hand():
    # Joint 1 (P = 800): 10° behind, at rest.  e = 10/0.08789 = 113.78 pulses.
    # Joint 2 (P = 800): 0.5° ahead, turning at 1 rad/s.
    # Joint 3 (P = 3000, D = 250): 1° behind, error rate 0.5 rad/s, turning at −2 rad/s.
    desired = [10 * DEG, 0.0, 1 * DEG, 0.0, 1.0, -1.5]
    estimated = [0.0, 0.5 * DEG, 0.0, 0.0, 1.0, -2.0]
    out = _pid_outputs(servo.THESIS_GAINS, desired, estimated)
    e1 = 10 / PULSE_DEG
    pwm1 = 800 / 128 * e1  # 711.1
    pwm2 = -800 / 128 * (0.5 / PULSE_DEG)
    e3, e3_rate = 1 / PULSE_DEG, 0.5 / (PULSE_DEG * DEG) * 1e-3  # pulses, pulses per ms
    pwm3 = min(3000 / 128 * e3 + 250 / 16 * e3_rate, 885)
    np.testing.assert_allclose(out["pwm"], [pwm1, pwm2, pwm3], rtol=1e-12)
    assert out["pwm"][0] == pytest.approx(711.1, abs=0.1)
    np.testing.assert_allclose(out["control"], 4.1 * np.array([pwm1, pwm2, pwm3]) / 885, rtol=1e-12)
    # Current (issue 30): the winding's, duty·V = R·i + K_e·ω with R = 12 V/2.3 A, K_e = K_t = 4.1/2.3,
    # plus 40 mA standby signed like it; at ω = 0 that is the old τ/K_t.
    omega = np.array([0.0, 1.0, -2.0])
    winding = (12.0 * np.array([pwm1, pwm2, pwm3]) / 885 - 4.1 / 2.3 * omega) / (12.0 / 2.3)
    np.testing.assert_allclose(out["current"], winding + np.sign(winding) * 0.040, rtol=1e-12)
    torque = 4.1 * (pwm1 / 885)  # joint 1 at rest: the whole torque over K_t
    assert out["current"][0] == pytest.approx(torque / (4.1 / 2.3) + 0.040, rel=1e-12)
    # The pure function agrees with the system.
    np.testing.assert_allclose(servo.pid_pwm(np.array(desired[:3]) - estimated[:3],
                                             np.array(desired[3:]) - estimated[3:], np.zeros(3),
                                             servo.THESIS_GAINS), out["pwm"])


def test_pwm_is_clamped_at_885():
    out = _pid_outputs(servo.THESIS_GAINS, [1.0, -1.0, 0.5, 0, 0, 0], np.zeros(6))
    np.testing.assert_allclose(out["pwm"], [885, -885, 885])
    np.testing.assert_allclose(out["control"], [4.1, -4.1, 4.1])


def test_pd_in_plant_leaves_only_the_integral_as_feedforward():
    gains = [servo.ServoGains(800, 0, 0), servo.ServoGains(3000, 0, 250)]
    system = ServoPid(gains, pd_in_plant=True)
    context = system.CreateDefaultContext()
    system.GetInputPort("desired_state").FixValue(context, [0.1, 0.05, 0.0, 0.2])
    system.GetInputPort("estimated_state").FixValue(context, [0.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(system.GetOutputPort("control").Eval(context), [0.0, 0.0])
    # The reported PWM is still the whole law, and the plant's gains are its SI form.
    np.testing.assert_allclose(system.GetOutputPort("pwm").Eval(context),
                               servo.pid_pwm([0.1, 0.05], [0.0, 0.2], [0, 0], gains))
    (kp1, kd1), (kp3, kd3) = system.plant_pd_gains()
    assert kp1 == pytest.approx(800 / 128 * 4096 / (2 * np.pi) * 4.1 / 885) and kd1 == 0.0
    assert kd3 == pytest.approx(250 / 16 * 4096 / (2 * np.pi) * 1e-3 * 4.1 / 885)


def test_integral_term_accumulates_the_error():
    gains = [servo.ServoGains(0, 6553, 0)]  # K_I = 0.1 PWM per pulse·ms
    system = ServoPid(gains, integral_period_s=1e-3)
    simulator = Simulator(system)
    context = simulator.get_mutable_context()
    system.GetInputPort("desired_state").FixValue(context, [1 * DEG, 0.0])
    system.GetInputPort("estimated_state").FixValue(context, [0.0, 0.0])
    simulator.AdvanceTo(0.1)
    # ∫e dt over 0.1 s of a constant 1° error = 0.1 s·(1/0.08789) pulses = 113.78 pulse·s = 113778 pulse·ms.
    expected = 6553 / 65536 * (0.1 / PULSE_DEG) * 1e3
    assert system.GetOutputPort("pwm").Eval(context)[0] == pytest.approx(expected, rel=0.02)


def test_si_gains_for_drakes_pid():
    kp, ki, kd = dynamixel_to_si_gains(servo.THESIS_GAINS)
    per_rad = 4096 / (2 * np.pi)
    np.testing.assert_allclose(kp, np.array([800, 800, 3000]) / 128 * per_rad * 4.1 / 885)
    np.testing.assert_allclose(kd, np.array([0, 0, 250]) / 16 * per_rad * 1e-3 * 4.1 / 885)
    assert kp[0] == pytest.approx(18.876, abs=1e-3)  # N·m/rad: 6.25 · 651.9 · 4.1/885


def _single_joint_response(gains, pd_in_plant, time_step_s, frequency_hz=0.75, amplitude=np.deg2rad(20)):
    """One 100 mm link in air (no drag, no thrust) driven by a sine through the station:
    (measured amplitude ratio, lag [rad]) of its first harmonic, and the closed-form
    response of the XM430 law on the link's inertia I,
        θ/θ_d = (K_p + jωK_d + K_i/jω) / (K_p + jωK_d + K_i/jω − Iω² + jωc),
    c = τ_stall/ω_no-load the back-EMF."""
    p, i, d = gains
    scenario = load_scenario(scenario_text=f"""{{
        tail: {{link_lengths_m: [0.1], fin_chord_m: 0.05}},
        servo: {{p_gains: [{p}], i_gains: [{i}], d_gains: [{d}], pd_in_plant: {str(pd_in_plant).lower()}}},
        driver: !SimulatedTail {{time_step_s: {time_step_s}}},
        hydro: {{enable_drag: false, enable_thrust: false}}}}""")
    station, parts = MakeTailStation(scenario)
    builder = DiagramBuilder()
    tail = builder.AddSystem(station)
    w = 2 * np.pi * frequency_hz
    sine = builder.AddSystem(Sine([amplitude], [w], [w * command_lead_s(scenario)[0]]))
    builder.Connect(sine.get_output_port(0), tail.GetInputPort(ports.POSITION))
    logger = LogVectorOutput(tail.GetOutputPort(ports.POSITION_MEASURED), builder, time_step_s)
    simulator = Simulator(builder.Build())
    period = 1 / frequency_hz
    settle = 12 * period if i else 4 * period  # the integral's slow pole needs longer
    simulator.AdvanceTo(settle + 2 * period)
    log = logger.FindLog(simulator.get_context())
    t, q = log.sample_times(), log.data()[0]
    last = t >= settle - 1e-9
    basis = np.stack([np.sin(w * t[last]), np.cos(w * t[last])], axis=1)
    (a_sin, a_cos), *_ = np.linalg.lstsq(basis, q[last], rcond=None)
    design = tail_design_from(scenario)
    mass, com, inertia = design.link_inertial(0)
    I = inertia[2, 2] + mass * (com[0] ** 2 + com[1] ** 2)
    kp, ki, kd = (g[0] for g in dynamixel_to_si_gains([servo.ServoGains(p, i, d)]))
    c = 4.1 / servo.NO_LOAD_SPEED_RAD_S
    law = kp + 1j * w * kd + ki / (1j * w)
    response = law / (law - I * w**2 + 1j * w * c)
    return np.hypot(a_sin, a_cos) / amplitude, np.arctan2(a_cos, a_sin), response


@pytest.mark.parametrize("gains", [(800, 0, 2000), (800, 400, 0)], ids=["D", "I"])
def test_single_joint_with_d_or_i_follows_the_xm430_law_as_the_step_shrinks(gains):
    """The issue's case, P 800 / D 2000 at 20° and 0.75 Hz (lag 11.742°, amplitude 0.96428
    by the law; the doubled desired velocity gave 6.45°), and one with I ≠ 0: at 0.25 ms
    within 0.05° and 0.05 %, at the shipped 5 ms within 1 % and 1°."""
    for step, rel, lag_deg in ((2.5e-4, 5e-4, 0.05), (5e-3, 1e-2, 1.0)):
        ratio, phase, response = _single_joint_response(gains, True, step)
        assert ratio == pytest.approx(abs(response), rel=rel), step
        assert np.rad2deg(phase) == pytest.approx(np.rad2deg(np.angle(response)), abs=lag_deg), step
    if gains == (800, 0, 2000):
        assert abs(response) == pytest.approx(0.96428, abs=1e-5)
        assert -np.rad2deg(np.angle(response)) == pytest.approx(11.742, abs=1e-3)


@pytest.mark.parametrize("pd_in_plant, time_step_s", [(False, 1e-3), (True, 1e-3), (True, 5e-3)])
def test_single_joint_tracking_matches_linear_servo_theory(pd_in_plant, time_step_s):
    """One link in air (no drag, no thrust): θ/θ_d = k/(k − Iω² + jωc) with the servo's
    stiffness k = K_P·(4096/2π)·τ_stall/885 and the motor line's damping c = τ_stall/ω_0,
    whether ServoPid applies the law or the plant's implicit PD actuators do — at the
    shipped 5 ms step too, with the goal read ``command_lead_s`` ahead as the swim
    diagram's source reads it."""
    scenario = load_scenario(scenario_text=f"""{{
        tail: {{link_lengths_m: [0.1], fin_chord_m: 0.05}},
        servo: {{p_gains: [800], i_gains: [0], d_gains: [0], pd_in_plant: {str(pd_in_plant).lower()}}},
        driver: !SimulatedTail {{time_step_s: {time_step_s}}},
        hydro: {{enable_drag: false, enable_thrust: false}}}}""")
    station, parts = MakeTailStation(scenario)
    builder = DiagramBuilder()
    tail = builder.AddSystem(station)
    f, amplitude = 1.0, 0.2
    w = 2 * np.pi * f
    sine = builder.AddSystem(Sine([amplitude], [w], [w * command_lead_s(scenario)[0]]))
    builder.Connect(sine.get_output_port(0), tail.GetInputPort(ports.POSITION))
    logger = LogVectorOutput(tail.GetOutputPort(ports.POSITION_MEASURED), builder, 1e-3)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(6.0)
    log = logger.FindLog(simulator.get_context())
    t, q = log.sample_times(), log.data()[0]
    last = t >= 4.0
    basis = np.stack([np.sin(w * t[last]), np.cos(w * t[last])], axis=1)
    (a_sin, a_cos), *_ = np.linalg.lstsq(basis, q[last], rcond=None)
    design = tail_design_from(scenario)
    mass, com, inertia = design.link_inertial(0)
    I = inertia[2, 2] + mass * (com[0] ** 2 + com[1] ** 2)
    k = dynamixel_to_si_gains([servo.ServoGains(800)])[0][0]
    c = 4.1 / servo.NO_LOAD_SPEED_RAD_S
    response = k / (k - I * w**2 + 1j * w * c)
    assert np.hypot(a_sin, a_cos) / amplitude == pytest.approx(abs(response), rel=0.01)
    assert np.arctan2(a_cos, a_sin) == pytest.approx(np.angle(response), abs=np.deg2rad(1.0))
