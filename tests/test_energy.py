"""Issue 30: the energy account — the motor's electrical model, a single joint against its
closed form, and the whole-period energy balances of simulated runs."""

import numpy as np
import pytest

from fishdrake import energy, ports, servo
from fishdrake.scenario import load_scenario
from fishdrake.simulate import run


def test_motor_constants_follow_from_the_e_manuals_stall_figures():
    """R = V/I_stall at ω = 0, K_e = K_t in SI, and the friction that brings the ideal
    motor's free speed down to the manual's 46 rpm."""
    e = energy.MotorElectrics()
    assert e.resistance_ohm == pytest.approx(12.0 / 2.3)
    assert e.back_emf_v_s == pytest.approx(4.1 / 2.3)
    assert e.ideal_no_load_speed_rad_s * 60 / (2 * np.pi) == pytest.approx(12.0 / (4.1 / 2.3) * 60 / (2 * np.pi))
    assert e.ideal_no_load_speed_rad_s * 60 / (2 * np.pi) == pytest.approx(64.28, abs=0.01)  # vs 46 rpm
    assert e.friction_nm_s == pytest.approx(4.1 / (46 * 2 * np.pi / 60) - (4.1 / 2.3) ** 2 / (12 / 2.3))
    # The winding and the friction make the servo law's torque–speed line: at no load
    # (τ = 0, duty 1) the shaft turns at the manual's ω₀, at stall the current is I_stall.
    assert energy.winding_current_a(1.0, 0.0, e) == pytest.approx(2.3)
    omega0 = servo.NO_LOAD_SPEED_RAD_S
    assert e.torque_constant_nm_a * energy.winding_current_a(1.0, omega0, e) - e.friction_nm_s * omega0 == \
        pytest.approx(0.0, abs=1e-12)
    # K_e = V/ω₀ leaves no friction; beyond it the friction would be negative: refused.
    assert energy.MotorElectrics(back_emf_constant_v_s=12.0 / omega0).friction_nm_s == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(ValueError, match=r"back_emf_constant_v_s = 3.0 must be in \(0, 2.49"):
        energy.MotorElectrics(back_emf_constant_v_s=3.0)
    with pytest.raises(ValueError, match=r"supply_voltage_v = 0 must be finite and > 0 V"):
        energy.MotorElectrics(supply_voltage_v=0)


def test_servo_powers_balance_on_the_servo_laws_torque_speed_line():
    """At any duty and speed, with τ from ``servo.motor_torque`` (the law, written
    separately), duty·V·i = R·i² + b·ω² + τ·ω and the standby draw comes on top."""
    rng = np.random.default_rng(30)
    duty, omega = rng.uniform(-1, 1, 200), rng.uniform(-6, 6, 200)
    torque = servo.motor_torque(duty * servo.PWM_LIMIT, omega)
    p = energy.servo_powers(duty, torque, omega)
    np.testing.assert_allclose(p["electrical"], p["copper"] + p["friction"] + p["standby"] + p["mechanical"],
                               rtol=0, atol=1e-12)
    assert np.all(p["standby"] == pytest.approx(12 * 0.040))
    assert np.all(p["copper"] >= 0) and np.all(p["friction"] >= 0)


def test_one_joint_against_its_closed_form():
    """A servo driving θ = A·sin Ωt exactly against an inertia and a linear water damper:
    the period means of every power from the per-instant functions (the duty the servo
    law needs for that torque) equal the hand-derived closed form."""
    amplitude, f, inertia, damping = np.deg2rad(30.0), 0.75, 4.5e-4, 0.02
    t = np.linspace(0.0, 1 / f, 20001)[:-1]
    w = 2 * np.pi * f
    omega = amplitude * w * np.cos(w * t)
    torque = -inertia * amplitude * w**2 * np.sin(w * t) + damping * omega
    duty = (torque + servo.STALL_TORQUE_NM / servo.NO_LOAD_SPEED_RAD_S * omega) / servo.STALL_TORQUE_NM
    p = energy.servo_powers(duty, torque, omega)
    closed = energy.harmonic_joint_means(amplitude, f, inertia, damping)
    for name, value in p.items():
        assert np.mean(value) == pytest.approx(closed[name], rel=1e-9), name
    # By hand for these numbers: ⟨τω⟩ = ½·0.02·(0.5236·4.712)² = 60.9 mW.
    assert closed["mechanical"] == pytest.approx(0.5 * 0.02 * (np.deg2rad(30) * 1.5 * np.pi) ** 2, rel=1e-12)


