"""Diagram builders: the simulated tail station and the whole swim diagram.

``MakeTailStation(scenario)`` is the tail in its tank — servo controllers, the
MultibodyPlant tail, the hydrodynamic force systems and the load cell — exporting the
station ports of ``fishdrake.ports`` (the hardware interface exports the same ones).
Tethered, the tail's base is welded to the world (the rig). Free (``coupling: free``), it
is welded to a forebody on a free base joint in the same plant (``add_swimmer``): the
plant then integrates the whole swimmer and ``SwimmingTailHydrodynamics`` puts the water's
loads on the tail and the body; the load cell reads the weld between them.

``MakeSwimDiagram(scenario)`` wires::

    drive (TrajectorySource) ──position──► tail station ──thrust_measured──► SwimDynamics

with loggers on every signal a report or plot needs. In a simulated run nothing is in the
loop that the dynamics does not need: the station is built with ``outputs="dynamics"``,
without the ``RigLoadCell`` (the load cell is derived after the run from the every-step
log) and, when the plant runs the servos' P and D with no I term, without ``ServoPid``
(PWM and current are derived too). ``MakeTailStation(scenario)`` alone, the rig, and a
tethered ``SwimDynamics`` put in the loop on request build every port.

``SwimDynamics`` runs in the loop on the rig (a virtual swimmer fed by the load cell, its
speed sent back as the flow) and, for a tethered simulation, after the run from the logged
thrust; the simulated free swimmer is the station's own plant.
"""

from dataclasses import dataclass, field

import numpy as np
from pydrake.multibody.parsing import Parser
from pydrake.multibody.tree import PdControllerGains
from pydrake.multibody.plant import (AddMultibodyPlant, MultibodyPlantConfig)
from pydrake.systems.controllers import PidController
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import (Adder, ConstantVectorSource, MatrixGain, Demultiplexer, LogVectorOutput,
                                        Saturation, TrajectorySource)
from pydrake.trajectories import PiecewisePolynomial

from fishdrake import ports, servo
from fishdrake.controllers import (SERVO_PD_FORMULATIONS, AddServoDesiredState, ServoPid, dynamixel_to_si_gains,
                                  goal_lead_steps, plant_damping_split, plant_pd_split)
from fishdrake.forces import DragPanel, RigLoadCell, SwimmingTailHydrodynamics, TailHydrodynamics, split_port
from fishdrake.hydrodynamics import virtual_mass_per_length
from fishdrake.scenario import HardwareTail, SimulatedTail, validate_scenario
from fishdrake.step_history import AddStepHistory, plant_state_lag
from fishdrake.swim_dynamics import SwimDynamics, SwimParams
from fishdrake.tail_model import TailDesign, joint_name, link_name, make_tail_urdf
# desired_trajectory lives beside the source that plays it; imported here for its callers.
from fishdrake.trajectory_source import desired_trajectory, ramped_state, wave_joint_table  # noqa: F401


STATION_OUTPUTS = ("all", "dynamics")  # MakeTailStation's ``outputs``


def tail_design_from(scenario):
    """The ``TailDesign`` of the scenario's ``tail`` section."""
    tail = scenario.tail
    return TailDesign(link_lengths_m=tuple(tail.link_lengths_m), link_height_m=tail.link_height_m,
                      fin_chord_m=tail.fin_chord_m, fin_width_m=tail.fin_width_m)


def virtual_mass_from(scenario):
    """m [kg/m]: the scenario's value, or eq. (21), m = C_m·πρb²/4 with the fin's width b
    and C_m from ``hydro.calibration`` (``calibration_table.coefficient_for``: the joint
    fit, the species' own fit, or β)."""
    from fishdrake.calibration_table import coefficient_for

    hydro = scenario.hydro
    if hydro.virtual_mass_kg_m is not None:
        return float(hydro.virtual_mass_kg_m)
    coefficient, _ = coefficient_for(hydro, scenario.species)
    return virtual_mass_per_length(scenario.tail.fin_width_m, hydro.water_density_kg_m3, coefficient)


def drag_panels(design, hydro):
    """One panel per link shell and one for the caudal fin (on the last link). The fin's
    normal coefficient is ``hydro.fin_normal_cd`` (0 by default: the reactive term is the
    fin's normal force), so by default its panel carries the skin friction alone."""
    panels = []
    for i, length in enumerate(design.link_lengths_m):
        last = i == design.num_links - 1
        shell_end = length - design.fin_chord_m if last else length
        span = shell_end
        panels.append(DragPanel(link_name(i), 0.0, shell_end, span * design.link_height_m,
                                2 * span * (design.link_height_m + design.link_width_m),
                                hydro.link_normal_cd, hydro.link_axial_cd))
    panels.append(DragPanel(link_name(design.num_links - 1), design.link_lengths_m[-1] - design.fin_chord_m,
                            design.link_lengths_m[-1], design.fin_chord_m * design.fin_width_m,
                            2 * design.fin_chord_m * design.fin_width_m,
                            hydro.fin_normal_cd, hydro.fin_axial_cd))
    return panels


def servo_gains_from(scenario):
    """The scenario's servo gains as one ``servo.ServoGains`` per joint (Dynamixel units)."""
    s = scenario.servo
    return tuple(servo.ServoGains(int(p), int(i), int(d)) for p, i, d in zip(s.p_gains, s.i_gains, s.d_gains))


def servo_pid_from(scenario):
    """The scenario's Dynamixel controller (gains, derivative unit, PD split, period)."""
    params = servo.ServoParams(derivative_time_unit_s=scenario.servo.derivative_time_unit_s)
    # The station's discrete plant samples its output ports: the integral's tick reads x[k+1].
    return ServoPid(servo_gains_from(scenario), params, scenario.driver.time_step_s,
                    pd_in_plant=scenario.servo.pd_in_plant, update_sees_next_state=True)


