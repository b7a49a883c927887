"""Hydrodynamic force systems for the tail's MultibodyPlant, shaped like Drake's ``Wing``.

Each reads the plant's ``body_poses`` and ``body_spatial_velocities`` and the
oncoming flow, calls the pure functions of ``fishdrake.hydrodynamics``, and outputs a
list of ``ExternallyAppliedSpatialForce`` for the plant (merge several with
``ExternallyAppliedSpatialForceMultiplexer``), plus its own vector outputs for logging.

Frames: the rig/world frame W has +x from head to tail and z up, so the swimming
(forward) direction is −x_W; the tail swings in the x–y plane.
"""

import functools
import math
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.multibody.math import SpatialForce, SpatialVelocity
from pydrake.multibody.plant import ExternallyAppliedSpatialForce
from pydrake.multibody.tree import BodyIndex
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer

from fishdrake.step_history import AddStepHistory, plant_state_lag
from fishdrake.swim_dynamics import base_generalized_force, base_swim_state, forebody_loads, rig_flow
from fishdrake.hydrodynamics import (DH_DT_READINGS, LOADS_KERNELS, THRUST_FORMS, WATER_DENSITY_KG_M3, planar_panel_drag,
                                     tail_loads, trailing_edge_force)


@dataclass
class DragPanel:
    """A slender piece of a body that feels eq. (19)'s drag: it spans x ∈ [start, end] of
    its body frame (the link's axis), with normal and axial areas and coefficients."""

    body_name: str
    start_m: float
    end_m: float
    normal_area_m2: float
    axial_area_m2: float
    normal_cd: float
    axial_cd: float


def loads_kernel_module():
    """``fishdrake.loads_kernel``, imported on first use (numba's import and the kernels'
    first compilation are paid only by a process that builds a compiled system)."""
    from fishdrake import loads_kernel

    return loads_kernel


def _check_model(form, reading, virtual_mass_kg_m):
    if form not in THRUST_FORMS:
        raise ValueError(f"thrust form must be one of {THRUST_FORMS}, got {form!r}")
    if reading not in DH_DT_READINGS:
        raise ValueError(f"dh_dt reading must be one of {DH_DT_READINGS}, got {reading!r}")
    if not np.isfinite(virtual_mass_kg_m) or virtual_mass_kg_m < 0:
        raise ValueError(f"virtual mass must be finite and ≥ 0 kg/m, got {virtual_mass_kg_m!r}")


def _connect_body_inputs(builder, plant, system):
    """Wires the plant's body poses and velocities into a force system (Wing's pattern)."""
    builder.Connect(plant.get_body_poses_output_port(), system.GetInputPort("body_poses"))
    builder.Connect(plant.get_body_spatial_velocities_output_port(), system.GetInputPort("body_spatial_velocities"))
    return system


def _flow_xy(port, context):
    """Water velocity relative to the rig in W, (x, y) [m/s]; zero when unconnected."""
    if not port.HasValue(context):
        return 0.0, 0.0
    flow = port.Eval(context)
    return float(flow[0]), float(flow[1])


