"""The tail's models for the link study: the servos' limits and the loads of the pinned
tail in water.

``PlanarTail`` (the closed-form planar inverse dynamics of ``fishdrake.planar_dynamics``) is
the model every solve and check uses; ``TailLoads`` computes the same torques with
``MultibodyPlant.CalcInverseDynamics`` and is what the tests hold it to. The water model
(which loads act and with which coefficients) is chosen in one place, ``water_params``:
when the force model changes (e.g. the fin's normal force from Lighthill's reactive term
alone), only that function and ``fishdrake.planar_dynamics`` change.
"""

import dataclasses
import functools
import math
from dataclasses import dataclass

import numpy as np
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import MultibodyForces

from fishdrake import servo
from fishdrake.hydrodynamics import lighthill_thrust, planar_panel_drag, trailing_edge_force
from fishdrake.planar_dynamics import PlanarTailParams, chain_inverse_dynamics
from fishdrake.scenario import HydroConfig, Scenario
from fishdrake.station import drag_panels, virtual_mass_from
from fishdrake.tail_model import TailDesign, link_name, make_tail_urdf


#: The share of the XM430's torque–speed line every design leaves unused: a design may load a
#: joint to |τ|/τ_stall + |ω|/ω₀ ≤ 1 − this. The thesis is silent; 10 % stands for a warm
#: servo (the stall torque falls as the winding heats) or a supply sagging from 12 V towards
#: 11 V (both the stall torque and the no-load speed scale with the voltage: 11/12 = 0.92).
#: The unbounded designs otherwise sit at 0.99–0.999 of the line, with no margin at all.
DEFAULT_LINE_MARGIN = 0.10


@dataclass(frozen=True)
class ServoLimits:
    """The XM430-W350-T's limits at 12 V (ROBOTIS e-Manual specifications) and the margin a
    design leaves on its torque–speed line (``line_margin``, DEFAULT_LINE_MARGIN): the
    reported motor duty is always against the full line, the verdicts against 1 − margin."""

    torque_nm: float = servo.STALL_TORQUE_NM  # stall torque [N·m]
    speed_rad_s: float = servo.NO_LOAD_SPEED_RAD_S  # no-load speed [rad/s]
    line_margin: float = DEFAULT_LINE_MARGIN  # share of the motor line left unused [-], in [0, 1)

    def __post_init__(self):
        for name in ("torque_nm", "speed_rad_s"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"servo limit {name} = {value!r} must be finite and > 0")
        if not np.isfinite(self.line_margin) or not 0 <= self.line_margin < 1:
            raise ValueError(f"line_margin = {self.line_margin!r} must be in [0, 1): the share of the motor line "
                             f"|τ|/τ_stall + |ω|/ω₀ ≤ 1 a design leaves unused (e.g. 0.1 for 10 %)")

    @property
    def usable_line(self):
        """The motor duty a design may reach: 1 − ``line_margin``."""
        return 1.0 - self.line_margin


def tail_setup(link_lengths_m, hydro, virtual_mass_kg_m, design):
    """(hydro, TailDesign with these lengths and zero joint damping, m [kg/m]; 0 with the
    thrust off): what TailLoads and PlanarTail share."""
    hydro = HydroConfig() if hydro is None else hydro
    base = TailDesign() if design is None else design
    design = dataclasses.replace(base, link_lengths_m=tuple(float(v) for v in link_lengths_m), joint_damping_nm_s=0.0)
    if virtual_mass_kg_m is None:
        scenario = Scenario(hydro=hydro)
        scenario.tail.fin_width_m = design.fin_width_m
        virtual_mass_kg_m = virtual_mass_from(scenario)
    if not np.isfinite(virtual_mass_kg_m) or virtual_mass_kg_m < 0:
        raise ValueError(f"virtual_mass_kg_m = {virtual_mass_kg_m!r} must be finite and ≥ 0")
    return hydro, design, float(virtual_mass_kg_m) if hydro.enable_thrust else 0.0


def water_params(design, hydro, virtual_mass_kg_m):
    """The study's water model for one tail design: the ``PlanarTailParams`` (panels' eq. 19
    drag coefficients and areas, the tip's Lighthill virtual mass, the water's density) that
    every torque, thrust and drag of the study is computed with."""
    return PlanarTailParams.from_design(design, hydro, virtual_mass_kg_m)