CASES = {"trevally": ("trevally", ""), "butterfish": ("butterfish", ""), "boxfish": ("boxfish", ""),
         "trevally_free": ("trevally_free", ""),
         # 1.6 Hz: the caudal servo asks for more than its stall torque; the run is redone with SAP's clamp.
         "trevally_saturating": ("trevally", ", frequency_hz: 1.6")}


@pytest.mark.parametrize("case", sorted(CASES))
def test_energy_balances_close_over_whole_periods(case):
    """Over the window's whole periods: mechanical = into the water + ΔKE within 1 % of the
    mean shaft power (the boxfish's mean, 0.6 µW of a 0.7 mW swing, within 1 % of the swing
    ⟨Σ|τ·ω|⟩ instead), and electrical = mechanical + copper + friction + standby."""
    name, text = CASES[case]
    scenario = load_scenario(scenario_name=name, scenario_text=f"{{duration_s: 10{text}}}")
    result = run(scenario, window_periods=3, max_joint_speed_rad_s=float("inf"))
    account = result.summary.energy
    if case == "trevally_saturating":
        assert result.summary.servo_pd == "sap" and result.summary.servo_torque_peak_nm > 4.1
    if case == "boxfish":
        assert account["mechanical_power_w"] < 1e-5 < account["mechanical_power_swing_w"]
        assert abs(account["mechanical_balance_residual_of_swing_percent"]) < 1.0
    else:
        assert abs(account["mechanical_balance_residual_percent"]) < 1.0
    assert abs(account["electrical_balance_residual_percent"]) < 1e-6
    assert account["electrical_power_w"] > account["mechanical_power_w"] > 0
    assert account["electrical_power_w"] == pytest.approx(sum(account["electrical_power_per_joint_w"]), rel=1e-12)
    # Every servo draws its standby current, all the time.
    assert account["standby_power_w"] == pytest.approx(3 * 12 * 0.040, rel=1e-12)
    if scenario.coupling == "free":
        assert 0 < account["froude_efficiency"] < 1
        assert account["cost_of_transport"] == pytest.approx(
            account["electrical_power_w"] / (account["swimmer_mass_kg"] * 9.81 * account["speed_m_s"]), rel=1e-12)
    else:
        assert account["useful_power_w"] == 0.0 and account["froude_efficiency"] == 0.0