def set_plant_pd_gains(plant, controller, scheme="trapezoidal", formulation="sap"):
    """Gives the plant the controller's P and D law when the plant runs it
    (``ServoPid.pd_in_plant``; the split is ``controllers.plant_pd_split``'s for
    ``scheme``), and its joints their implicit share of the back-EMF damping.
    ``formulation`` (``controllers.SERVO_PD_FORMULATIONS``): "sap" makes the joint
    actuators PD-controlled (SAP solves them, inside the effort clamp); "damping" adds the
    law's implicit part K_d' + h·K_p to the joints' damping and lifts the actuators'
    effort limit (the caller feeds τ_ff, ``AddServoDesiredState(feedforward_gains=…)``,
    and checks the clamp). Returns the explicit damping per joint [N·m·s/rad] the station
    applies beside the water's loads (zeros when the plant does not run the law). Call
    before ``plant.Finalize()``."""
    if formulation not in SERVO_PD_FORMULATIONS:
        raise ValueError(f"servo PD formulation {formulation!r} is not allowed; choose one of "
                         f"{', '.join(SERVO_PD_FORMULATIONS)}")
    n = len(controller.gains)
    explicit = np.zeros(n)
    if not controller.pd_in_plant:
        return explicit
    for i, (kp, kd) in enumerate(controller.plant_pd_gains()):
        joint = plant.GetJointByName(joint_name(i))
        actuator = plant.GetJointActuatorByName(f"{joint_name(i)}_servo")
        if formulation == "damping":
            _, implicit, explicit[i] = plant_damping_split(kp, kd, joint.default_damping(), plant.time_step(), scheme)
            actuator.set_effort_limit(np.inf)  # Drake would clamp τ_ff alone; the run checks the whole law
        else:
            kp_plant, kd_plant, implicit, explicit[i] = plant_pd_split(kp, kd, joint.default_damping(), scheme)
            actuator.set_controller_gains(PdControllerGains(p=kp_plant, d=kd_plant))
        joint.set_default_damping(implicit)
    return explicit


def servo_feedforward_gains(controller, scheme="trapezoidal"):
    """(K_p', K_d') per joint [N·m/rad, N·m·s/rad] of formulation "damping"'s τ_ff."""
    split = [plant_pd_split(kp, kd, 0.0, scheme) for kp, kd in controller.plant_pd_gains()]
    return np.array([s[0] for s in split]), np.array([s[1] for s in split])


def servo_pd_formulation(scenario, override=None):
    """The servo PD formulation a simulated station builds: ``override`` or the
    scenario's ``driver.servo_pd`` ("" for a station whose plant does not run the law:
    the explicit ServoPid, the "pid" controller, the rig)."""
    if not isinstance(scenario.driver, SimulatedTail) or scenario.servo.controller != "dynamixel" \
            or not scenario.servo.pd_in_plant:
        return ""
    return scenario.driver.servo_pd if override is None else override


def swim_params_from(scenario):
    """SwimParams of the scenario's swim block, with the hydro block's water density."""
    s = scenario.swim
    return SwimParams(body_mass_kg=s.body_mass_kg, X_am_kg=s.X_am_kg, Y_am_kg=s.Y_am_kg, N_am_kg_m2=s.N_am_kg_m2,
                      J_bz_kg_m2=s.J_bz_kg_m2, drag_coefficient=s.drag_coefficient,
                      reference_area_m2=s.reference_area_m2, water_density_kg_m3=scenario.hydro.water_density_kg_m3,
                      cross_flow_cd=s.cross_flow_cd, lateral_area_m2=s.lateral_area_m2,
                      lateral_length_m=s.lateral_length_m, linear_damping_speed_m_s=s.linear_damping_speed_m_s,
                      center_of_mass_ahead_m=s.center_of_mass_ahead_m)


def joint_inertias_kg_m2(design):
    """Each joint's inertia about its axis with the chain straight: links i…N by the
    parallel-axis theorem [kg·m²] (what sets the servo loop's natural frequency)."""
    lengths = np.asarray(design.link_lengths_m)
    inertias = []
    for i in range(design.num_links):
        total, offset = 0.0, 0.0
        for k in range(i, design.num_links):
            mass, com, inertia = design.link_inertial(k)
            total += inertia[2, 2] + mass * (offset + com[0]) ** 2
            offset += lengths[k]
        inertias.append(total)
    return np.array(inertias)


def command_lead_s(scenario):
    """How far ahead of the plant's time each joint's goal position is sampled [s].

    A discrete plant applies the goal read at t_k over the step to t_k+1, and its
    implicit PD law holds q at t_k+1 to it; read at t_k, every goal would be a step late
    (0.5° of phase at 5 ms and 0.75 Hz, a bias that shrinks only with the step). The
    drive is known in advance, so the source hands the simulated station the goal for
    t_k + h·lead, the lead in steps being ``driver.command_lead_steps`` or, unset, the
    controller's own (``controllers.goal_lead_steps``: 1 for the plant's implicit PD, 0
    for an explicit law). The rig has no such offset: its servos take each goal when it
    arrives."""
    n = len(scenario.tail.link_lengths_m)
    driver = scenario.driver
    if not isinstance(driver, SimulatedTail):
        return np.zeros(n)
    steps = driver.command_lead_steps
    if steps is None:
        steps = goal_lead_steps(scenario.servo.controller == "dynamixel" and scenario.servo.pd_in_plant,
                                driver.servo_scheme)
    return np.full(n, driver.time_step_s * steps)


def drive_trajectory(scenario, lead_s=0.0, end_s=None, samples_per_period=64):
    """The scenario's drive (``desired_trajectory``, faded in over ``ramp_s``) as a
    cubic-Hermite ``PiecewisePolynomial`` of the joint angles [rad] over [0, end_s]
    (default: the run plus one period), read ``lead_s`` ahead: its value at t is the
    drive at t + lead_s (one lead, or one per joint). Knots carry the drive's analytic rates, so the spline's error
    is O((2π/samples)⁴) — 1e-7 of the amplitude at 64 samples per period."""
    trajectory = desired_trajectory(scenario)
    period = trajectory.period_s
    end_s = scenario.duration_s + period if end_s is None else end_s
    # Knots every period/samples_per_period from 0 (past end_s), so the spline's small error
    # repeats with the drive: a periodic motion then repeats to round-off (simulate.run's
    # periodic path compares the state a period apart).
    count = max(int(np.ceil(end_s / period * samples_per_period - 1e-9)), 2) + 1
    times = np.arange(count) * (period / samples_per_period)
    n = trajectory.num_joints
    leads = np.broadcast_to(np.asarray(lead_s, dtype=float), (n,))
    states = np.empty((2 * n, count))
    for lead in np.unique(leads):
        joints = np.flatnonzero(leads == lead)
        block = ramped_state(trajectory, scenario.ramp_s, times + lead).T
        states[joints], states[n + joints] = block[joints], block[n + joints]
    return PiecewisePolynomial.CubicHermite(times, states[:n], states[n:])


