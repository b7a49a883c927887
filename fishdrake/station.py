"""Diagram builders: the simulated tail station and the whole swim diagram.

``MakeTailStation(scenario)`` is the tail in its tank — servo controllers, the
MultibodyPlant tail, the hydrodynamic force systems and the load cell — exporting the
station ports of ``fishdrake.ports`` (the hardware interface exports the same ones).

``MakeSwimDiagram(scenario)`` wires::

    WaveTrajectorySource ──position──► tail station ──thrust_measured──► SwimDynamics
                                          ▲                                   │
                                          └──── flow_velocity (coupling "free") ┘

with loggers on every signal a report or plot needs.
"""

from dataclasses import dataclass, field

import numpy as np
from pydrake.multibody.parsing import Parser
from pydrake.multibody.tree import PdControllerGains
from pydrake.multibody.plant import (AddMultibodyPlant, ExternallyAppliedSpatialForceMultiplexer,
                                     MultibodyPlantConfig)
from pydrake.systems.controllers import PidController
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import (Demultiplexer, LogVectorOutput, PassThrough, Saturation,
                                        StateInterpolatorWithDiscreteDerivative)

from fishdrake import ports, servo
from fishdrake.controllers import ServoPid, dynamixel_to_si_gains
from fishdrake.forces import DragPanel, LighthillThrust, LinkDrag, RigLoadCell
from fishdrake.hydrodynamics import virtual_mass_per_length
from fishdrake.scenario import HardwareTail, SimulatedTail, validate_scenario
from fishdrake.species import get_species
from fishdrake.swim_dynamics import SwimDynamics, SwimParams
from fishdrake.tail_model import TailDesign, joint_name, link_name, make_tail_urdf
from fishdrake.trajectory_source import WaveTrajectorySource, wave_joint_table


def tail_design_from(scenario):
    tail = scenario.tail
    return TailDesign(link_lengths_m=tuple(tail.link_lengths_m), link_height_m=tail.link_height_m,
                      fin_chord_m=tail.fin_chord_m, fin_width_m=tail.fin_width_m)


def virtual_mass_from(scenario):
    """m [kg/m]: the scenario's value, or eq. (21) from the fin width and β."""
    hydro = scenario.hydro
    if hydro.virtual_mass_kg_m is not None:
        return float(hydro.virtual_mass_kg_m)
    return virtual_mass_per_length(scenario.tail.fin_width_m, hydro.water_density_kg_m3, hydro.beta)


def drag_panels(design, hydro):
    """One panel per link shell and one for the caudal fin (on the last link)."""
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
    s = scenario.servo
    return tuple(servo.ServoGains(int(p), int(i), int(d)) for p, i, d in zip(s.p_gains, s.i_gains, s.d_gains))


def servo_pid_from(scenario):
    """The scenario's Dynamixel controller (gains, derivative unit, PD split, period)."""
    params = servo.ServoParams(derivative_time_unit_s=scenario.servo.derivative_time_unit_s)
    return ServoPid(servo_gains_from(scenario), params, scenario.driver.time_step_s,
                    pd_in_plant=scenario.servo.pd_in_plant)


def set_plant_pd_gains(plant, controller):
    """Gives the plant's joint actuators the controller's P and D gains when it runs them
    in the plant (``ServoPid.pd_in_plant``); call before ``plant.Finalize()``."""
    if not controller.pd_in_plant:
        return
    for i, (kp, kd) in enumerate(controller.plant_pd_gains()):
        plant.GetJointActuatorByName(f"{joint_name(i)}_servo").set_controller_gains(PdControllerGains(p=kp, d=kd))


def swim_params_from(scenario):
    """SwimParams of the scenario's swim block, with the hydro block's water density."""
    s = scenario.swim
    return SwimParams(body_mass_kg=s.body_mass_kg, X_am_kg=s.X_am_kg, Y_am_kg=s.Y_am_kg, N_am_kg_m2=s.N_am_kg_m2,
                      J_bz_kg_m2=s.J_bz_kg_m2, drag_coefficient=s.drag_coefficient,
                      reference_area_m2=s.reference_area_m2, water_density_kg_m3=scenario.hydro.water_density_kg_m3)