class LinkDrag(LeafSystem):
    """Quadratic drag on each link and the fin, thesis eq. (19) in normal and axial parts.

    .. pydrake_system::

        name: LinkDrag
        input_ports:
        - body_poses
        - body_spatial_velocities
        - flow_velocity (optional)
        output_ports:
        - spatial_force
        - drag
        - power

    Strip theory along each panel, integrated in closed form for the tail's planar
    motion (``hydrodynamics.planar_panel_drag``): a rotating link's outer end drags more
    than its root. Velocities are relative to the water (v_WQ − flow). ``flow_velocity``
    (2) is the water's velocity relative to the rig in W [m/s]; zero (still water) when
    unconnected. ``drag`` holds (f_x, f_y, τ_z) per panel in W, τ about the body origin
    [N, N·m]; ``power`` the drag's power on the relative motion [W] (never positive).
    """

    def __init__(self, plant, panels, rho=WATER_DENSITY_KG_M3):
        super().__init__()
        self.panels = list(panels)
        if not self.panels:
            raise ValueError("LinkDrag needs at least one DragPanel")
        for panel in self.panels:
            if not panel.end_m > panel.start_m:
                raise ValueError(f"panel on {panel.body_name}: end_m = {panel.end_m} must exceed "
                                 f"start_m = {panel.start_m}")
        self.rho = rho
        self._body_indices = [int(plant.GetBodyByName(p.body_name).index()) for p in self.panels]
        self._bodies = sorted(set(self._body_indices))
        self._panel_args = [(self._bodies.index(b), p.start_m, p.end_m, p.normal_area_m2, p.axial_area_m2,
                             p.normal_cd, p.axial_cd) for p, b in zip(self.panels, self._body_indices)]
        self._poses = self.DeclareAbstractInputPort("body_poses", AbstractValue.Make([RigidTransform()]))
        self._velocities = self.DeclareAbstractInputPort("body_spatial_velocities",
                                                         AbstractValue.Make([SpatialVelocity()]))
        self._flow = self.DeclareVectorInputPort("flow_velocity", 2)
        self._forces = [ExternallyAppliedSpatialForce() for _ in self.panels]
        for force, body in zip(self._forces, self._body_indices):
            force.body_index = BodyIndex(body)
            force.p_BoBq_B = np.zeros(3)
        self._cache = self.DeclareCacheEntry(
            "drag_loads",  # (P, 4): per panel (f_x, f_y, τ_z, power) in W [N, N, N·m, W]
            ValueProducer(allocate=lambda: AbstractValue.Make(np.zeros((len(self.panels), 4))),
                          calc=self._calc_loads),
            prerequisites_of_calc={self.all_input_ports_ticket()})
        self.DeclareAbstractOutputPort(
            "spatial_force", lambda: AbstractValue.Make([ExternallyAppliedSpatialForce()]),
            self._calc_spatial_force, prerequisites_of_calc={self._cache.ticket()})
        self.DeclareVectorOutputPort("drag", 3 * len(self.panels), self._calc_drag,
                                     prerequisites_of_calc={self._cache.ticket()})
        self.DeclareVectorOutputPort("power", 1, self._calc_power,
                                     prerequisites_of_calc={self._cache.ticket()})

    def _calc_loads(self, context, cache_value):
        poses = self._poses.Eval(context)
        velocities = self._velocities.Eval(context)
        flow_x, flow_y = _flow_xy(self._flow, context)
        kinematics = []  # (v relative to the water, ω, heading) once per body
        for body in self._bodies:
            R = poses[body].rotation().matrix()
            V = velocities[body]
            v = V.translational()
            kinematics.append(((v[0] - flow_x, v[1] - flow_y), V.rotational()[2], math.atan2(R[1, 0], R[0, 0])))
        loads = []
        for b, start, end, normal_area, axial_area, normal_cd, axial_cd in self._panel_args:
            v_rel, omega, heading = kinematics[b]
            loads.append(planar_panel_drag(v_rel, omega, heading, start, end, normal_area, axial_area,
                                           normal_cd, axial_cd, self.rho))
        cache_value.set_value(np.array(loads))

    def _calc_spatial_force(self, context, output):
        loads = self._cache.Eval(context)
        for force, (fx, fy, tau, _) in zip(self._forces, loads):
            force.F_Bq_W = SpatialForce([0.0, 0.0, tau], [fx, fy, 0.0])
        output.set_value(self._forces)

    def _calc_drag(self, context, output):
        output.SetFromVector(self._cache.Eval(context)[:, :3].ravel())

    def _calc_power(self, context, output):
        output.SetAtIndex(0, self._cache.Eval(context)[:, 3].sum())

    @staticmethod
    def AddToBuilder(builder, plant, panels, rho=WATER_DENSITY_KG_M3, name="link_drag"):
        """Adds a ``LinkDrag`` for ``panels`` to ``builder`` and connects it to the plant's body
        poses and velocities; returns the system."""
        return _connect_body_inputs(builder, plant, builder.AddNamedSystem(name, LinkDrag(plant, panels, rho)))