@dataclass
class TailStationParts:
    """Handles into a built station, for tests and loggers (not needed to run it)."""

    plant: object = None
    controller: object = None
    hydrodynamics: object = None  # TailHydrodynamics: drag and Lighthill thrust
    load_cell: object = None
    swimmer: object = None  # the free swimmer's model instance (forebody and base joint), else None
    servo_pd: str = ""  # the servo PD formulation built ("damping", "sap"; "" if the plant does not run the law)
    step_history: object = None  # the StepHistory of the goals and states (exported as sim.step_history)


def add_swimmer(plant, swim_params, lateral_dynamics):
    """Puts the tail's base on a swimming body (coupling "free"): a forebody at the body's
    centre of mass G, x_g ahead of joint 1 (``SwimParams.center_of_mass_ahead_m``), welded
    to ``tail_base`` with its x axis forward (the rig's x turned by π), on a
    ``PlanarJoint`` (x, y, ψ of G in W) or, without sway and yaw, a ``PrismaticJoint``
    along W's x. The forebody's rigid inertia is m_b − X_am and J_bz − N_am (the rest of
    the added mass is a load, ``swim_dynamics.forebody_loads``), so the plant integrates
    eq. (22)–(24) for the whole swimmer, the tail's links carried by the body and pushing
    it back. Returns (model instance, weld of the tail's base). Call before Finalize."""
    from pydrake.math import RigidTransform, RotationMatrix
    from pydrake.multibody.tree import PlanarJoint, PrismaticJoint, SpatialInertia, UnitInertia

    swimmer = plant.AddModelInstance("swimmer")
    mass, yaw_inertia = swim_params.surge_mass, swim_params.yaw_inertia
    # Roll and pitch never move in the plane; any inertia that makes the body valid will do.
    unit = UnitInertia(0.5 * yaw_inertia / mass, 0.5 * yaw_inertia / mass, yaw_inertia / mass)
    forebody = plant.AddRigidBody("forebody", swimmer, SpatialInertia(mass, np.zeros(3), unit))
    weld = plant.WeldFrames(forebody.body_frame(), plant.GetFrameByName("tail_base"),
                            RigidTransform(RotationMatrix.MakeZRotation(np.pi),
                                           [-swim_params.center_of_mass_ahead_m, 0.0, 0.0]))
    if lateral_dynamics:
        plant.AddJoint(PlanarJoint("swim", plant.world_frame(), forebody.body_frame()))
    else:
        plant.AddJoint(PrismaticJoint("swim", plant.world_frame(), forebody.body_frame(), [1.0, 0.0, 0.0]))
    return swimmer, weld


def plant_ports_sampled(lean, idle_controller):
    """Whether the station's plant samples its output ports (``MultibodyPlantConfig``'s
    ``use_sampled_output_ports``). Sampled, the plant stores its reaction forces, contact
    results and accelerations at every step for its output ports, and its step is taken
    before the diagram's other updates at t_k, which then see x[k+1] (what ``ServoPid``'s
    integral tick and ``RigLoadCell`` are written for). Live, nothing is stored and the
    ports compute on demand: a lean station (``outputs="dynamics"``) with no ``ServoPid``
    in the loop reads only the plant's state, so it runs live (the tethered trevally's
    step 103 → 61 µs, the same figures: ``step_history.plant_state_lag`` keeps the loads'
    one-step history the same under either ordering)."""
    return not (lean and idle_controller)


