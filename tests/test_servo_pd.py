"""The servos' PD law without a constraint solve (``driver.servo_pd: damping``) against
SAP's PD actuators (issue 26, deliverable 1): the same equations below the effort clamp,
the clamp checked at every step, and a run that reaches it redone with SAP."""

import numpy as np
import pytest
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput, TrajectorySource

from fishdrake import ports
from fishdrake.controllers import AddServoDesiredState, servo_torque_from_log
from fishdrake.scenario import load_scenario
from fishdrake.simulate import commensurate_scenario, run
from fishdrake.station import (command_lead_s, drive_trajectory, servo_pid_from, set_plant_pd_gains,
                               tail_design_from)
from fishdrake.tail_model import make_tail_urdf

# The three species, a free run and the trevally at 1.3× amplitude (its caudal servo asks for 3.55 N·m of 4.1).
CASES = {"trevally": ("trevally", "duration_s: 4"), "butterfish": ("butterfish", "duration_s: 4"),
         "boxfish": ("boxfish", "duration_s: 4"), "trevally_free": ("trevally_free", "duration_s: 4"),
         "trevally_amplitude_1.3": ("trevally", "duration_s: 4, amplitude_scale: 1.3"),
         "trevally_integral": ("trevally", "duration_s: 4, servo: {i_gains: [1000, 1000, 1000]}")}
SUMMARY_FIGURES = ("mean_thrust_n", "max_thrust_n", "min_thrust_n", "mean_lighthill_thrust_n", "steady_speed_m_s")


def _run(name, text, servo_pd, path="full"):
    scenario = load_scenario(scenario_name=name, scenario_text=f"{{{text}, driver: !SimulatedTail {{servo_pd: {servo_pd}}}}}")
    return run(scenario, path=path)


@pytest.mark.parametrize("case", sorted(CASES))
def test_damping_formulation_equals_saps_pd(case):
    """Below the clamp the two formulations solve the same equations: every logged joint
    angle, rate and load-cell sample, and every summary figure, equal within 1e-12."""
    damping, sap = (_run(*CASES[case], servo_pd) for servo_pd in ("damping", "sap"))
    assert (damping.summary.servo_pd, sap.summary.servo_pd) == ("damping", "sap")
    assert damping.summary.servo_torque_peak_nm < tail_design_from(damping.scenario).effort_limit_nm
    for signal in (ports.POSITION_MEASURED, ports.VELOCITY_MEASURED, ports.THRUST_MEASURED, "swim_state"):
        np.testing.assert_allclose(damping.logs[signal], sap.logs[signal], rtol=0, atol=1e-12, err_msg=signal)
    for name in SUMMARY_FIGURES:
        assert getattr(damping.summary, name) == pytest.approx(getattr(sap.summary, name), rel=1e-12, abs=1e-15), name
    assert damping.summary.servo_torque_peak_nm == pytest.approx(sap.summary.servo_torque_peak_nm, rel=1e-12)


def _sap_chain(scenario):
    """The tail on the rig with SAP's PD actuators and nothing else, logging at every step
    the goal, the plant state and the plant's net actuation (what the actuators applied)."""
    h = scenario.driver.time_step_s
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(time_step=h, discrete_contact_approximation="sap"), builder)
    (model,) = Parser(plant).AddModelsFromString(make_tail_urdf(tail_design_from(scenario)), "urdf")
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("tail_base"))
    plant.mutable_gravity_field().set_gravity_vector([0, 0, 0])
    controller = servo_pid_from(scenario)
    set_plant_pd_gains(plant, controller, scenario.driver.servo_scheme, "sap")
    plant.Finalize()
    n = plant.num_positions()
    source = builder.AddSystem(TrajectorySource(drive_trajectory(scenario, command_lead_s(scenario))))
    _, desired = AddServoDesiredState(builder, source.get_output_port(), plant.get_state_output_port(), n, h)
    builder.Connect(desired, plant.get_desired_state_input_port(model))
    zero = builder.AddSystem(ConstantVectorSource(np.zeros(n)))
    builder.Connect(zero.get_output_port(), plant.get_actuation_input_port())
    loggers = [LogVectorOutput(port, builder, h) for port in (source.get_output_port(), plant.get_state_output_port(),
                                                              plant.get_net_actuation_output_port())]
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(scenario.duration_s)
    goals, state, applied = (logger.FindLog(simulator.get_context()).data().T for logger in loggers)
    return controller, goals, state[:, :n], state[:, n:], applied


@pytest.mark.parametrize("text", ["amplitude_scale: 1.3", "frequency_hz: 2.5"], ids=["below_clamp", "saturating"])
def test_servo_torque_from_log_is_what_saps_actuators_apply(text):
    """The law's torque rebuilt from the every-step log (what ``run`` checks against the
    clamp) is, clamped at the effort limit, the net actuation SAP's PD actuators applied
    over each step (Drake reports step k's at t_k+1)."""
    scenario = commensurate_scenario(load_scenario(scenario_name="trevally", scenario_text=f"{{duration_s: 3, {text}}}"))
    controller, goals, q, v, applied = _sap_chain(scenario)
    torque = servo_torque_from_log(goals, q, v, controller.plant_pd_gains(), scenario.driver.time_step_s)
    limit = tail_design_from(scenario).effort_limit_nm
    np.testing.assert_allclose(np.clip(torque, -limit, limit), applied[1:], rtol=0, atol=1e-10)
    reached = np.abs(torque).max() > limit
    assert reached == (text == "frequency_hz: 2.5")  # in air the chain saturates at 2.5 Hz, in water at 1.6


def test_a_drive_that_reaches_the_clamp_is_redone_with_sap():
    """At 1.6 Hz the caudal servo asks for more than its 4.1 N·m stall torque: the default
    run notices, redoes itself with SAP's clamped PD and says so; its answer is SAP's."""
    default = run(load_scenario(scenario_name="trevally", scenario_text="{duration_s: 4, frequency_hz: 1.6}"),
                  path="full")
    sap = _run("trevally", "duration_s: 4, frequency_hz: 1.6", "sap")
    assert default.summary.servo_pd == "sap"
    assert default.scenario.driver.servo_pd == "sap"
    assert "effort clamp" in default.summary.notes[0] and "servo_pd: sap" in default.summary.notes[0]
    assert default.summary.servo_torque_peak_nm > 4.1
    for signal in (ports.POSITION_MEASURED, ports.THRUST_MEASURED):
        np.testing.assert_array_equal(default.logs[signal], sap.logs[signal])
    for name in SUMMARY_FIGURES:
        assert getattr(default.summary, name) == getattr(sap.summary, name), name


def test_unknown_servo_pd_formulation_is_refused():
    with pytest.raises(ValueError, match=r"driver.servo_pd.*'constraint'.*damping, sap"):
        load_scenario(scenario_name="trevally", scenario_text="{driver: !SimulatedTail {servo_pd: constraint}}")