class LighthillThrust(LeafSystem):
    """Lighthill's elongated-body thrust at the tail's tip, thesis eq. (20)–(21).

    .. pydrake_system::

        name: LighthillThrust
        input_ports:
        - body_poses
        - body_spatial_velocities
        - flow_velocity (optional)
        output_ports:
        - spatial_force
        - thrust
        - tip_state

    At the tip T (the trailing edge, (L_N, 0, 0) in the last link's frame):
    ∂h/∂t = the tip's lateral (y_W) velocity relative to the water, ∂h/∂x = tan γ_N
    (the last link's slope), U = the oncoming flow's x component, and the instantaneous
    thrust T(t) = (m/2)(w² − U²(∂h/∂x)²) with w = ∂h/∂t (``form="thesis"``, default) or
    w = ∂h/∂t + U ∂h/∂x (``form="full_w"``); see ``hydrodynamics.lighthill_thrust``;
    ``form="large_amplitude"``: Lighthill's 1971 form (``large_amplitude_thrust``);
    ``reading``: how ∂h/∂t is read (``hydrodynamics.DH_DT_READINGS``).
    Its period mean is eq. (20). It is applied at the tip along the swimming direction
    (−x_W), with (``lateral_force``, default) the reactive force's lateral part F_y
    (``hydrodynamics.reactive_lateral_force``) along y_W. m = πρb²β/4 (eq. 21) is a numeric parameter (index 0), so it can be
    calibrated on a Context. ``flow_velocity`` (2) [m/s] is zero when unconnected
    (the tethered rig, U = 0). Outputs: ``thrust`` T [N] (positive forward);
    ``tip_state`` (x, y, ẋ, ẏ) of the tip in W [m, m/s].
    """

    def __init__(self, plant, body_name, p_BT, virtual_mass_kg_m, form="thesis", reading="material",
                 lateral_force=True):
        super().__init__()
        _check_model(form, reading, virtual_mass_kg_m)
        self.form, self.reading, self.lateral_force = form, reading, bool(lateral_force)
        self._body = int(plant.GetBodyByName(body_name).index())
        self._p_BT = np.asarray(p_BT, dtype=float)
        self._mass_index = self.DeclareNumericParameter(BasicVector([virtual_mass_kg_m]))
        self._poses = self.DeclareAbstractInputPort("body_poses", AbstractValue.Make([RigidTransform()]))
        self._velocities = self.DeclareAbstractInputPort("body_spatial_velocities",
                                                         AbstractValue.Make([SpatialVelocity()]))
        self._flow = self.DeclareVectorInputPort("flow_velocity", 2)
        self._force = ExternallyAppliedSpatialForce()
        self._force.body_index = BodyIndex(self._body)
        self._force.p_BoBq_B = self._p_BT
        self._cache = self.DeclareCacheEntry(
            "tip", ValueProducer(allocate=lambda: AbstractValue.Make(np.zeros(6)), calc=self._calc_tip),
            prerequisites_of_calc={self.all_input_ports_ticket(), self.all_parameters_ticket()})
        self.DeclareAbstractOutputPort(
            "spatial_force", lambda: AbstractValue.Make([ExternallyAppliedSpatialForce()]),
            self._calc_spatial_force, prerequisites_of_calc={self._cache.ticket()})
        self.DeclareVectorOutputPort("thrust", 1, lambda c, o: o.SetAtIndex(0, self._cache.Eval(c)[4]),
                                     prerequisites_of_calc={self._cache.ticket()})
        self.DeclareVectorOutputPort("tip_state", 4, lambda c, o: o.SetFromVector(self._cache.Eval(c)[:4]),
                                     prerequisites_of_calc={self._cache.ticket()})

    def virtual_mass(self, context):
        """The virtual mass m [kg/m] in ``context``."""
        return context.get_numeric_parameter(self._mass_index).GetAtIndex(0)

    def set_virtual_mass(self, context, virtual_mass_kg_m):
        """Sets the virtual mass m [kg/m] (a numeric parameter) in ``context``."""
        context.get_mutable_numeric_parameter(self._mass_index).SetAtIndex(0, virtual_mass_kg_m)

    def _calc_tip(self, context, cache_value):
        X_WB = self._poses.Eval(context)[self._body]
        V_WB = self._velocities.Eval(context)[self._body]
        flow_x, flow_y = _flow_xy(self._flow, context)
        R = X_WB.rotation().matrix()
        p, v, w = X_WB.translation(), V_WB.translational(), V_WB.rotational()[2]
        # Planar: the tip at distance L along the link's x axis (the links turn about z).
        rx, ry = R[0, 0] * self._p_BT[0], R[1, 0] * self._p_BT[0]
        tip = (p[0] + rx, p[1] + ry, v[0] - w * ry, v[1] + w * rx)
        heading = math.atan2(R[1, 0], R[0, 0])
        thrust, lateral = trailing_edge_force((tip[2] - flow_x, tip[3] - flow_y), heading, flow_x,
                                              self.virtual_mass(context), self.form, self.reading)[:2]
        cache_value.set_value(np.array([tip[0], tip[1], tip[2], tip[3], thrust,
                                        lateral if self.lateral_force else 0.0]))

    def _calc_spatial_force(self, context, output):
        thrust, lateral = self._cache.Eval(context)[4:6]
        self._force.F_Bq_W = SpatialForce([0.0, 0.0, 0.0], [-thrust, lateral, 0.0])
        output.set_value([self._force])

    @staticmethod
    def AddToBuilder(builder, plant, body_name, p_BT, virtual_mass_kg_m, form="thesis",
                     name="lighthill_thrust", reading="material", lateral_force=True):
        """Adds a ``LighthillThrust`` at point ``p_BT`` of body ``body_name`` to ``builder`` and
        connects it to the plant; returns the system."""
        system = LighthillThrust(plant, body_name, p_BT, virtual_mass_kg_m, form, reading, lateral_force)
        return _connect_body_inputs(builder, plant, builder.AddNamedSystem(name, system))