def MakeTailStation(scenario, meshcat=None, servo_pd=None, outputs="all", sampled_ports=None):
    """The simulated tail station (see the module docstring). Returns (diagram, parts).

    ``outputs``: "all" (the default) builds every system behind the station contract's
    ports; "dynamics" builds only what the plant's step needs and what a run logs at
    every step (``MakeSwimDiagram``'s simulated runs, which derive the rest afterwards:
    ``simulate.signals_from_raw``, ``simulate.derived_signals``): no ``RigLoadCell``
    (``tail.thrust_measured``, ``sim.lateral_force``, ``sim.yaw_moment``,
    ``sim.body_force`` are then absent) and, when the plant runs P and D and there is no
    I term, no ``ServoPid`` (``tail.current_measured`` and ``sim.pwm`` absent). A user
    who wants one of those ports live builds the station with "all".

    The plant runs the servos' P and D law as ``servo_pd`` (default the scenario's
    ``driver.servo_pd``) says: "damping" (implicit joint damping plus a C++ feed-forward,
    no constraint for SAP, the actuators' effort limit lifted: ``simulate.run`` checks
    every step's |τ| and redoes a run that reached the clamp with "sap") or "sap" (the
    solver's clamped PD actuators). ``parts.servo_pd`` says which was built.

    ``sampled_ports``: whether the plant samples its output ports; default
    ``plant_ports_sampled`` (live only in a lean station with no ``ServoPid``, where the
    two give the same run and live is cheaper).

    Exported ports: the station contract of ``fishdrake.ports`` plus simulation-only
    ``sim.*`` outputs: ``sim.state`` (plant state), ``sim.lighthill_thrust`` (T [N]),
    ``sim.tip_state`` (x, y, ẋ, ẏ of the tip), ``sim.drag`` ((f_x, f_y, τ_z) per
    panel), ``sim.drag_power`` [W], ``sim.pwm`` (servo PWM), ``sim.body_poses``,
    ``sim.step_history`` (the goals, now and two steps back, and the states, now and one
    plant step back: ``fishdrake.step_history``, laid out by ``parts.step_history``); for the
    free swimmer also ``sim.swim_state`` (s = (x, y, ψ, u, v, r)), ``sim.swimmer_state``
    (its base joint's (q, v)) and ``sim.body_force`` (the load cell's force on the body).
    """
    validate_scenario(scenario)
    if outputs not in STATION_OUTPUTS:
        raise ValueError(f"outputs = {outputs!r} is not allowed; choose one of {', '.join(STATION_OUTPUTS)}")
    if not isinstance(scenario.driver, SimulatedTail):
        raise ValueError("MakeTailStation builds the simulated tail; this scenario's driver is "
                         f"{type(scenario.driver).__name__}")
    design = tail_design_from(scenario)
    dynamixel = scenario.servo.controller == "dynamixel"
    lean = outputs == "dynamics"
    controller = servo_pid_from(scenario) if dynamixel else None
    idle_controller = dynamixel and lean and not controller.needs_control_port()
    builder = DiagramBuilder()
    sampled = plant_ports_sampled(lean, idle_controller) if sampled_ports is None else bool(sampled_ports)
    formulation = servo_pd_formulation(scenario, servo_pd)
    plant, scene_graph, model, swimmer, weld, explicit_damping = _add_tail_plant(
        builder, scenario, design, sampled, controller, formulation)
    parts = TailStationParts(plant=plant, swimmer=swimmer, servo_pd=formulation)
    tail_state = plant.get_state_output_port(model)  # the joints' (q, v); the whole state on the rig
    command = _add_command_limits(builder, design)
    history = parts.step_history = _add_step_history(builder, scenario, plant, model, swimmer, command)
    builder.ExportOutput(history.output_port(), "sim.step_history")
    parts.controller = _add_servos(builder, scenario, design, plant, model, tail_state, controller, formulation,
                                   idle_controller, command, history, explicit_damping)
    if formulation == "damping":  # the back-EMF's explicit share is in the servos' τ_ff
        explicit_damping = np.zeros_like(explicit_damping)
    parts.hydrodynamics = _add_hydrodynamics(builder, scenario, design, plant, model, swimmer, tail_state,
                                             explicit_damping, history)
    if not lean:
        parts.load_cell = _add_rig_load_cell(builder, plant, weld, parts.hydrodynamics, scenario.coupling == "free")
    _export_tail_outputs(builder, plant, tail_state, parts.hydrodynamics, design.num_links)
    if meshcat is not None:
        from pydrake.geometry import MeshcatVisualizer

        MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat)
    diagram = builder.Build()
    diagram.set_name("tail_station")
    return diagram, parts


def _add_tail_plant(builder, scenario, design, sampled_ports, controller, formulation):
    """The MultibodyPlant of the tail (from its URDF), welded to the rig or on the swimming
    body, gravity off (neutrally buoyant, planar), with the servos' PD gains in it as
    ``formulation`` builds them. Returns (plant, scene_graph, model, swimmer, weld,
    explicit_damping): ``swimmer``/``weld`` the free body's model or the rig's weld joint,
    ``explicit_damping`` the back-EMF's explicit share (in τ_ff under formulation
    "damping", beside the water's loads otherwise)."""
    plant, scene_graph = AddMultibodyPlant(
        MultibodyPlantConfig(time_step=scenario.driver.time_step_s, discrete_contact_approximation="sap",
                             use_sampled_output_ports=sampled_ports), builder)
    plant.set_name("plant")
    (model,) = Parser(plant).AddModelsFromString(make_tail_urdf(design), "urdf")
    if scenario.coupling == "free":  # the tail on the swimming body
        swimmer, weld = add_swimmer(plant, swim_params_from(scenario), scenario.swim.lateral_dynamics)
    else:  # the tail on the rig
        swimmer, weld = None, plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("tail_base"))
    plant.mutable_gravity_field().set_gravity_vector([0.0, 0.0, 0.0])  # neutrally buoyant, planar
    explicit_damping = np.zeros(design.num_links)
    if controller is not None:
        explicit_damping = set_plant_pd_gains(plant, controller, scenario.driver.servo_scheme, formulation or "sap")
    plant.Finalize()
    return plant, scene_graph, model, swimmer, weld, explicit_damping


def _add_command_limits(builder, design):
    """The commands, clamped to the joint limits as the hardware interface clamps them;
    returns the clamped goals' output port."""
    n, limit = design.num_links, design.joint_limit_rad
    command = builder.AddNamedSystem("command_limits", Saturation(np.full(n, -limit), np.full(n, limit)))
    builder.ExportInput(command.get_input_port(), ports.POSITION)
    builder.ExportOutput(command.get_output_port(), ports.POSITION_COMMANDED)
    return command.get_output_port()


def _add_step_history(builder, scenario, plant, model, swimmer, command):
    """The station's one ``StepHistory`` (``fishdrake.step_history``): the goals of the
    last two steps for the servo law, and the tail's (and the swimming body's) state one
    plant step back for the water's loads."""
    lag = plant_state_lag(plant)
    signals = [("goal", command, 2), ("tail_state", plant.get_state_output_port(model), lag)]
    if swimmer is not None:
        signals.append(("body_state", plant.get_state_output_port(swimmer), lag))
    return AddStepHistory(builder, scenario.driver.time_step_s, signals)


def _add_servos(builder, scenario, design, plant, model, tail_state, controller, formulation, idle_controller,
                command, history, explicit_damping):
    """The servo's desired state from the clamped goals ``command`` (their past in
    ``history``) and the servo law into the plant's actuation: the Dynamixel law
    (``controller``, a ServoPid, or None for Drake's PID on SI gains); formulation
    "damping" adds the back-EMF's explicit share (``explicit_damping``) to τ_ff. Returns
    the controller system built (None when the plant runs the whole law)."""
    # The servo's (g, ġ) and what the plant's PD actuators take (controllers: "How the
    # servo law meets Drake's discrete plant").
    scheme = scenario.driver.servo_scheme
    damping = formulation == "damping"
    desired, plant_desired = AddServoDesiredState(
        builder, command, tail_state, design.num_links, scenario.driver.time_step_s, scheme,
        scenario.driver.goal_rate, feedforward_gains=servo_feedforward_gains(controller, scheme) if damping else None,
        history=history, explicit_damping=explicit_damping if damping else None)
    actuation = plant.get_actuation_input_port(model)
    if idle_controller:  # the plant runs P and D, no I term, nothing reads the PWM or current live
        if damping:
            builder.Connect(plant_desired, actuation)
        else:
            builder.Connect(plant_desired, plant.get_desired_state_input_port(model))
            _connect_zero(builder, design.num_links, actuation)
        return controller
    if controller is not None:
        _connect_servo_pid(builder, plant, model, tail_state, desired, plant_desired, controller, damping)
        return controller
    return _add_drake_pid(builder, scenario, design, tail_state, desired, actuation)