class TailLoads:
    """Inverse dynamics of one tail design in water: the joint torques [N·m] that make the
    welded tail follow (q, v, v̇) while the drag panels and the tip's Lighthill thrust act
    on it (see the module docstring)."""

    def __init__(self, link_lengths_m, hydro=None, virtual_mass_kg_m=None, design=None):
        self.hydro, self.design, self.virtual_mass_kg_m = tail_setup(link_lengths_m, hydro, virtual_mass_kg_m, design)
        n = self.design.num_links
        plant = MultibodyPlant(0.0)
        Parser(plant).AddModelsFromString(make_tail_urdf(self.design), "urdf")
        plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("tail_base"))
        plant.mutable_gravity_field().set_gravity_vector([0.0, 0.0, 0.0])  # neutrally buoyant, planar
        plant.Finalize()
        self.plant = plant
        self.context = plant.CreateDefaultContext()
        self.forces = MultibodyForces(plant)
        self.panels = drag_panels(self.design, self.hydro) if self.hydro.enable_drag else []
        self._panel_bodies = [plant.GetBodyByName(p.body_name) for p in self.panels]
        self._tip_body = plant.GetBodyByName(link_name(n - 1))
        self._tip_length = self.design.link_lengths_m[-1]
        self.num_links = n

    def link_inertia_about_joint(self, i):
        """I_O,zz of link i alone about its own joint axis [kg·m²] (for hand checks)."""
        mass, com, inertia = self.design.link_inertial(i)
        return inertia[2, 2] + mass * (com[0] ** 2 + com[1] ** 2)

    def joint_torques(self, q, v, vdot):
        """(τ (K, N) [N·m], tip lateral velocity (K,) [m/s], thrust (K,) [N]) along K samples."""
        q, v, vdot = (np.atleast_2d(np.asarray(a, dtype=float)) for a in (q, v, vdot))
        if not (q.shape == v.shape == vdot.shape) or q.shape[1] != self.num_links:
            raise ValueError(f"q, v, v̇ must each be (samples, {self.num_links}); got {q.shape}, {v.shape}, "
                             f"{vdot.shape}")
        plant, context, forces, world = self.plant, self.context, self.forces, self.plant.world_frame()
        rho = self.hydro.water_density_kg_m3
        tau = np.empty_like(q)
        tip_v = np.empty(q.shape[0])
        thrust = np.empty(q.shape[0])
        zero = np.zeros(3)
        for k in range(q.shape[0]):
            plant.SetPositions(context, q[k])
            plant.SetVelocities(context, v[k])
            forces.SetZero()
            for panel, body in zip(self.panels, self._panel_bodies):
                R = body.EvalPoseInWorld(context).rotation().matrix()
                V = body.EvalSpatialVelocityInWorld(context)
                vel, w = V.translational(), V.rotational()[2]
                fx, fy, tz, _ = planar_panel_drag((vel[0], vel[1]), w, math.atan2(R[1, 0], R[0, 0]), panel.start_m,
                                                  panel.end_m, panel.normal_area_m2, panel.axial_area_m2,
                                                  panel.normal_cd, panel.axial_cd, rho)
                body.AddInForce(context, zero, SpatialForce([0.0, 0.0, tz], [fx, fy, 0.0]), world, forces)
            X = self._tip_body.EvalPoseInWorld(context)
            V = self._tip_body.EvalSpatialVelocityInWorld(context)
            R = X.rotation().matrix()
            rx, ry = R[0, 0] * self._tip_length, R[1, 0] * self._tip_length  # p_BoT_W
            tip_v[k] = V.translational()[1] + V.rotational()[2] * rx
            thrust[k] = lighthill_thrust(tip_v[k], 0.0, 0.0, self.virtual_mass_kg_m)  # U = 0, tethered
            if self.virtual_mass_kg_m > 0:
                lateral = 0.0
                if self.hydro.lateral_reactive_force:  # the reactive force's lateral part, U = 0
                    tip_vx = V.translational()[0] - V.rotational()[2] * ry
                    heading = math.atan2(R[1, 0], R[0, 0])
                    lateral = trailing_edge_force((tip_vx, tip_v[k]), heading, 0.0, self.virtual_mass_kg_m)[1]
                # (−T, F_y) at the tip T, T along −x_W. AddInForce takes the point as p_BoT_E,
                # expressed in the force's frame E (here W), not in B.
                self._tip_body.AddInForce(context, np.array([rx, ry, 0.0]),
                                          SpatialForce(zero, [-thrust[k], lateral, 0.0]), world, forces)
            tau[k] = plant.CalcInverseDynamics(context, vdot[k], forces)
        return tau, tip_v, thrust