class TailHydrodynamics(LeafSystem):
    """Every hydrodynamic load on the planar tail from one evaluation per step: eq. (19)
    drag on each ``DragPanel`` and eq. (20)–(21) Lighthill thrust at the trailing edge,
    as joint torques for the plant's ``applied_generalized_force`` input.

    .. pydrake_system::

        name: TailHydrodynamics
        input_ports:
        - state
        - state_previous (optional)
        - flow_velocity (optional)
        - yaw_rate (optional)
        - history (when built with one)
        output_ports:
        - generalized_force
        - thrust
        - tip_state
        - drag
        - power
        - net_force
        - loads

    The same physics as ``LinkDrag`` and ``LighthillThrust`` together (a test holds them
    equal through the plant), composed in ``hydrodynamics.tail_loads`` from the plant's
    state (q, v) of the N joints instead of its body poses, so the hot loop pays for one
    Python system with vector ports. The tail is the planar chain of ``TailDesign``:
    joint 1 at the rig's origin, joints turning about z.

    ``history`` (only when built with ``history``): one vector holding ``state`` and
    ``state_previous`` (and the swimmer's ``body_state`` and ``body_state_previous``) at the
    slices ``history`` names, a ``StepHistory``'s output (``fishdrake.step_history``): the
    diagram's one C++ system of past samples, read in one evaluation. When it is built
    with it, the system reads that port and not the four.
    ``state_previous`` (2N): the plant state one step earlier. A discrete plant advances
    q with the new v (symplectic Euler), so its v is the mean velocity of the step that
    just ended, half a step behind q; when this port is connected the loads use the
    velocity extrapolated to the state's instant, v + ``velocity_extrapolation``·(v − v_prev)
    (½ for that scheme), so they are evaluated at one consistent instant — second order
    in the step instead of first. Unconnected: v as it is (a continuous plant).
    ``flow_velocity`` (2) [m/s]: the water's velocity relative to the rig in W; zero when
    unconnected (the tethered rig). ``yaw_rate`` (1) [rad/s]: the swimming body's turn
    rate about joint 1's axis (free swimming), which moves every point of the tail through
    the water; zero when unconnected. The virtual mass m [kg/m] is numeric parameter 0.

    ``generalized_force`` (N) [N·m] is the only output the dynamics pulls each step; the
    others come from the same cached evaluation, for loggers: ``thrust`` T [N] positive
    forward, ``tip_state`` (x, y, ẋ, ẏ) [m, m/s], ``drag`` (f_x, f_y, τ_z) per panel in W
    [N, N, N·m] (τ about the panel's link origin), ``power`` the drag's power [W] (≤ 0),
    ``net_force`` (F_x, F_y, M_z) [N, N, N·m] the applied loads' resultant in W, the moment
    about joint 1's axis (the rig's origin). Joint torques move the
    links exactly as the forces would, but the weld holding the base no longer carries
    the forces' resultant, so ``RigLoadCell`` takes ``net_force`` back in.
    ``apply_drag`` = False keeps the drag out of ``generalized_force`` (still reported).
    """

    def __init__(self, link_lengths, panels, panel_links, virtual_mass_kg_m, form="thesis",
                 rho=WATER_DENSITY_KG_M3, apply_drag=True, velocity_extrapolation=0.5, reading="material",
                 kernel="compiled", lateral_force=True, history=None):
        super().__init__()
        self.lateral_force = bool(lateral_force)
        _check_model(form, reading, virtual_mass_kg_m)
        if kernel not in LOADS_KERNELS:
            raise ValueError(f"loads kernel = {kernel!r} is not allowed; choose one of {', '.join(LOADS_KERNELS)}")
        self.kernel = kernel
        self.reading = reading
        self.link_lengths = tuple(float(x) for x in link_lengths)
        n = len(self.link_lengths)
        self.panels = list(panels)
        for panel, link in zip(self.panels, panel_links):
            if not panel.end_m > panel.start_m:
                raise ValueError(f"panel on {panel.body_name}: end_m = {panel.end_m} must exceed "
                                 f"start_m = {panel.start_m}")
            if not 0 <= link < n:
                raise ValueError(f"panel on {panel.body_name}: link index {link} is not in 0…{n - 1}")
        self._panel_args = [(int(link), p.start_m, p.end_m, p.normal_area_m2, p.axial_area_m2, p.normal_cd,
                             p.axial_cd) for p, link in zip(self.panels, panel_links)]
        self.form, self.rho, self.apply_drag = form, float(rho), bool(apply_drag)
        self.velocity_extrapolation = float(velocity_extrapolation)
        self._n = n
        self._lengths = np.array(self.link_lengths)
        self._panel_table = np.array(self._panel_args, dtype=float).reshape(-1, 7)
        self._kernels = loads_kernel_module() if kernel == "compiled" else None
        self._codes = None if self._kernels is None else (self._kernels.FORM_CODES[form],
                                                          self._kernels.READING_CODES[reading])
        self._mass_index = self.DeclareNumericParameter(BasicVector([virtual_mass_kg_m]))
        self._state = self.DeclareVectorInputPort("state", 2 * n)
        self._previous = self.DeclareVectorInputPort("state_previous", 2 * n)
        self._flow = self.DeclareVectorInputPort("flow_velocity", 2)
        self._yaw_rate = self.DeclareVectorInputPort("yaw_rate", 1)
        self._declare_swim_state()
        # ``history`` = (size, {port name: slice}): the states and their previous steps in
        # one input (see the docstring); the diagram connects it, so the hot path reads it
        # without asking whether it has a value.
        self._history = None
        if history is not None:
            size, slices = history
            self._history_slices = [slices[name] for name in self._history_names()]
            self._history = self.DeclareVectorInputPort("history", int(size))
        self._hot = self._bind_hot_path()
        # One Python evaluation per step: ``loads`` is computed (and cached by its port);
        # the named outputs are slices of it. ``AddToBuilder`` splits it with a C++
        # Demultiplexer so the plant pulls its torques without a second Python call.
        self._loads = self.DeclareVectorOutputPort(
            "loads", max(part.stop for part in self.layout().values()), self._calc_loads,
            # [τ (N) | T | tip (4) | drag (3P) | power | resultant (3)] (+ the swimming body's parts)
            prerequisites_of_calc={self.all_input_ports_ticket(), self.all_parameters_ticket(), self.xd_ticket()})
        for name, part in self.layout().items():
            self.DeclareVectorOutputPort(name, part.stop - part.start,
                                         lambda c, o, part=part: o.SetFromVector(self._loads.Eval(c)[part]),
                                         prerequisites_of_calc={self._loads.cache_entry().ticket()})

    def layout(self):
        """{output name: slice of the ``loads`` vector} — ``loads`` is every output in one
        vector, for a single logger (split it back with these slices)."""
        n, p = self._n, len(self.panels)
        return {"generalized_force": slice(0, n), "thrust": slice(n, n + 1), "tip_state": slice(n + 1, n + 5),
                "drag": slice(n + 5, n + 5 + 3 * p), "power": slice(n + 5 + 3 * p, n + 6 + 3 * p),
                "net_force": slice(n + 6 + 3 * p, n + 9 + 3 * p)}

    def _declare_swim_state(self):
        """Hook for ``SwimmingTailHydrodynamics``: nothing to declare here."""

    @staticmethod
    def _history_names():
        """The ports the ``history`` input stands for, in the order ``_history_values`` returns them."""
        return ("state", "state_previous")

    def _history_starts(self):
        """Where ``_history_names``' values start in the ``history`` input (int array)."""
        return np.array([part.start for part in self._history_slices], dtype=np.int64)

    def _bind_hot_path(self):
        """The hot path: the compiled kernel on the ``history`` input, every constant bound
        (None for the Python kernel or without ``history``); called with (out, y, m, flow_x,
        flow_y, yaw_rate)."""
        if self._kernels is None or self._history is None:
            return None
        return functools.partial(self._kernels.tail_loads_from_history, self._lengths, self._history_starts(),
                                 self.velocity_extrapolation, self._panel_table, *self._codes, self.rho,
                                 self.apply_drag, self.lateral_force)

    def _history_values(self, context):
        """The values of ``_history_names``' ports, from the one ``history`` input."""
        y = self._history.Eval(context)
        return [y[part] for part in self._history_slices]

    def virtual_mass(self, context):
        """The virtual mass m [kg/m] in ``context``."""
        return context.get_numeric_parameter(self._mass_index).GetAtIndex(0)

    def set_virtual_mass(self, context, virtual_mass_kg_m):
        """Sets the virtual mass m [kg/m] (a numeric parameter) in ``context``."""
        context.get_mutable_numeric_parameter(self._mass_index).SetAtIndex(0, virtual_mass_kg_m)

    def _flow_and_yaw_rate(self, context):
        """The water's velocity relative to the rig (x, y) [m/s] and the body's turn rate
        [rad/s] the loads see: from the optional inputs (zero when unconnected)."""
        yaw_rate = self._yaw_rate.Eval(context)[0] if self._yaw_rate.HasValue(context) else 0.0
        return _flow_xy(self._flow, context), yaw_rate

    def _state_pair(self, context, now, previous, first):
        """(x, x_previous) of ports ``now`` and ``previous`` (None when ``previous`` is not
        connected), or, where ``history`` is built, its values ``first`` and ``first`` + 1."""
        if self._history is not None:
            return tuple(self._history_values(context)[first:first + 2])
        return now.Eval(context), previous.Eval(context) if previous.HasValue(context) else None

    def _joint_states(self, context):
        """(x, x_previous): the joints' state and the one a step earlier (``_state_pair``)."""
        return self._state_pair(context, self._state, self._previous, 0)

    def _joint_state(self, context):
        """(q, v) of the joints as lists, v at q's instant (``velocity_extrapolation``)."""
        n = self._n
        x, previous = self._joint_states(context)
        x = x.tolist()
        q, v = x[:n], x[n:]
        k = self.velocity_extrapolation
        if k and previous is not None:
            v_prev = previous.tolist()[n:]
            v = [vi + k * (vi - pi) for vi, pi in zip(v, v_prev)]
        return q, v

    def _load_values(self, context, q, v, flow_and_yaw_rate=None):
        # The hot path: plain floats throughout, one list built for the output.
        flow, yaw_rate = self._flow_and_yaw_rate(context) if flow_and_yaw_rate is None else flow_and_yaw_rate
        tau, net, drag, thrust, tip = tail_loads(self.link_lengths, q, v, flow,
                                                 self._panel_args, self.virtual_mass(context), self.form, self.rho,
                                                 self.apply_drag, yaw_rate, self.reading, self.lateral_force)
        values = tau + [thrust]
        values += tip
        power = 0.0
        for fx, fy, tz, p in drag:
            values += (fx, fy, tz)
            power += p
        values.append(power)
        values += net
        return values

    def _calc_loads(self, context, output):
        if self._hot is not None:
            # The hot path (compiled, on the history input): the kernel writes the output
            # in place, every constant argument bound once.
            flow, yaw_rate = self._flow_and_yaw_rate(context)
            self._hot(output.get_mutable_value(), self._history.Eval(context),
                      context.get_numeric_parameter(self._mass_index).GetAtIndex(0), flow[0], flow[1], yaw_rate)
            return
        if self.kernel == "compiled":
            x, previous, k = self._kernel_state(context)
            flow, yaw_rate = self._flow_and_yaw_rate(context)
            out = np.empty(output.size())
            self._kernels.tail_loads_into(
                out, self._lengths, x, previous, k, flow[0], flow[1], yaw_rate, self._panel_table,
                self.virtual_mass(context), *self._codes, self.rho, self.apply_drag, self.lateral_force)
            output.SetFromVector(out)
            return
        q, v = self._joint_state(context)
        output.SetFromVector(self._load_values(context, q, v))

    def _kernel_state(self, context):
        """(x, x_previous, extrapolation) for the compiled kernel: the joints' state, the one a
        step earlier (``x`` itself when unconnected) and the factor (0 when unconnected)."""
        x, previous = self._joint_states(context)
        k = self.velocity_extrapolation
        if k and previous is not None:
            return x, previous, k
        return x, x, 0.0

    @staticmethod
    def AddToBuilder(builder, plant, link_lengths, panels, panel_links, virtual_mass_kg_m, form="thesis",
                     rho=WATER_DENSITY_KG_M3, apply_drag=True, velocity_extrapolation=0.5, name="hydrodynamics",
                     connect_output=True, reading="material", state_port=None, kernel="compiled", lateral_force=True,
                     history=None):
        """Adds the system, reads the plant's state and (``connect_output``) applies its
        torques to the plant. A discrete plant's state and its previous step come through
        the ``history`` input: ``history``, a ``StepHistory`` that holds ``state_port`` as
        "tail_state" with ``plant_state_lag`` past samples (the station shares one with the
        servo law), or one of the loads' own (``loads_history``). Also adds ``{name}_split``,
        a C++ ``Demultiplexer`` of ``loads`` into the parts of ``layout()``: read the
        outputs through ``split_port(builder, system, part)`` and each step costs one Python
        call. ``state_port``: the joints' (q, v) output (default the plant's whole state)."""
        state_port = plant.get_state_output_port() if state_port is None else state_port
        history = loads_history(builder, plant, name, {"tail_state": state_port}, history)
        system = TailHydrodynamics(link_lengths, panels, panel_links, virtual_mass_kg_m, form, rho, apply_drag,
                                   velocity_extrapolation, reading, kernel, lateral_force,
                                   history_layout(history, plant, {"state": "tail_state"}))
        return _wire_tail_hydrodynamics(builder, system, name, connect_output, state_port, history, plant)