def _connect_zero(builder, n, port):
    """A zero feed-forward into ``port``: P and D in the plant, nothing for ServoPid per step."""
    zero = builder.AddNamedSystem("no_feedforward", ConstantVectorSource(np.zeros(n)))
    builder.Connect(zero.get_output_port(), port)


def _connect_servo_pid(builder, plant, model, tail_state, desired, plant_desired, controller, damping):
    """The Dynamixel law's ``ServoPid`` in the loop: the plant's PD (SAP's actuators or the
    damping formulation's feed-forward) plus what ServoPid adds (the I term, or all of the law
    when the PD is not in the plant); its current and PWM exported."""
    actuation = plant.get_actuation_input_port(model)
    builder.AddNamedSystem("servo_pid", controller)
    if controller.pd_in_plant and not damping:
        builder.Connect(plant_desired, plant.get_desired_state_input_port(model))
    builder.Connect(tail_state, controller.GetInputPort("estimated_state"))
    builder.Connect(desired, controller.GetInputPort("desired_state"))
    if damping and controller.needs_control_port():  # τ_ff plus the I term
        total = builder.AddNamedSystem("servo_actuation", Adder(2, actuation.size()))
        builder.Connect(plant_desired, total.get_input_port(0))
        builder.Connect(controller.GetOutputPort("control"), total.get_input_port(1))
        builder.Connect(total.get_output_port(), actuation)
    elif damping:  # the feed-forward alone: ServoPid has nothing to do per step
        builder.Connect(plant_desired, actuation)
    elif controller.needs_control_port():
        builder.Connect(controller.GetOutputPort("control"), actuation)
    else:  # P and D in the plant, no I term: nothing for ServoPid to do per step
        _connect_zero(builder, actuation.size(), actuation)
    builder.ExportOutput(controller.GetOutputPort("current"), ports.CURRENT_MEASURED)
    builder.ExportOutput(controller.GetOutputPort("pwm"), "sim.pwm")


def _add_drake_pid(builder, scenario, design, tail_state, desired, actuation):
    """``servo.controller: pid``: Drake's PidController on SI gains (the scenario's own or the
    Dynamixel gains converted), saturated at the stall torque, with a current estimate."""
    n = design.num_links
    kp, ki, kd = dynamixel_to_si_gains(servo_gains_from(scenario))
    s = scenario.servo
    kp = np.array(s.pid_kp) if s.pid_kp else kp
    ki = np.array(s.pid_ki) if s.pid_ki else ki
    kd = np.array(s.pid_kd) if s.pid_kd else kd
    controller = builder.AddNamedSystem("pid", PidController(kp, ki, kd))
    builder.Connect(tail_state, controller.get_input_port_estimated_state())
    builder.Connect(desired, controller.get_input_port_desired_state())
    # The motor saturates at stall torque; Drake's PID does not know it.
    torque_limit = builder.AddNamedSystem(
        "torque_limit", Saturation(np.full(n, -design.effort_limit_nm), np.full(n, design.effort_limit_nm)))
    builder.Connect(controller.get_output_port_control(), torque_limit.get_input_port())
    builder.Connect(torque_limit.get_output_port(), actuation)
    current = builder.AddNamedSystem("current_estimate", _TorqueToCurrent(n))
    builder.Connect(torque_limit.get_output_port(), current.get_input_port(0))
    builder.Connect(tail_state, current.get_input_port(1))
    builder.ExportOutput(current.get_output_port(), ports.CURRENT_MEASURED)
    builder.ExportOutput(torque_limit.get_output_port(), "sim.pwm")
    return controller


def _add_hydrodynamics(builder, scenario, design, plant, model, swimmer, tail_state, explicit_damping, history):
    """The water's loads, every term from one evaluation per step, as joint torques (and,
    for the free swimmer, on the swimming body), their states read from ``history``;
    returns the loads system."""
    hydro = scenario.hydro
    panels = drag_panels(design, hydro)
    names = [link_name(i) for i in range(design.num_links)]
    hydro_args = (builder, plant, design.link_lengths_m, panels, [names.index(p.body_name) for p in panels],
                  virtual_mass_from(scenario) if hydro.enable_thrust else 0.0)
    hydro_options = dict(form=hydro.thrust_form, rho=hydro.water_density_kg_m3, apply_drag=hydro.enable_drag,
                         velocity_extrapolation=scenario.driver.load_velocity_extrapolation, reading=hydro.dh_dt_reading,
                         kernel=hydro.loads_kernel, lateral_force=hydro.lateral_reactive_force, history=history)
    if scenario.coupling == "free":  # the water's loads on the tail and on the swimming body, one evaluation per step
        hydrodynamics = SwimmingTailHydrodynamics.AddToBuilder(
            *hydro_args, swim_params_from(scenario), swimmer, model,
            lateral_dynamics=scenario.swim.lateral_dynamics,
            surge="lighthill" if scenario.thrust_source == "lighthill" else "net", **hydro_options)
        builder.ExportOutput(split_port(hydrodynamics, "swim_state"), "sim.swim_state")
        builder.ExportOutput(plant.get_state_output_port(swimmer), "sim.swimmer_state")
    else:
        hydrodynamics = TailHydrodynamics.AddToBuilder(*hydro_args, **hydro_options, connect_output=False,
                                                       state_port=tail_state)
    # Exported directly: unconnected (the tethered rig) they have no value, and the loads
    # take still water and a body that does not turn without evaluating anything.
    builder.ExportInput(hydrodynamics.GetInputPort("flow_velocity"), ports.FLOW_VELOCITY)
    builder.ExportInput(hydrodynamics.GetInputPort("yaw_rate"), "sim.yaw_rate")
    _apply_loads(builder, plant, model, swimmer, hydrodynamics, tail_state, explicit_damping)
    return hydrodynamics