def test_derived_pwm_carries_the_servos_i_term():
    """Issue 26's gap: the reported PWM and current include the I term. Against the PID
    law with ∫e integrated independently on the log grid (trapezoid over the logged error)."""
    from scipy.integrate import cumulative_trapezoid

    from fishdrake.simulate import reference_positions  # noqa: F401  (the drive the goals follow)
    from fishdrake.station import command_lead_s, desired_trajectory, servo_gains_from
    from fishdrake.trajectory_source import ramped_state

    scenario = load_scenario(scenario_name="trevally",
                             scenario_text="{duration_s: 4, servo: {i_gains: [1000, 1000, 1000]}}")
    result = run(scenario, path="full", window_periods=0)
    logs = result.logs
    t = logs.time_s
    error = logs[ports.POSITION_COMMANDED] - logs[ports.POSITION_MEASURED]
    integral = cumulative_trapezoid(error, t, axis=0, initial=0.0) + error[:1] * t[0]
    trajectory = desired_trajectory(scenario)
    n, lead = trajectory.num_joints, command_lead_s(scenario)
    rate = np.stack([ramped_state(trajectory, scenario.ramp_s, t + lead[j])[:, n + j] for j in range(n)], axis=1)
    gains = servo_gains_from(scenario)
    expected = servo.pid_pwm(error, rate - logs[ports.VELOCITY_MEASURED], integral, gains)
    without = servo.pid_pwm(error, rate - logs[ports.VELOCITY_MEASURED], np.zeros_like(error), gains)
    i_part = np.abs(expected - without).max(axis=0)
    assert np.all(i_part > 5.0)  # PWM units: the I term matters on every joint by the end
    np.testing.assert_allclose(logs["sim.pwm"], expected, rtol=0, atol=0.02 * i_part.max())
    np.testing.assert_allclose(
        logs[ports.CURRENT_MEASURED],
        servo.motor_current(servo.motor_torque(logs["sim.pwm"], logs[ports.VELOCITY_MEASURED]), servo.ServoParams(),
                            logs[ports.VELOCITY_MEASURED]), rtol=1e-12)
    # The winding current of the energy model (fishdrake.energy) plus the standby draw.
    e = energy.MotorElectrics()
    assert servo.ServoParams().friction_nm_s == pytest.approx(e.friction_nm_s, rel=1e-12)
    duty, omega = logs["sim.pwm"] / servo.PWM_LIMIT, logs[ports.VELOCITY_MEASURED]
    winding = energy.winding_current_a(duty, omega, e)
    np.testing.assert_allclose(logs[ports.CURRENT_MEASURED], winding + np.sign(winding) * 0.040, rtol=1e-9, atol=1e-12)


def test_the_study_and_the_swim_diagram_agree_on_a_drives_power():
    """The link study's power (the chain's inverse dynamics of the drive, ``study.energy``)
    against the swim diagram's account of the same drive on the Drake plant: two separate
    models of the same tail, within 1 % (the diagram's servos track with a few per cent of
    amplitude error); a still tail draws the three servos' standby alone."""
    from fishdrake.species import get_species
    from fishdrake.station import virtual_mass_from
    from fishdrake.study.energy import drive_servo_powers
    from fishdrake.tail_model import TailDesign
    from fishdrake.waves import HarmonicDrive

    scenario = load_scenario(scenario_name="trevally", scenario_text="{duration_s: 8}")
    account = run(scenario, window_periods=3).summary.energy
    study = drive_servo_powers(TailDesign().link_lengths_m, get_species("trevally").drive, virtual_mass_from(scenario))
    for name in ("electrical", "copper", "friction", "standby"):
        assert study[name] == pytest.approx(account[f"{name}_power_w"], rel=0.01), name
    assert study["mechanical"] == pytest.approx(account["mechanical_power_w"], rel=0.02)
    still = drive_servo_powers(TailDesign().link_lengths_m, HarmonicDrive(np.zeros(3), np.zeros(3), 0.75), 0.6)
    assert still["electrical"] == pytest.approx(3 * 12 * 0.040, rel=1e-12)
    assert still["copper"] == still["friction"] == still["mechanical"] == 0.0


def test_speed_per_watt_ranks_designs_by_speed_over_electrical_input():
    """The study's "speed_per_watt" recommendation key: the design's speed over its
    electrical input, kept on the design for the paragraph."""
    from types import SimpleNamespace

    from fishdrake.species import get_species
    from fishdrake.study.answer import _key
    from fishdrake.study.energy import drive_servo_powers
    from fishdrake.study.measures import check_drive
    from fishdrake.tail_model import TailDesign

    lengths, drive = TailDesign().link_lengths_m, get_species("trevally").drive
    check = check_drive(lengths, drive, virtual_mass_kg_m=0.63)
    design = SimpleNamespace(lengths_m=lengths, drive=drive, check=check)
    result = SimpleNamespace(virtual_mass_kg_m=0.63)
    value = _key("speed_per_watt", result, design)
    assert value == design.speed_per_watt == pytest.approx(
        check.speed_m_s / drive_servo_powers(lengths, drive, 0.63)["electrical"], rel=1e-12)
    assert _key("speed", result, design) == check.speed_m_s