def loads_history(builder, plant, name, signals, history=None):
    """The ``StepHistory`` the loads of a discrete ``plant`` read ``signals`` ({signal name:
    output port}) from: ``history`` as given (it must hold them with ``plant_state_lag``
    past samples), else a new one, ``{name}_history``, of their own. None for a continuous
    plant (no previous step)."""
    if history is not None or not plant.time_step() > 0:
        return history
    lag = plant_state_lag(plant)
    return AddStepHistory(builder, plant.time_step(), [(signal, port, lag) for signal, port in signals.items()],
                          name=f"{name}_history")


def history_layout(history, plant, ports):
    """The ``history`` argument of ``TailHydrodynamics`` for a ``StepHistory`` (None: None):
    (size, {port: slice}) for each of ``ports`` ({port name: signal}) now and, as
    ``{port}_previous``, one plant step back (``plant_state_lag``)."""
    if history is None:
        return None
    lag = plant_state_lag(plant)
    slices = {}
    for port, signal in ports.items():
        slices[port] = history.columns(signal)
        slices[f"{port}_previous"] = history.columns(signal, lag)
    return history.size(), slices


def _wire_tail_hydrodynamics(builder, system, name, connect_output, state_port, history, plant):
    """Adds ``system`` (a TailHydrodynamics) to the builder, reading ``history``'s output
    (or, without one, the plant's ``state_port``), with the C++ Demultiplexer
    ``{name}_split`` of ``loads``; applies its torques to the plant when ``connect_output``."""
    from pydrake.systems.primitives import Demultiplexer

    builder.AddNamedSystem(name, system)
    if history is not None:
        builder.Connect(history.output_port(), system.GetInputPort("history"))
    else:
        builder.Connect(state_port, system.GetInputPort("state"))
    system.step_history = history
    split = builder.AddNamedSystem(f"{name}_split", Demultiplexer(
        [part.stop - part.start for part in system.layout().values()]))
    builder.Connect(system.GetOutputPort("loads"), split.get_input_port())
    system.split = split
    if connect_output:
        builder.Connect(split_port(system, "generalized_force"), plant.get_applied_generalized_force_input_port())
    return system