def _add_rig_load_cell(builder, plant, weld, hydrodynamics, free):
    """The rig's load cell (``RigLoadCell``) on the weld's reaction and the water's net
    force, its thrust, lateral force and yaw moment exported (and the body force, free)."""
    load_cell = builder.AddNamedSystem("load_cell", RigLoadCell(plant, weld.index()))
    builder.Connect(plant.get_reaction_forces_output_port(), load_cell.GetInputPort("reaction_forces"))
    builder.Connect(split_port(hydrodynamics, "net_force"), load_cell.GetInputPort("applied_force"))
    builder.ExportOutput(load_cell.GetOutputPort("thrust"), ports.THRUST_MEASURED)
    builder.ExportOutput(load_cell.GetOutputPort("lateral_force"), "sim.lateral_force")
    builder.ExportOutput(load_cell.GetOutputPort("yaw_moment"), "sim.yaw_moment")
    if free:  # the tail's load on the swimming body, in the body frame
        builder.ExportOutput(load_cell.GetOutputPort("body_force"), "sim.body_force")
    return load_cell


def _export_tail_outputs(builder, plant, tail_state, hydrodynamics, n):
    """The measured joint positions and velocities, and the ``sim.*`` outputs of the state
    and the loads (the module docstring's list)."""
    demux = builder.AddNamedSystem("state_split", Demultiplexer([n, n]))
    builder.Connect(tail_state, demux.get_input_port())
    builder.ExportOutput(demux.get_output_port(0), ports.POSITION_MEASURED)
    builder.ExportOutput(demux.get_output_port(1), ports.VELOCITY_MEASURED)
    builder.ExportOutput(tail_state, "sim.state")
    builder.ExportOutput(split_port(hydrodynamics, "thrust"), "sim.lighthill_thrust")
    builder.ExportOutput(split_port(hydrodynamics, "tip_state"), "sim.tip_state")
    builder.ExportOutput(split_port(hydrodynamics, "drag"), "sim.drag")
    builder.ExportOutput(split_port(hydrodynamics, "power"), "sim.drag_power")
    builder.ExportOutput(hydrodynamics.GetOutputPort("loads"), "sim.hydrodynamics")
    builder.ExportOutput(plant.get_body_poses_output_port(), "sim.body_poses")


def _apply_loads(builder, plant, model, swimmer, hydrodynamics, tail_state, explicit_damping):
    """Connects the plant's applied generalized force: the water's joint torques and, for
    the free swimmer, the base joint's force (``SwimmingTailHydrodynamics``), plus the
    back-EMF's explicit share −c_e·v[k] on the joints where it is not in the servos' τ_ff
    (C++ gains and adder)."""
    n = len(explicit_damping)
    if swimmer is None and not np.any(explicit_damping):
        builder.Connect(split_port(hydrodynamics, "generalized_force"), plant.get_applied_generalized_force_input_port())
        return
    nv = plant.num_velocities()
    joints = [plant.GetJointByName(joint_name(i), model).velocity_start() for i in range(n)]
    layout, loads = hydrodynamics.layout(), hydrodynamics.GetOutputPort("loads")
    water = np.zeros((nv, loads.size()))  # the loads vector → generalized force
    back_emf = np.zeros((nv, 2 * n))  # the joints' state → −c_e·v
    for i, row in enumerate(joints):
        water[row, layout["generalized_force"].start + i] = 1.0
        back_emf[row, n + i] = -explicit_damping[i]
    if swimmer is not None:
        base = plant.GetJointByName("swim", swimmer)
        for i in range(base.num_velocities()):
            water[base.velocity_start() + i, layout["base_force"].start + i] = 1.0
    water_gain = builder.AddNamedSystem("water_loads", MatrixGain(water))
    builder.Connect(loads, water_gain.get_input_port())
    if not np.any(explicit_damping):
        builder.Connect(water_gain.get_output_port(), plant.get_applied_generalized_force_input_port())
        return
    emf_gain = builder.AddNamedSystem("back_emf_explicit", MatrixGain(back_emf))
    builder.Connect(tail_state, emf_gain.get_input_port())
    total = builder.AddNamedSystem("joint_loads", Adder(2, nv))
    builder.Connect(water_gain.get_output_port(), total.get_input_port(0))
    builder.Connect(emf_gain.get_output_port(), total.get_input_port(1))
    builder.Connect(total.get_output_port(), plant.get_applied_generalized_force_input_port())


class _TorqueToCurrent(LeafSystem):
    """Motor current [A] for the "pid" controller option: the applied torque plus the
    joint-damping (back-EMF) part, over K_t."""

    def __init__(self, n):
        super().__init__()
        self._n = n
        self.DeclareVectorInputPort("torque", n)
        self.DeclareVectorInputPort("state", 2 * n)
        self.DeclareVectorOutputPort("current", n, self._calc)

    def _calc(self, context, output):
        torque = self.get_input_port(0).Eval(context)
        omega = self.get_input_port(1).Eval(context)[self._n:]
        motor = torque - servo.STALL_TORQUE_NM / servo.NO_LOAD_SPEED_RAD_S * omega
        output.SetFromVector(servo.motor_current(motor))


def MakeHardwareStation(scenario, sample_listener=None, log=print):
    """The rig in the station's place: a ``HardwareTailInterface`` over the servo bus and
    load cell of the scenario's ``HardwareTail`` driver (its rig file, port and control
    period). Opens the bus (the start-up sequence) and the load cell; returns
    (interface, bus, reader) — close the bus and reader when done (``SwimDiagram.close``)."""
    from fishdrake.hardware.device import TailBus
    from fishdrake.hardware.interface import HardwareTailInterface
    from fishdrake.hardware.loadcell import LoadCellCalibration, LoadCellReader
    from fishdrake.hardware.rig import load_rig

    driver = scenario.driver
    rig = load_rig(driver.rig_config or None)
    bus = TailBus.from_rig(rig, port_name=driver.port or None, log=log)
    reader = None
    try:
        if rig.load_cell.port:
            calibration = LoadCellCalibration.from_config(rig.load_cell) if rig.load_cell.counts_per_newton else None
            reader = LoadCellReader(rig.load_cell.port, rig.load_cell.baud, calibration).open()
        bus.open()
    except BaseException:
        bus.close()
        if reader is not None:
            reader.close()
        raise
    # Lateness past the rig file's tolerance stops the run or flags it (realtime_action).
    interface = HardwareTailInterface(bus, reader, driver.control_period_s, sample_listener,
                                      rig.realtime_tolerance_s, rig.realtime_action)
    return interface, bus, reader