def desired_trajectory(scenario):
    """The species' drive (harmonic, Table 5.1) or its discretized wave, with the
    scenario's amplitude scale and frequency applied."""
    species = get_species(scenario.species)
    if scenario.trajectory == "harmonic":
        drive = species.drive
        if drive.num_joints != len(scenario.tail.link_lengths_m):
            raise ValueError(f"the {species.name} drive has {drive.num_joints} joints but the tail has "
                             f"{len(scenario.tail.link_lengths_m)} links; use trajectory: wave")
        return drive.scaled(scenario.amplitude_scale, scenario.frequency_hz)
    wave = species.wave
    if scenario.frequency_hz is not None:
        import dataclasses
        wave = dataclasses.replace(wave, frequency_hz=scenario.frequency_hz)
    table = wave_joint_table(wave, scenario.tail.link_lengths_m, base=scenario.discretization_base)
    table.theta = table.theta * scenario.amplitude_scale
    table.theta_dot = table.theta_dot * scenario.amplitude_scale
    return table


@dataclass
class TailStationParts:
    """Handles into a built station, for tests and loggers (not needed to run it)."""

    plant: object = None
    controller: object = None
    drag: object = None
    thrust: object = None
    load_cell: object = None


def MakeTailStation(scenario, meshcat=None):
    """The simulated tail station (see the module docstring). Returns (diagram, parts).

    Exported ports: the station contract of ``fishdrake.ports`` plus simulation-only
    ``sim.*`` outputs: ``sim.state`` (plant state), ``sim.lighthill_thrust`` (T [N]),
    ``sim.tip_state`` (x, y, ẋ, ẏ of the tip), ``sim.drag`` ((f_x, f_y, τ_z) per
    panel), ``sim.drag_power`` [W], ``sim.pwm`` (servo PWM), ``sim.body_poses``.
    """
    validate_scenario(scenario)
    if not isinstance(scenario.driver, SimulatedTail):
        raise ValueError("MakeTailStation builds the simulated tail; this scenario's driver is "
                         f"{type(scenario.driver).__name__}")
    design = tail_design_from(scenario)
    n = design.num_links
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(
        MultibodyPlantConfig(time_step=scenario.driver.time_step_s, discrete_contact_approximation="sap"),
        builder)
    plant.set_name("plant")
    (model,) = Parser(plant).AddModelsFromString(make_tail_urdf(design), "urdf")
    weld = plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("tail_base"))
    plant.mutable_gravity_field().set_gravity_vector([0.0, 0.0, 0.0])  # neutrally buoyant, planar
    dynamixel = scenario.servo.controller == "dynamixel"
    if dynamixel:
        controller = servo_pid_from(scenario)
        set_plant_pd_gains(plant, controller)
    plant.Finalize()
    parts = TailStationParts(plant=plant)

    # Commands: clamped to the joint limits as the hardware interface clamps them.
    limit = design.joint_limit_rad
    command = builder.AddNamedSystem("command_limits", Saturation(np.full(n, -limit), np.full(n, limit)))
    builder.ExportInput(command.get_input_port(), ports.POSITION)
    builder.ExportOutput(command.get_output_port(), ports.POSITION_COMMANDED)
    # The servo sees goal positions only; its desired velocity is their discrete derivative.
    interpolator = builder.AddNamedSystem(
        "desired_state_from_position",
        StateInterpolatorWithDiscreteDerivative(n, scenario.driver.time_step_s, suppress_initial_transient=True))
    builder.Connect(command.get_output_port(), interpolator.get_input_port())

    if dynamixel:
        builder.AddNamedSystem("servo_pid", controller)
        if controller.pd_in_plant:
            builder.Connect(interpolator.get_output_port(), plant.get_desired_state_input_port(model))
        builder.Connect(plant.get_state_output_port(), controller.GetInputPort("estimated_state"))
        builder.Connect(interpolator.get_output_port(), controller.GetInputPort("desired_state"))
        builder.Connect(controller.GetOutputPort("control"), plant.get_actuation_input_port())
        builder.ExportOutput(controller.GetOutputPort("current"), ports.CURRENT_MEASURED)
        builder.ExportOutput(controller.GetOutputPort("pwm"), "sim.pwm")
    else:
        kp, ki, kd = dynamixel_to_si_gains(servo_gains_from(scenario))
        s = scenario.servo
        kp = np.array(s.pid_kp) if s.pid_kp else kp
        ki = np.array(s.pid_ki) if s.pid_ki else ki
        kd = np.array(s.pid_kd) if s.pid_kd else kd
        controller = builder.AddNamedSystem("pid", PidController(kp, ki, kd))
        builder.Connect(plant.get_state_output_port(), controller.get_input_port_estimated_state())
        builder.Connect(interpolator.get_output_port(), controller.get_input_port_desired_state())
        # The motor saturates at stall torque; Drake's PID does not know it.
        torque_limit = builder.AddNamedSystem(
            "torque_limit", Saturation(np.full(n, -design.effort_limit_nm), np.full(n, design.effort_limit_nm)))
        builder.Connect(controller.get_output_port_control(), torque_limit.get_input_port())
        builder.Connect(torque_limit.get_output_port(), plant.get_actuation_input_port())
        current = builder.AddNamedSystem("current_estimate", _TorqueToCurrent(n))
        builder.Connect(torque_limit.get_output_port(), current.get_input_port(0))
        builder.Connect(plant.get_state_output_port(), current.get_input_port(1))
        builder.ExportOutput(current.get_output_port(), ports.CURRENT_MEASURED)
        builder.ExportOutput(torque_limit.get_output_port(), "sim.pwm")
    parts.controller = controller

    # Hydrodynamics: each term its own Wing-like system, merged for the plant.
    flow = builder.AddNamedSystem("flow_velocity", PassThrough(2))
    builder.ExportInput(flow.get_input_port(), ports.FLOW_VELOCITY)
    force_outputs = []
    hydro = scenario.hydro
    thrust = LighthillThrust.AddToBuilder(builder, plant, link_name(n - 1), [design.link_lengths_m[-1], 0, 0],
                                          virtual_mass_from(scenario) if hydro.enable_thrust else 0.0,
                                          hydro.thrust_form)
    builder.Connect(flow.get_output_port(), thrust.GetInputPort("flow_velocity"))
    force_outputs.append(thrust.GetOutputPort("spatial_force"))
    parts.thrust = thrust
    drag = LinkDrag.AddToBuilder(builder, plant, drag_panels(design, hydro), hydro.water_density_kg_m3)
    builder.Connect(flow.get_output_port(), drag.GetInputPort("flow_velocity"))
    if hydro.enable_drag:
        force_outputs.append(drag.GetOutputPort("spatial_force"))
    parts.drag = drag
    mux = builder.AddNamedSystem("hydro_forces", ExternallyAppliedSpatialForceMultiplexer(len(force_outputs)))
    for i, port in enumerate(force_outputs):
        builder.Connect(port, mux.get_input_port(i))
    builder.Connect(mux.get_output_port(), plant.get_applied_spatial_force_input_port())

    load_cell = builder.AddNamedSystem("load_cell", RigLoadCell(plant, weld.index()))
    builder.Connect(plant.get_reaction_forces_output_port(), load_cell.get_input_port())
    builder.ExportOutput(load_cell.get_output_port(), ports.THRUST_MEASURED)
    parts.load_cell = load_cell

    demux = builder.AddNamedSystem("state_split", Demultiplexer([n, n]))
    builder.Connect(plant.get_state_output_port(), demux.get_input_port())
    builder.ExportOutput(demux.get_output_port(0), ports.POSITION_MEASURED)
    builder.ExportOutput(demux.get_output_port(1), ports.VELOCITY_MEASURED)

    builder.ExportOutput(plant.get_state_output_port(), "sim.state")
    builder.ExportOutput(thrust.GetOutputPort("thrust"), "sim.lighthill_thrust")
    builder.ExportOutput(thrust.GetOutputPort("tip_state"), "sim.tip_state")
    builder.ExportOutput(drag.GetOutputPort("drag"), "sim.drag")
    builder.ExportOutput(drag.GetOutputPort("power"), "sim.drag_power")
    builder.ExportOutput(plant.get_body_poses_output_port(), "sim.body_poses")

    if meshcat is not None:
        from pydrake.geometry import MeshcatVisualizer

        MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat)
    diagram = builder.Build()
    diagram.set_name("tail_station")
    return diagram, parts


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
    return HardwareTailInterface(bus, reader, driver.control_period_s, sample_listener), bus, reader