class PlanarTail:
    """TailLoads' interface on the closed-form planar model (``fishdrake.planar_dynamics``):
    the study's torque model, checked against TailLoads' plant in the tests."""

    def __init__(self, link_lengths_m, hydro=None, virtual_mass_kg_m=None, design=None):
        self.hydro, self.design, self.virtual_mass_kg_m = tail_setup(link_lengths_m, hydro, virtual_mass_kg_m, design)
        self.params = water_params(self.design, self.hydro, self.virtual_mass_kg_m)
        self.lengths = np.asarray(self.design.link_lengths_m, dtype=float)
        self.num_links = self.lengths.size

    def chain_loads(self, q, v, vdot):
        """The joint torques and the loads of the pinned tail in water for motions ``q``, ``v``,
        ``vdot`` (each samples × links), from ``chain_inverse_dynamics``."""
        q, v, vdot = (np.atleast_2d(np.asarray(a, dtype=float)) for a in (q, v, vdot))
        if not (q.shape == v.shape == vdot.shape) or q.shape[1] != self.num_links:
            raise ValueError(f"q, v, v̇ must each be (samples, {self.num_links}); got {q.shape}, {v.shape}, "
                             f"{vdot.shape}")
        return chain_inverse_dynamics(self.lengths, q, v, vdot, self.params)

    def joint_torques(self, q, v, vdot):
        """(τ (K, N) [N·m], tip lateral velocity (K,) [m/s], thrust (K,) [N]), as TailLoads."""
        loads = self.chain_loads(q, v, vdot)
        return loads.tau, loads.tip_lateral_velocity, loads.thrust


def study_virtual_mass(species_name, virtual_mass_kg_m=None, hydro=None):
    """(m [kg/m], where it came from) for the study's Lighthill thrust
    (``scenarios.lighthill_virtual_mass`` on the built tail's fin and ``hydro``'s water):
    by default the joint fit's (one coefficient for every species), the m ``fishdrake
    simulate`` uses, so the study's thrusts and speeds are on the rig's scale."""
    hydro = HydroConfig() if hydro is None else hydro
    return _virtual_mass(species_name, virtual_mass_kg_m, hydro.water_density_kg_m3, hydro.beta)


@functools.lru_cache(maxsize=64)
def _virtual_mass(species_name, virtual_mass_kg_m, rho, beta):
    """``study_virtual_mass`` once per process and arguments (it reads the shipped scenario
    file: a tenth of a validation run's time)."""
    from fishdrake.scenarios import lighthill_virtual_mass

    return lighthill_virtual_mass(species_name, TailDesign().fin_width_m, virtual_mass_kg_m, rho, beta)


def calibration_virtual_masses(hydro=None, fin_width_m=None):
    """(labels, m [kg/m]) of the study's calibration band: the added-mass coefficient C_m of
    the joint fit and of each species' own fit (``calibration_table.coefficient_for``, the
    shipped table for ``hydro``'s model), each as m = C_m π ρ b²/4 on the built fin (eq. 21)."""
    from fishdrake.calibration_table import coefficient_for, eq21_mass_per_coefficient
    from fishdrake.species import SPECIES_NAMES

    hydro = HydroConfig() if hydro is None else hydro
    unit = eq21_mass_per_coefficient(TailDesign().fin_width_m if fin_width_m is None else fin_width_m,
                                     hydro.water_density_kg_m3)
    labels = ["joint fit"] + [f"{name}'s fit" for name in SPECIES_NAMES]
    coefficients = [coefficient_for(hydro, SPECIES_NAMES[0], "joint")[0]] + [
        coefficient_for(hydro, name, "per_species")[0] for name in SPECIES_NAMES]
    return tuple(labels), np.array(coefficients) * unit