@dataclass
class SwimDiagram:
    """What ``MakeSwimDiagram`` builds: the diagram, its station and the station's parts, the
    trajectory source, the swim dynamics (or None), the loggers, the scenario, the hardware it
    opened, and the raw-log layout."""
    diagram: object
    station: object
    station_parts: TailStationParts
    source: object
    swim: object  # SwimDynamics in the loop (the rig), the SwimmingTailHydrodynamics (simulated free), or None (tethered)
    loggers: dict = field(default_factory=dict)
    scenario: object = None
    hardware: tuple = ()  # (bus, load-cell reader) when MakeSwimDiagram opened them
    # Set when the loggers record the plant's raw state and loads at every step, for the
    # load cell to be derived after the run (``simulate.signals_from_raw``); else None.
    raw_layout: dict = None

    def set_initial_state(self, root_context):
        """Gives the free swimmer its initial forward speed (``swim.initial_speed_m_s``) in
        ``root_context`` (a context of ``diagram``): the plant's base joint starts at rest
        otherwise. Nothing to do for a tethered tail or the rig."""
        plant, swimmer = self.station_parts.plant, self.station_parts.swimmer
        if swimmer is None:
            return
        plant_context = plant.GetMyMutableContextFromRoot(root_context)
        velocities = np.zeros(plant.num_velocities(swimmer))
        velocities[0] = self.scenario.swim.initial_speed_m_s  # ẋ of G: the body faces +x_W at ψ = 0
        plant.SetVelocities(plant_context, swimmer, velocities)
        self.station_parts.hydrodynamics.start_body_history(
            root_context, plant.GetPositionsAndVelocities(plant_context, swimmer))

    def close(self):
        """Releases hardware this diagram opened (torque off, ports closed)."""
        for device in self.hardware:
            if device is not None:
                device.close()


# Signals logged at the scenario's log period. The rest of what a report shows (servo
# PWM and current) is derived from these after the run (``simulate.derived_signals``);
# the ports stay on the station for a user who wants them live.
LOGGED_STATION_OUTPUTS = (ports.POSITION_COMMANDED, ports.POSITION_MEASURED, ports.VELOCITY_MEASURED,
                          ports.THRUST_MEASURED)
LOGGED_SIM_OUTPUTS = ("sim.lighthill_thrust", "sim.tip_state", "sim.drag", "sim.drag_power")


def swim_runs_in_loop(scenario):
    """Whether SwimDynamics must run inside the diagram. Free swimming feeds the speed
    back into the tail's hydrodynamics, and the rig runs in real time; a simulated
    tethered tail never sees the swim state, so its swim dynamics are integrated after
    the tail's run from the logged thrust (``simulate.integrate_swim``), exactly."""
    return scenario.coupling == "free" or not isinstance(scenario.driver, SimulatedTail)


def MakeSwimDiagram(scenario, meshcat=None, station=None, swim_in_loop=None, end_s=None, logs=True):
    """The whole swim diagram (see the module docstring), with loggers.

    The scenario's driver picks the tail: ``SimulatedTail`` builds ``MakeTailStation``;
    ``HardwareTail`` swaps in the rig through ``MakeHardwareStation`` (which opens the
    bus: call ``SwimDiagram.close()`` when done). ``station``: a prebuilt system
    exporting the ``fishdrake.ports`` contract, used as it is.

    A simulated station is built with ``outputs="dynamics"`` where the run derives the
    load cell, PWM and current from its every-step log (``MakeTailStation``): its
    ``RigLoadCell`` and an idle ``ServoPid`` are not built; build the station yourself
    with ``outputs="all"`` and pass it as ``station`` for those ports live.

    The drive is known in advance, so it comes from Drake's C++ ``TrajectorySource``
    (``drive_trajectory`` over [0, ``end_s``], default the run plus one period), read
    ``command_lead_s`` ahead for the simulated tail. ``swim_in_loop`` (default
    ``swim_runs_in_loop``) puts SwimDynamics in the diagram; tethered it may stay out.
    A simulator of a free scenario's diagram should call ``SwimDiagram.set_initial_state``
    on its context (``simulate.run`` does): the swimmer's initial speed is not a default of
    the plant. ``logs`` = False builds no loggers (``steady_state.settle_free_speed`` reads
    only the plant's state: the every-step loggers were 5–6 µs of a free step)."""
    validate_scenario(scenario)
    if swim_in_loop is None:
        swim_in_loop = swim_runs_in_loop(scenario)
    if scenario.coupling == "free" and not swim_in_loop:
        raise ValueError("coupling 'free' feeds the swim speed back to the tail: SwimDynamics must run in the loop")
    builder = DiagramBuilder()
    station_diagram, parts, hardware = _station_for(scenario, meshcat, station, swim_in_loop)
    if scenario.thrust_source == "lighthill" and not station_diagram.HasOutputPort("sim.lighthill_thrust"):
        raise ValueError("thrust_source 'lighthill' needs the simulated tail; on the rig the swim dynamics "
                         "take the load cell's thrust (thrust_source: load_cell)")
    station_sys = builder.AddNamedSystem("tail", station_diagram)
    source = builder.AddNamedSystem(
        "wave_source", TrajectorySource(drive_trajectory(scenario, command_lead_s(scenario), end_s)))
    builder.Connect(source.get_output_port(), station_sys.GetInputPort(ports.POSITION))

    loggers = {}
    swim = None
    simulated_free = swim_in_loop and station_sys.HasOutputPort("sim.swim_state")
    if simulated_free:
        # The simulated free swimmer: its swim state is the station's (SwimmingTailHydrodynamics),
        # read from the every-step raw log below with the base joint's state.
        swim = parts.hydrodynamics
    elif swim_in_loop:
        swim = _add_swim_dynamics(builder, scenario, station_sys)
        if logs:
            loggers["swim_state"] = LogVectorOutput(swim.GetOutputPort("state"), builder, scenario.log_period_s)
    raw_layout = _add_loggers(builder, scenario, station_sys, parts, loggers, simulated_free, swim_in_loop) \
        if logs else None
    diagram = builder.Build()
    diagram.set_name("swim_diagram")
    return SwimDiagram(diagram, station_sys, parts, source, swim, loggers, scenario, hardware, raw_layout)


