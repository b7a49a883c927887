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
from fishdrake.station import (MakeSwimDiagram, MakeTailStation, command_lead_s, drive_trajectory, servo_pid_from, set_plant_pd_gains,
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
    # 4 s runs, one a drive the servos saturate on: the formulations compared, not a summary window
    return run(scenario, path=path, window_periods=0, max_joint_speed_rad_s=float("inf"))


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
                  path="full", window_periods=0, max_joint_speed_rad_s=float("inf"))
    sap = _run("trevally", "duration_s: 4, frequency_hz: 1.6", "sap")
    assert default.summary.servo_pd == "sap"
    assert default.scenario.driver.servo_pd == "sap"
    assert "effort clamp" in default.summary.servo_pd_reason and "servo_pd: sap" in default.summary.servo_pd_reason
    assert default.summary.servo_torque_peak_nm > 4.1
    for signal in (ports.POSITION_MEASURED, ports.THRUST_MEASURED):
        np.testing.assert_array_equal(default.logs[signal], sap.logs[signal])
    for name in SUMMARY_FIGURES:
        assert getattr(default.summary, name) == getattr(sap.summary, name), name


def test_unknown_servo_pd_formulation_is_refused():
    with pytest.raises(ValueError, match=r"driver.servo_pd.*'constraint'.*damping, sap"):
        load_scenario(scenario_name="trevally", scenario_text="{driver: !SimulatedTail {servo_pd: constraint}}")


def test_a_sampled_discrete_plant_hands_later_updates_its_new_state():
    """What ``ServoPid(update_sees_next_state=True)`` (the station's) relies on: a system's
    discrete update at t_k beside a discrete MultibodyPlant with sampled output ports reads
    the plant's state after the plant's own update at t_k, x[k+1] — a ZeroOrderHold of the
    state shows at t_k the state of t_k. If Drake changes this, the integral's tick is off
    by a step and this fails (with unsampled ports the hold lags by one step)."""
    from pydrake.multibody.tree import RevoluteJoint, SpatialInertia, UnitInertia
    from pydrake.systems.primitives import ZeroOrderHold

    h = 0.01
    for sampled in (True, False):
        builder = DiagramBuilder()
        plant, _ = AddMultibodyPlant(MultibodyPlantConfig(time_step=h, use_sampled_output_ports=sampled), builder)
        body = plant.AddRigidBody("body", SpatialInertia(1.0, np.zeros(3), UnitInertia(1, 1, 1)))
        joint = plant.AddJoint(RevoluteJoint("joint", plant.world_frame(), body.body_frame(), [0, 0, 1]))
        plant.AddJointActuator("motor", joint)
        plant.mutable_gravity_field().set_gravity_vector([0, 0, 0])
        plant.Finalize()
        torque = builder.AddSystem(ConstantVectorSource([1.0]))
        builder.Connect(torque.get_output_port(), plant.get_actuation_input_port())
        hold = builder.AddSystem(ZeroOrderHold(h, 2))
        builder.Connect(plant.get_state_output_port(), hold.get_input_port())
        simulator = Simulator(builder.Build())
        simulator.AdvanceTo(4 * h)
        context = simulator.get_context()
        q = plant.GetPositions(plant.GetMyContextFromRoot(context))[0]
        held = hold.get_output_port().Eval(hold.GetMyContextFromRoot(context))[0]
        # q[k] = h²·Σ_{j≤k} j for a unit torque on a unit inertia: q[4] = 10 h², q[3] = 6 h².
        assert q == pytest.approx(10 * h**2, rel=1e-9)
        assert held == pytest.approx((10 if sampled else 6) * h**2, rel=1e-9), sampled


def _system_names(diagram):
    return {system.get_name() for system in diagram.GetSystems()}


@pytest.mark.parametrize("text, controller", [("", False), ("servo: {i_gains: [1000, 1000, 1000]}", True)],
                         ids=["no_integral", "integral"])
def test_a_simulated_run_builds_only_what_its_dynamics_need(text, controller):
    """Issue 26, deliverable 2: the swim diagram's simulated station has no RigLoadCell and,
    without an I term, no ServoPid; the station built alone keeps every contract port."""
    scenario = load_scenario(scenario_name="trevally", scenario_text=f"{{duration_s: 1, {text}}}")
    swim = MakeSwimDiagram(scenario)
    names = _system_names(swim.station)
    assert "load_cell" not in names and ("servo_pid" in names) == controller
    assert not swim.station.HasOutputPort(ports.THRUST_MEASURED)
    station, parts = MakeTailStation(scenario)
    assert {"load_cell", "servo_pid"} <= _system_names(station)
    for port in (ports.THRUST_MEASURED, ports.CURRENT_MEASURED, "sim.pwm"):
        assert station.HasOutputPort(port), port
    with pytest.raises(ValueError, match=r"outputs = 'some' is not allowed; choose one of all, dynamics"):
        MakeTailStation(scenario, outputs="some")


@pytest.mark.parametrize("name", ["trevally", "trevally_free"])
def test_a_lean_station_with_live_plant_ports_runs_the_sampled_stations_motion(name):
    """A lean station with no ServoPid runs its plant with live output ports (nothing is
    stored per step); its loads' one-step history is then one sample back in the step
    history, not two (``step_history.plant_state_lag``), and every step's plant state and
    loads equal the sampled build's within 1e-12 over 2 s: the same motion, cheaper."""
    from fishdrake.station import SwimDiagram

    scenario = commensurate_scenario(load_scenario(scenario_name=name, scenario_text="{duration_s: 2}"))
    h = scenario.driver.time_step_s
    logs = {}
    for sampled in (True, False):
        builder = DiagramBuilder()
        station, parts = MakeTailStation(scenario, outputs="dynamics", sampled_ports=sampled)
        assert parts.plant.has_sampled_output_ports() == sampled
        builder.AddSystem(station)
        source = builder.AddSystem(TrajectorySource(drive_trajectory(scenario, command_lead_s(scenario))))
        builder.Connect(source.get_output_port(), station.GetInputPort(ports.POSITION))
        loggers = [LogVectorOutput(station.GetOutputPort(port), builder, h) for port in ("sim.state", "sim.hydrodynamics")]
        diagram = builder.Build()
        simulator = Simulator(diagram)
        SwimDiagram(diagram, station, parts, source, None, {}, scenario).set_initial_state(simulator.get_mutable_context())
        simulator.AdvanceTo(scenario.duration_s)
        logs[sampled] = [logger.FindLog(simulator.get_context()).data() for logger in loggers]
    for live, sampled in zip(logs[False], logs[True]):
        assert live.shape == sampled.shape and live.shape[1] > 1.9 / h
        assert np.max(np.abs(sampled)) > 0.1  # the tail moved
        np.testing.assert_allclose(live, sampled, rtol=0, atol=1e-12)