@dataclass
class SwimDiagram:
    diagram: object
    station: object
    station_parts: TailStationParts
    source: object
    swim: object
    loggers: dict = field(default_factory=dict)
    scenario: object = None
    hardware: tuple = ()  # (bus, load-cell reader) when MakeSwimDiagram opened them

    def close(self):
        """Releases hardware this diagram opened (torque off, ports closed)."""
        for device in self.hardware:
            if device is not None:
                device.close()


def MakeSwimDiagram(scenario, meshcat=None, station=None):
    """The whole swim diagram (see the module docstring), with loggers.

    The scenario's driver picks the tail: ``SimulatedTail`` builds ``MakeTailStation``;
    ``HardwareTail`` swaps in the rig through ``MakeHardwareStation`` (which opens the
    bus: call ``SwimDiagram.close()`` when done). ``station``: a prebuilt system
    exporting the ``fishdrake.ports`` contract, used as it is."""
    validate_scenario(scenario)
    builder = DiagramBuilder()
    hardware = ()
    if station is not None:
        station_diagram, parts = station, TailStationParts()
    elif isinstance(scenario.driver, HardwareTail):
        station_diagram, bus, reader = MakeHardwareStation(scenario)
        parts, hardware = TailStationParts(), (bus, reader)
    else:
        station_diagram, parts = MakeTailStation(scenario, meshcat)
    if scenario.thrust_source == "lighthill" and not station_diagram.HasOutputPort("sim.lighthill_thrust"):
        raise ValueError("thrust_source 'lighthill' needs the simulated tail; on the rig the swim dynamics "
                         "take the load cell's thrust (thrust_source: load_cell)")
    station_sys = builder.AddNamedSystem("tail", station_diagram)
    source = builder.AddNamedSystem("wave_source", WaveTrajectorySource(desired_trajectory(scenario), scenario.ramp_s))
    builder.Connect(source.GetOutputPort("position"), station_sys.GetInputPort(ports.POSITION))

    swim = builder.AddNamedSystem(
        "swim_dynamics", SwimDynamics(swim_params_from(scenario), [0, 0, 0, scenario.swim.initial_speed_m_s, 0, 0]))
    if scenario.thrust_source == "load_cell":
        builder.Connect(station_sys.GetOutputPort(ports.THRUST_MEASURED), swim.GetInputPort("thrust"))
    else:
        builder.Connect(station_sys.GetOutputPort("sim.lighthill_thrust"), swim.GetInputPort("thrust"))
    if scenario.coupling == "free":
        builder.Connect(swim.GetOutputPort("flow_velocity"), station_sys.GetInputPort(ports.FLOW_VELOCITY))

    period = scenario.log_period_s
    loggers = {"desired_state": LogVectorOutput(source.GetOutputPort("desired_state"), builder, period),
               "swim_state": LogVectorOutput(swim.GetOutputPort("state"), builder, period)}
    for name in ports.STATION_OUTPUTS:
        loggers[name] = LogVectorOutput(station_sys.GetOutputPort(name), builder, period)
    for name in ("sim.lighthill_thrust", "sim.tip_state", "sim.drag", "sim.drag_power", "sim.pwm"):
        if station_sys.HasOutputPort(name):
            loggers[name] = LogVectorOutput(station_sys.GetOutputPort(name), builder, period)
    diagram = builder.Build()
    diagram.set_name("swim_diagram")
    return SwimDiagram(diagram, station_sys, parts, source, swim, loggers, scenario, hardware)