def _station_for(scenario, meshcat, station, swim_in_loop):
    """(station diagram, its parts, the rig's (bus, reader) or ()): ``station`` as given, the
    rig's hardware station, or the simulated tail, lean where the run derives the load cell,
    PWM and current from its every-step log."""
    if station is not None:
        return station, TailStationParts(), ()
    if isinstance(scenario.driver, HardwareTail):
        station_diagram, bus, reader = MakeHardwareStation(scenario)
        return station_diagram, TailStationParts(), (bus, reader)
    # Simulated, tethered or free, the run logs the plant's raw state and loads and derives
    # the load cell, PWM and current afterwards: only the dynamics run in the loop. A
    # tethered SwimDynamics put in the loop on request reads the live load cell.
    live = scenario.coupling == "free" or not swim_in_loop
    station_diagram, parts = MakeTailStation(scenario, meshcat, outputs="dynamics" if live else "all")
    return station_diagram, parts, ()


def _add_swim_dynamics(builder, scenario, station_sys):
    """SwimDynamics (eq. 22–28) on the station's thrust; free, its flow fed back to the tail
    and, with lateral dynamics, the tail's lateral force and yaw moment into sway and yaw."""
    swim = builder.AddNamedSystem(
        "swim_dynamics", SwimDynamics(swim_params_from(scenario), [0, 0, 0, scenario.swim.initial_speed_m_s, 0, 0]))
    builder.Connect(station_sys.GetOutputPort(thrust_port(scenario)), swim.GetInputPort("thrust"))
    if scenario.coupling == "free":
        builder.Connect(swim.GetOutputPort("flow_velocity"), station_sys.GetInputPort(ports.FLOW_VELOCITY))
        if scenario.swim.lateral_dynamics:  # eq. (23)-(24): the tail drives sway and yaw
            for station_port, swim_port in (("sim.lateral_force", "lateral_force"), ("sim.yaw_moment", "yaw_moment")):
                if station_sys.HasOutputPort(station_port):
                    builder.Connect(station_sys.GetOutputPort(station_port), swim.GetInputPort(swim_port))
            if station_sys.HasInputPort("sim.yaw_rate"):  # the turning body sweeps the tail through the water
                builder.Connect(swim.GetOutputPort("yaw_rate"), station_sys.GetInputPort("sim.yaw_rate"))
    return swim


def _add_loggers(builder, scenario, station_sys, parts, loggers, simulated_free, swim_in_loop):
    """The run's loggers into ``loggers``; returns the loads' raw layout when the run logs
    the plant's raw state every step (None when it logs the station's outputs)."""
    if (simulated_free or not swim_in_loop) and parts.hydrodynamics is not None \
            and station_sys.HasOutputPort("sim.hydrodynamics"):
        # Simulated, tethered or free: nothing in the loop needs the load cell, so log the
        # plant state and the loads at every step (two C++ loggers: the loads, from the
        # step's cache, and the step history, which holds the goals and the states) and
        # derive the load cell afterwards from the momentum, centred in time
        # (``simulate.signals_from_raw``; on the free swimmer's moving base from the base
        # joint's state too). No Python system and no reaction force is evaluated
        # for the logs: on the free run that was a third of each step.
        step = scenario.driver.time_step_s
        loggers["sim.hydrodynamics"] = LogVectorOutput(station_sys.GetOutputPort("sim.hydrodynamics"), builder, step)
        history = LogVectorOutput(station_sys.GetOutputPort("sim.step_history"), builder, step)
        signals = {ports.POSITION_COMMANDED: "goal", "sim.state": "tail_state"}
        if simulated_free:
            signals["sim.swimmer_state"] = "body_state"
        for name, signal in signals.items():
            loggers[name] = LogPart(history, parts.step_history.columns(signal))
        return parts.hydrodynamics.layout()
    period = scenario.log_period_s
    if simulated_free:  # a prebuilt free station without its parts: its swim state as it comes
        loggers["swim_state"] = LogVectorOutput(station_sys.GetOutputPort("sim.swim_state"), builder, period)
    for name in LOGGED_STATION_OUTPUTS + LOGGED_SIM_OUTPUTS:
        if station_sys.HasOutputPort(name):
            loggers[name] = LogVectorOutput(station_sys.GetOutputPort(name), builder, period)
    return None


class LogPart:
    """One signal's rows of a logger that records several stacked (the station's
    ``sim.step_history``: the goals, the tail's and the body's state): ``FindLog(context)``
    gives what a ``VectorLogSink``'s does (``data()``, ``sample_times()``,
    ``num_samples()``) for those rows alone. Each logger costs its own publish event per
    sample: on the free trevally's every-step log, four of them took 7 µs of a 63 µs step
    (perf, December 2026); the step history already holds three of the four signals."""

    def __init__(self, logger, rows):
        self.logger, self.rows = logger, rows

    def FindLog(self, context):
        """The stacked logger's log in ``context``, cut to this signal's rows."""
        return _LogRows(self.logger.FindLog(context), self.rows)


class _LogRows:
    def __init__(self, log, rows):
        self._log, self._rows = log, rows

    def data(self):
        return self._log.data()[self._rows]

    def sample_times(self):
        return self._log.sample_times()

    def num_samples(self):
        return self._log.num_samples()


def thrust_port(scenario):
    """The station output that drives the swim dynamics (``scenario.thrust_source``)."""
    return ports.THRUST_MEASURED if scenario.thrust_source == "load_cell" else "sim.lighthill_thrust"