class SwimmingTailHydrodynamics(TailHydrodynamics):
    """``TailHydrodynamics`` of a tail whose base swims: the plant carries the swimming
    body as a forebody on a free base joint (``station``: a ``PlanarJoint`` in x, y, ψ, or
    a ``PrismaticJoint`` in x when sway and yaw are off), so Drake's MultibodyPlant
    integrates the whole swimmer — the forebody, the tail's links and their coupling — and
    this system adds the water's loads on both, from one Python evaluation per step.

    .. pydrake_system::

        name: SwimmingTailHydrodynamics
        input_ports:
        - state
        - state_previous (optional)
        - flow_velocity (optional, ignored)
        - yaw_rate (optional, ignored)
        - body_state
        - body_state_previous (optional)
        - history (when built with one)
        output_ports:
        - generalized_force
        - thrust
        - tip_state
        - drag
        - power
        - net_force
        - base_force
        - swim_state
        - loads

    ``state`` (2N) is the tail's joints' (q, v) and ``body_state`` the base joint's (q, v):
    (x, y, ψ, ẋ, ẏ, ψ̇) of the body's centre of mass G in W for the planar base, (x, ẋ)
    for the prismatic one (``swim_dynamics.base_swim_state``). The tail's loads see the
    body's motion: the flow past the tail's base (``rig_flow``: (u, v − x_g·r) in the rig
    frame) and its turn rate r. The base joint's velocity, like the joints', is half a step
    behind its position in the discrete plant; with ``body_state_previous`` connected it is
    extrapolated to the position's instant by ``velocity_extrapolation`` as the joints' is,
    so the body's drag and the flow past the tail are read at the position's instant (the
    sway/yaw-free mean speed at 5 ms: +1.29 % of its step → 0 limit without it, +0.23 %
    with it; the whole scheme stays first order, the sway acceleration below among its
    terms). ``base_force`` is the base joint's generalized force:
    the water's resultant on the tail moved to G plus the forebody's own loads (eq. 28's
    drag, the sway and yaw damping, the added mass the rigid forebody does not carry:
    ``swim_dynamics.forebody_loads``, whose sway acceleration is the difference of
    ``body_state`` and ``body_state_previous`` over the step, explicit and first order).
    ``swim_state`` (6) is s = (x, y, ψ, u, v, r) at the position's instant. ``surge`` = "lighthill" replaces the tail's resultant along the
    body's axis by the reactive thrust (``thrust_source: lighthill``): the joints still
    feel every load.
    """

    def __init__(self, link_lengths, panels, panel_links, virtual_mass_kg_m, swim_params, time_step_s,
                 form="thesis", rho=WATER_DENSITY_KG_M3, apply_drag=True, velocity_extrapolation=0.5,
                 reading="material", lateral_dynamics=True, surge="net", kernel="compiled", lateral_force=True,
                 history=None):
        if not np.isfinite(time_step_s) or time_step_s <= 0:
            raise ValueError(f"time_step_s = {time_step_s!r} must be finite and > 0 s")
        if surge not in ("net", "lighthill"):
            raise ValueError(f"surge must be 'net' or 'lighthill', got {surge!r}")
        self.swim_params, self.time_step_s = swim_params, float(time_step_s)
        self.lateral_dynamics, self.surge = bool(lateral_dynamics), surge
        self._nb = 3 if self.lateral_dynamics else 1
        p = swim_params
        self._swim_table = np.array([p.center_of_mass_ahead_m, p.drag_factor, p.Y_am_kg - p.X_am_kg,
                                     *p.damping_coefficients])
        super().__init__(link_lengths, panels, panel_links, virtual_mass_kg_m, form, rho, apply_drag,
                         velocity_extrapolation, reading, kernel, lateral_force, history)
        self._net_slice = self.layout()["net_force"]

    def _declare_swim_state(self):
        self._body = self.DeclareVectorInputPort("body_state", 2 * self._nb)
        self._body_previous = self.DeclareVectorInputPort("body_state_previous", 2 * self._nb)

    def layout(self):
        parts = super().layout()
        end = max(part.stop for part in parts.values())
        parts["base_force"] = slice(end, end + self._nb)
        parts["swim_state"] = slice(end + self._nb, end + self._nb + 6)
        return parts

    @staticmethod
    def _history_names():
        return ("state", "state_previous", "body_state", "body_state_previous")

    def _bind_hot_path(self):
        """As ``TailHydrodynamics._bind_hot_path``, called with (out, y, m)."""
        if self._kernels is None or self._history is None:
            return None
        return functools.partial(self._kernels.swimming_loads_from_history, self._lengths, self._history_starts(),
                                 self.velocity_extrapolation, self._nb, self._panel_table, *self._codes, self.rho,
                                 self.apply_drag, self._swim_table, self.time_step_s, self.surge == "lighthill",
                                 self.lateral_force)

    def _body_states(self, context):
        """(body, body_previous): the base joint's (q, v) and the one a step earlier (``_state_pair``)."""
        return self._state_pair(context, self._body, self._body_previous, 2)

    def _swim_state(self, x):
        x = x.tolist()
        return base_swim_state(x[:self._nb], x[self._nb:])

    def _body_state(self, body, previous):
        """The swim state s at the plant state's instant: the base joint's v extrapolated as
        the joints' is (``velocity_extrapolation``)."""
        nb, k = self._nb, self.velocity_extrapolation
        x = body.tolist()
        q_base, v_base = x[:nb], x[nb:]
        if k and previous is not None:
            v_prev = previous.tolist()[nb:]
            v_base = [vi + k * (vi - pi) for vi, pi in zip(v_base, v_prev)]
        return base_swim_state(q_base, v_base)

    def _calc_loads(self, context, output):
        if self._hot is not None:
            # The hot path (compiled, on the history input): the kernel writes the output
            # in place, every constant argument bound once.
            self._hot(output.get_mutable_value(), self._history.Eval(context),
                      context.get_numeric_parameter(self._mass_index).GetAtIndex(0))
            return
        body, body_previous = self._body_states(context)
        if self.kernel == "compiled":
            x, previous, k = self._kernel_state(context)
            has_previous = body_previous is not None
            out = np.empty(output.size())
            self._kernels.swimming_loads_into(
                out, self._lengths, x, previous, k, body, body_previous if has_previous else body,
                self.velocity_extrapolation, has_previous, self._nb, self._panel_table, self.virtual_mass(context),
                *self._codes, self.rho, self.apply_drag, self._swim_table, self.time_step_s, self.surge == "lighthill",
                self.lateral_force)
            output.SetFromVector(out)
            return
        q, v = self._joint_state(context)
        swim = self._body_state(body, body_previous)
        values = self._load_values(context, q, v, (rig_flow(swim, self.swim_params), swim[5]))
        sway_rate = 0.0
        if self.lateral_dynamics and body_previous is not None:
            sway_rate = (self._swim_state(body)[4] - self._swim_state(body_previous)[4]) / self.time_step_s
        resultant = values[self._net_slice]
        if self.surge == "lighthill":  # the rig's x is the body's −x: the reactive thrust alone along the axis
            resultant[0] = -values[self._n]
        base = base_generalized_force(swim, resultant, forebody_loads(swim, sway_rate, self.swim_params),
                                      self.swim_params)
        values += base if self.lateral_dynamics else base[:1]
        values += swim
        output.SetFromVector(values)

    @staticmethod
    def AddToBuilder(builder, plant, link_lengths, panels, panel_links, virtual_mass_kg_m, swim_params,
                     body_instance, tail_instance, form="thesis", rho=WATER_DENSITY_KG_M3, apply_drag=True,
                     velocity_extrapolation=0.5, name="hydrodynamics", reading="material", lateral_dynamics=True,
                     surge="net", kernel="compiled", lateral_force=True, history=None):
        """As ``TailHydrodynamics.AddToBuilder`` for a discrete plant whose model instance
        ``body_instance`` holds the swimmer's base joint and ``tail_instance`` the tail's
        joints: ``history`` (or the loads' own) holds their states as "tail_state" and
        "body_state", each with its previous step. The outputs are not connected to the
        plant: its applied generalized force is ``generalized_force`` on the tail's joints
        and ``base_force`` on the base joint."""
        if not plant.time_step() > 0:
            raise ValueError("SwimmingTailHydrodynamics reads the body's previous step: the plant must be discrete "
                             "(time_step > 0)")
        tail = plant.get_state_output_port(tail_instance)
        history = loads_history(builder, plant, name, {"tail_state": tail,
                                                       "body_state": plant.get_state_output_port(body_instance)},
                                history)
        system = SwimmingTailHydrodynamics(
            link_lengths, panels, panel_links, virtual_mass_kg_m, swim_params, plant.time_step(), form, rho,
            apply_drag, velocity_extrapolation, reading, lateral_dynamics, surge, kernel, lateral_force,
            history_layout(history, plant, {"state": "tail_state", "body_state": "body_state"}))
        return _wire_tail_hydrodynamics(builder, system, name, False, tail, history, plant)

    def start_body_history(self, root_context, body_state):
        """Fills the body's past samples in the step history (from ``AddToBuilder``) in
        ``root_context`` with the base joint's initial (q, v) ``body_state``: a body started
        at speed U₀ has moved at U₀ before, and a zero history would extrapolate its first
        step to 1.5·U₀."""
        self.step_history.start(root_context, "body_state", body_state)


def split_port(system, part):
    """The C++ output port of ``TailHydrodynamics.AddToBuilder``'s Demultiplexer that
    carries ``part`` (a key of ``system.layout()``): the same values as the system's own
    port of that name, without a Python call per read."""
    return system.split.get_output_port(list(system.layout()).index(part))


class RigLoadCell(LeafSystem):
    """The rig's load cell: the forward force the tail exerts on its base.

    .. pydrake_system::

        name: RigLoadCell
        input_ports:
        - reaction_forces
        - applied_force (optional)
        output_ports:
        - body_force
        - thrust
        - lateral_force
        - yaw_moment

    Reads the plant's ``reaction_forces`` at the weld joint that holds the tail's base
    (F_CJc_Jc on the base, whose joint frame is aligned with W) and reports its x
    component: the world pushes the base toward +x exactly as hard as the tail pulls it
    forward (−x). So ``thrust`` [N] is positive forward and includes the drag and the
    links' inertial reactions, as a real load cell does.

    ``lateral_force`` and ``yaw_moment`` (simulation only: the rig measures x alone) are
    the rest of the tail's load on the body, in the swimming body's frame (x_b forward
    = −x_W, y_b = −y_W, z up): F_cy = R_y [N] and M_hz = −R_τz [N·m] about joint 1's axis,
    taken as the body's yaw axis — what eq. (23)–(24) need in free swimming. ``body_force``
    is the three together, (F_cx, F_cy, M_hz). On the free swimmer the weld is the one
    between the forebody and the tail's base, whose frame turns with the body: the same
    reading in the body frame.

    ``applied_force`` (3): the resultant (F_x, F_y, M_z about joint 1) in W [N, N, N·m] of
    external loads that reach the plant as joint torques (``TailHydrodynamics``). Newton's
    law for the whole tail, R + F = Σ m a, gives the weld's real reaction R = R_plant − F,
    since the plant's weld then only carries Σ m a; unconnected, no loads are applied that
    way.
    """

    def __init__(self, plant, weld_joint_index):
        super().__init__()
        self._joint = int(weld_joint_index)
        port = self.DeclareAbstractInputPort("reaction_forces", AbstractValue.Make([SpatialForce()]))
        self._applied = self.DeclareVectorInputPort("applied_force", 3)
        # Depends on the inputs only, not on time: the integrator's stages within
        # one plant step reuse the cached value.
        # One evaluation for all four outputs: ``body_force`` is computed (and cached by its
        # port); the others are its parts.
        body_force = self.DeclareVectorOutputPort(
            "body_force", 3, lambda c, o: o.SetFromVector(self._reaction(c) * [1, 1, -1]),
            prerequisites_of_calc={port.ticket(), self._applied.ticket()})
        for i, name in enumerate(("thrust", "lateral_force", "yaw_moment")):
            self.DeclareVectorOutputPort(name, 1, lambda c, o, i=i: o.SetAtIndex(0, body_force.Eval(c)[i]),
                                         prerequisites_of_calc={body_force.cache_entry().ticket()})

    def _reaction(self, context):
        """(R_x, R_y, R_τz) of the world on the base, with joint-torque loads added back."""
        F = self.get_input_port(0).Eval(context)[self._joint]
        reaction = np.array([F.translational()[0], F.translational()[1], F.rotational()[2]])
        if self._applied.HasValue(context):
            reaction -= self._applied.Eval(context)
        return reaction
