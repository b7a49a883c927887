"""The link-length design study under the servos' limits (extends thesis §3.1.2).

The thesis optimized the link lengths of its 3-link tail for the error area S_sum (eq. 7)
alone and remarked that more links follow the wave better but load the servos more. This
study answers that for N = 2…6 and each species:

1. Wave-following chain (the thesis's method, ``fishdrake.linkopt``): the lengths that
   minimize S_sum for a chain whose joints lie on the wave; its joint motion (the
   discretized wave) is checked against the servos.
2. S_sum optimum under the servos (``MathematicalProgram``, "drivable opt."): lengths L
   and the joints' harmonic amplitudes A_i and phases φ_i of eq. (3),
   θ_i = A_i sin(2π f t + φ_i), at the species' frequency f, minimizing S_sum.
3. The design question where the servos bind: with the frequency free as well, the most
   Lighthill mean thrust (eq. 20, U = 0: the tethered rig) subject to S_sum ≤ ε, for ε
   spread between the S_sum optimum's and the unbounded thrust optimum's S_sum
   (an ε-constraint Pareto front), and the highest eq. (28) steady speed.

Every optimum is subject to

    Σ L_i = L_tail,  L_i ≥ L_min,i,  0 ≤ A_i ≤ joint range,  f in [f_lo, f_hi],
    |γ_i(t_k)| ≤ γ_max (γ_i = θ_1 + … + θ_i, every link heading downstream),
    |τ_i(t_k)|/τ_stall + |θ̇_i(t_k)|/ω_no-load ≤ 0.99 at K samples t_k of a period
    (the XM430's torque–speed line, as its two smooth faces τ/τ_stall ± θ̇/ω₀ ∈ [−0.99, 0.99]),

with τ(t) the joint torques of the pinned tail in water from ``planar_dynamics``: the
closed-form planar inverse dynamics of the tail of ``make_tail_urdf`` (zero joint
damping), each link's and the fin's quadratic drag (eq. 19 on the simulation's panels)
and Lighthill's thrust at the tip (eq. 20, U = 0). ``TailLoads`` computes the same
torques with ``MultibodyPlant.CalcInverseDynamics``; the tests hold the two to 1e-8.
The planar model carries forward-mode derivatives, so SNOPT gets exact Jacobians of the
torques, the thrust and S_sum (``driven_s_sum_gradient``). For each optimum,
``binding_constraints`` lists the constraints within ACTIVE_TOLERANCE of their bound.

Predicted thrust: eq. (20)'s period mean of the tip's lateral velocity squared (U = 0);
net thrust: that minus the panels' mean drag along x (what the tethered load cell reads
over a period); predicted speed: eq. (28)'s steady balance with the net thrust. Since
that speed is monotone in the net thrust, the speed optimum is the net-thrust optimum.
``validate_design`` runs an optimum through ``simulate.run`` and compares.

Choices where the thesis is silent (parameters with defaults):
  * Base: "pinned" (the rig's fixed axis) for every design and S_sum.
  * S_sum of a chain beating at f is measured against the wave at equal phase of the beat
    (the wave run at f: eq. 4–6 depend on t only through 2π f t), so S_sum is a shape
    measure and does not depend on f.
  * Joint torque is the load the servo must deliver at its output: zero joint damping (the
    simulation's damping stands for the motor's own torque–speed slope).
  * Link lengths: every link ≥ the servo's 46.5 mm, and the last ≥ the simulated fin's 50 mm
    chord + 1.5 mm of shell (``lower_link_bounds``).
  * Frequency bounds: DEFAULT_FREQUENCY_FACTORS = 0.5–2 × the species' frequency.
  * Headings: DEFAULT_MAX_HEADING_RAD = 75° (S_sum's x span vanishes at 90°).
  * Amplitudes ≥ MIN_AMPLITUDE_RAD = 1e-6 rad: an idle joint's link lying exactly on a
    straight stretch of the wave would put |h − g| at its kink.
  * Front: DEFAULT_PARETO_FRACTIONS of the S_sum range between the front's ends.
  * Samples: K = ``samples`` per period for the constraints, at 0.99 of the line so a peak
    between samples stays on it; the verdicts use 4 K samples, and where the line is still
    exceeded there the solve is repeated with the sampled bound tightened (LINE_RETRIES).

Solver: SNOPT (``pydrake.solvers.SnoptSolver``) when available, else IPOPT. Any status
other than a solution is kept with its design and printed as a warning by
``fishdrake study links`` and ``format_study``.
"""

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import MultibodyForces
from pydrake.solvers import IpoptSolver, MathematicalProgram, SnoptSolver, SolverOptions

from fishdrake import servo
from fishdrake.hydrodynamics import lighthill_mean_thrust, lighthill_thrust, planar_panel_drag
from fishdrake.kinematics import (discretize, fit_first_harmonic, link_error_area_gradients, period_times,
                                  planar_chain_points)
from fishdrake.linkopt import InfeasibleDesign, optimize_link_lengths
from fishdrake.planar_dynamics import Dual, PlanarTailParams, chain_inverse_dynamics, cumsum, harmonic_motion, mean
from fishdrake.scenario import HydroConfig, Scenario
from fishdrake.species import get_species
from fishdrake.station import drag_panels, virtual_mass_from
from fishdrake.swim_dynamics import SwimParams, steady_speed
from fishdrake.tail_design import MIN_LINK_LENGTH_M
from fishdrake.tail_model import TailDesign, link_name, make_tail_urdf
from fishdrake.waves import HarmonicDrive

STUDY_LINK_COUNTS = (2, 3, 4, 5, 6)
#: The rig's configured joint range (hw/rig.yaml: ±60°); the URDF's ±90° is where links collide.
DEFAULT_JOINT_RANGE_RAD = np.deg2rad(60.0)
CONSTRAINT_TORQUE_FRACTION = 0.99
#: The last link holds the caudal fin (the simulation's 50 mm chord, TailDesign.fin_chord_m)
#: and a shell in front of it: it must be longer than the chord by this much [m].
LAST_LINK_SHELL_M = 0.0015
CHECK_OVERSAMPLING = 4
LENGTH_UNIT_M = 0.1  # decision-variable unit of the link lengths
#: SNOPT's major-iteration limit: with exact cost gradients the solves end in 10–200 iterations.
DEFAULT_MAJOR_ITERATIONS = 300
#: Below this S_sum [m²] (10⁻³ mm²) a chain matches its wave (the boxfish's rigid peduncle).
EXACT_MATCH_S_SUM_M2 = 1e-9
#: The thrust front's ε-constraints: S_sum ≤ S_min + w (S_∞ − S_min) for each fraction w, with
#: S_min the S_sum optimum's and S_∞ that of the thrust optimum without a bound (also on the front).
DEFAULT_PARETO_FRACTIONS = (0.02, 0.05, 0.1, 0.25, 0.5)
#: The drive frequency's range in the thrust and speed problems, × the species' frequency.
DEFAULT_FREQUENCY_FACTORS = (0.5, 2.0)
#: A constraint binds when it is within this fraction of its bound at the solution.
ACTIVE_TOLERANCE = 1e-3
#: The fine check's allowance on the motor line (the solver holds 0.99 of it at K samples).
LINE_TOLERANCE = 1e-6
#: The amplitudes' lower bound [rad]: a joint at exactly 0 leaves a link lying on a straight
#: stretch of the wave (the boxfish's rigid front), where |h − g| ≡ 0 is a kink and SNOPT
#: sees a zero gradient; 1e-6 rad is an idle joint with a one-sided derivative (its link's
#: error area is ~0.01 mm²).
MIN_AMPLITUDE_RAD = 1e-6
#: Below this S_sum [m²] (0.1 mm²) a chain matches its wave but for the idle joints' 1e-6 rad.
MATCH_S_SUM_M2 = 1e-7
#: Re-solves with a tighter sampled line when the fine check finds it exceeded between samples.
LINE_RETRIES = 2
#: Every link's heading γ_i = θ_1 + … + θ_i stays within ±this of the body axis [rad]: the
#: links run downstream (S_sum measures the area over each link's x span, which vanishes
#: and then turns negative as a link turns through 90°); 75° leaves a margin below that.
DEFAULT_MAX_HEADING_RAD = np.deg2rad(75.0)


@dataclass(frozen=True)
class ServoLimits:
    """The XM430-W350-T's limits at 12 V (ROBOTIS e-Manual specifications)."""

    torque_nm: float = servo.STALL_TORQUE_NM  # stall torque [N·m]
    speed_rad_s: float = servo.NO_LOAD_SPEED_RAD_S  # no-load speed [rad/s]

    def __post_init__(self):
        for name in ("torque_nm", "speed_rad_s"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"servo limit {name} = {value!r} must be finite and > 0")


# ----------------------------------------------------------------------------- loads


def _tail_setup(link_lengths_m, hydro, virtual_mass_kg_m, design):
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


class TailLoads:
    """Inverse dynamics of one tail design in water: the joint torques [N·m] that make the
    welded tail follow (q, v, v̇) while the drag panels and the tip's Lighthill thrust act
    on it (see the module docstring)."""

    def __init__(self, link_lengths_m, hydro=None, virtual_mass_kg_m=None, design=None):
        self.hydro, self.design, self.virtual_mass_kg_m = _tail_setup(link_lengths_m, hydro, virtual_mass_kg_m, design)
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
                # (−T, 0) at the tip T along −x_W. AddInForce takes the point as p_BoT_E, expressed
                # in the force's frame E (here W), not in B.
                self._tip_body.AddInForce(context, np.array([rx, ry, 0.0]),
                                          SpatialForce(zero, [-thrust[k], 0.0, 0.0]), world, forces)
            tau[k] = plant.CalcInverseDynamics(context, vdot[k], forces)
        return tau, tip_v, thrust


class PlanarTail:
    """TailLoads' interface on the closed-form planar model (``fishdrake.planar_dynamics``):
    the study's torque model, checked against TailLoads' plant in the tests."""

    def __init__(self, link_lengths_m, hydro=None, virtual_mass_kg_m=None, design=None):
        self.hydro, self.design, self.virtual_mass_kg_m = _tail_setup(link_lengths_m, hydro, virtual_mass_kg_m, design)
        self.params = PlanarTailParams.from_design(self.design, self.hydro, self.virtual_mass_kg_m)
        self.lengths = np.asarray(self.design.link_lengths_m, dtype=float)
        self.num_links = self.lengths.size

    def chain_loads(self, q, v, vdot):
        q, v, vdot = (np.atleast_2d(np.asarray(a, dtype=float)) for a in (q, v, vdot))
        if not (q.shape == v.shape == vdot.shape) or q.shape[1] != self.num_links:
            raise ValueError(f"q, v, v̇ must each be (samples, {self.num_links}); got {q.shape}, {v.shape}, "
                             f"{vdot.shape}")
        return chain_inverse_dynamics(self.lengths, q, v, vdot, self.params)

    def joint_torques(self, q, v, vdot):
        """(τ (K, N) [N·m], tip lateral velocity (K,) [m/s], thrust (K,) [N]), as TailLoads."""
        loads = self.chain_loads(q, v, vdot)
        return loads.tau, loads.tip_lateral_velocity, loads.thrust


class _LoadsCache:
    """PlanarTail per link-length vector."""

    def __init__(self, hydro, virtual_mass_kg_m, size=64):
        self.hydro, self.virtual_mass_kg_m, self.size = hydro, virtual_mass_kg_m, size
        self._items = {}

    def __call__(self, lengths):
        key = np.asarray(lengths, dtype=float).tobytes()
        loads = self._items.get(key)
        if loads is None:
            if len(self._items) >= self.size:
                self._items.pop(next(iter(self._items)))
            loads = self._items[key] = PlanarTail(lengths, self.hydro, self.virtual_mass_kg_m)
        return loads


# ----------------------------------------------------------------------------- trajectories


@dataclass
class JointTrajectory:
    """Joint motion over one period at uniform samples: (K,) times and (K, N) θ, θ̇, θ̈."""

    times: np.ndarray
    q: np.ndarray
    v: np.ndarray
    vdot: np.ndarray
    period_s: float


def harmonic_trajectory(drive, samples):
    times = np.arange(samples) * drive.period_s / samples
    return JointTrajectory(times, drive.positions(times), drive.velocities(times), drive.accelerations(times),
                           drive.period_s)


def _spectral_derivative(values, period_s):
    """d/dt of periodic samples (K, N) over one period, by FFT."""
    k = values.shape[0]
    freqs = np.fft.fftfreq(k, d=period_s / k)
    spectrum = np.fft.fft(values, axis=0) * (2j * np.pi * freqs)[:, None]
    if k % 2 == 0:
        spectrum[k // 2] = 0.0  # the Nyquist term has no well-defined derivative
    return np.real(np.fft.ifft(spectrum, axis=0))


def wave_trajectory(wave, lengths, samples, base="pinned"):
    """The discretized wave's joint motion (eq. 8–13): θ and the analytic θ̇ of
    ``kinematics.discretize``; θ̈ by spectral differentiation of θ̇ over the period."""
    times = period_times(wave, samples)
    chain = discretize(wave, lengths, times, base=base)
    return JointTrajectory(times, chain.theta, chain.theta_dot, _spectral_derivative(chain.theta_dot, wave.period_s),
                           wave.period_s), chain


def chain_s_sum(wave, points, times, area_points=33, quadrature="linear"):
    """Period-mean S_sum [m²] (eq. 7) of a chain at ``points`` (K, N+1, 2): the study's one
    measure for every design it compares (see ``kinematics.link_error_area_gradients``)."""
    points = np.asarray(points, dtype=float)
    areas, _ = link_error_area_gradients(wave, points, np.zeros(points.shape + (0,)), times, area_points,
                                         quadrature)
    return float(areas.sum(axis=1).mean())


def driven_s_sum(wave, lengths, theta, times, base="pinned", area_points=33, quadrature="linear"):
    """Period-mean S_sum [m²] (eq. 7) of the chain driven at joint angles ``theta`` (K, N):
    the area between each straight link and the wave over the link's x span."""
    x0 = wave.tail_start_m
    points = planar_chain_points(theta, lengths, (x0, 0.0))
    if base == "follow":
        points = points + np.stack([np.zeros_like(times), wave.h(x0, times)], axis=-1)[:, None, :]
    return chain_s_sum(wave, points, times, area_points, quadrature)



def driven_s_sum_gradient(wave, lengths, drive, times, base="pinned", area_points=33, quadrature="linear"):
    """``driven_s_sum`` of the chain driven by the harmonic ``drive`` (θ_i = A_i sin(2π f t + φ_i)),
    and its exact gradient with respect to (L (N,) [m], A (N,) [rad], φ (N,) [rad]): (3N,).

    The chain's points are p_k = p_0 + Σ_{m<k} L_m (cos γ_m, sin γ_m), γ_m = Σ_{j≤m} θ_j, so
    ∂p_k/∂L_m = (cos γ_m, sin γ_m) for m < k and ∂p_k/∂θ_j = (−(y_k − y_j), x_k − x_j) for j < k
    (a turn about joint j); θ's derivatives are sin(·) for A and A cos(·) for φ. These go
    through ``kinematics.link_error_area_gradients``; the base p_0 does not depend on z."""
    lengths = np.asarray(lengths, dtype=float)
    n, times = lengths.size, np.asarray(times, dtype=float)
    arg = 2 * np.pi * drive.frequency_hz * times[:, None] + drive.phases_rad  # (T, N)
    theta = drive.offsets_rad + drive.amplitudes_rad * np.sin(arg)
    x0 = wave.tail_start_m
    points = planar_chain_points(theta, lengths, (x0, 0.0))
    if base == "follow":
        points = points + np.stack([np.zeros_like(times), wave.h(x0, times)], axis=-1)[:, None, :]
    gamma = np.cumsum(theta, axis=-1)
    T = times.size
    later = (np.arange(n + 1)[:, None] > np.arange(n)[None, :]).astype(float)  # (N+1, N): point k after link/joint m
    d_length = np.zeros((T, n + 1, 2, n))
    d_length[:, :, 0, :] = later * np.cos(gamma)[:, None, :]
    d_length[:, :, 1, :] = later * np.sin(gamma)[:, None, :]
    d_theta = np.zeros((T, n + 1, 2, n))
    d_theta[:, :, 0, :] = -later * (points[:, :, None, 1] - points[:, None, :n, 1])
    d_theta[:, :, 1, :] = later * (points[:, :, None, 0] - points[:, None, :n, 0])
    d_points = np.concatenate([d_length, d_theta * np.sin(arg)[:, None, None, :],
                               d_theta * (drive.amplitudes_rad * np.cos(arg))[:, None, None, :]], axis=-1)
    areas, gradients = link_error_area_gradients(wave, points, d_points, times, area_points, quadrature)
    return float(areas.sum(axis=1).mean()), gradients.sum(axis=1).mean(axis=0)


# ----------------------------------------------------------------------------- checks


@dataclass
class DesignCheck:
    lengths_m: np.ndarray
    s_sum_m2: float
    peak_torque_nm: np.ndarray  # per joint
    peak_speed_rad_s: np.ndarray  # per joint
    peak_motor_duty: np.ndarray  # per joint: max (|τ| + τ_stall |ω|/ω_no-load)/τ_stall (> 1: off the line)
    mean_thrust_n: float  # eq. (20), U = 0: Lighthill's mean thrust
    speed_m_s: float  # eq. (28) steady speed with the net thrust
    feasible: bool
    reason: str = ""  # why the servos cannot drive it ("" when feasible)
    net_thrust_n: float = math.nan  # Lighthill's mean minus the panels' mean drag along x (the load cell's mean)


def check_trajectory(loads, trajectory, limits=ServoLimits(), s_sum_m2=math.nan, swim=None):
    """Peak joint torque and speed of ``trajectory`` on the design of ``loads`` (a
    PlanarTail), against ``limits`` and the motor's torque–speed line; predicted thrust
    and speed. The verdict names every limit exceeded."""
    chain = loads.chain_loads(trajectory.q, trajectory.v, trajectory.vdot)
    tau = chain.tau
    peak_tau = np.max(np.abs(tau), axis=0)
    peak_speed = np.max(np.abs(trajectory.v), axis=0)
    duty = np.max((np.abs(tau) + limits.torque_nm * np.abs(trajectory.v) / limits.speed_rad_s)
                  / limits.torque_nm, axis=0)
    thrust = lighthill_mean_thrust(chain.tip_lateral_velocity, loads.virtual_mass_kg_m)
    net = float(thrust - np.mean(chain.drag_x))
    speed = float(steady_speed(net, SwimParams() if swim is None else swim))
    reasons = []
    for i in range(loads.num_links):
        if peak_tau[i] > limits.torque_nm:
            reasons.append(f"joint {i + 1} torque {peak_tau[i]:.2f} N·m > {limits.torque_nm:.2f} N·m stall")
        if peak_speed[i] > limits.speed_rad_s:
            reasons.append(f"joint {i + 1} speed {peak_speed[i]:.2f} rad/s > {limits.speed_rad_s:.2f} rad/s no-load")
        if peak_tau[i] <= limits.torque_nm and peak_speed[i] <= limits.speed_rad_s and duty[i] > 1 + LINE_TOLERANCE:
            reasons.append(f"joint {i + 1} beyond the motor line: |τ|/τ_stall + |ω|/ω₀ = {duty[i]:.3f} > 1")
    return DesignCheck(np.asarray(loads.design.link_lengths_m), s_sum_m2, peak_tau, peak_speed, duty, thrust, speed,
                       not reasons, "; ".join(reasons), net)


def _shape_drive(drive, wave):
    """The drive at the wave's frequency: S_sum compares shapes at equal phase of the
    beat, so a chain beating at f is scored against the wave run at f (eq. 4–6 depend on
    t only through 2π f t)."""
    return HarmonicDrive(drive.amplitudes_rad, drive.phases_rad, wave.frequency_hz, drive.offsets_rad)


def check_drive(link_lengths_m, drive, limits=ServoLimits(), wave=None, samples=128, hydro=None,
                virtual_mass_kg_m=None, base="pinned"):
    """``check_trajectory`` for a harmonic drive on a tail with these link lengths (S_sum
    against ``wave`` when given, at equal phase of the beat)."""
    trajectory = harmonic_trajectory(drive, samples)
    loads = PlanarTail(link_lengths_m, hydro, virtual_mass_kg_m)
    s = math.nan
    if wave is not None:
        times = period_times(wave, samples)
        s = driven_s_sum(wave, link_lengths_m, _shape_drive(drive, wave).positions(times), times, base)
    return check_trajectory(loads, trajectory, limits, s)


# ----------------------------------------------------------------------------- optimization


def lower_link_bounds(num_links, min_link_length_m=MIN_LINK_LENGTH_M):
    """Per-link lower bounds [m]: the servo's length, and for the last link the fin's chord
    plus a shell (see the module docstring)."""
    lower = np.full(int(num_links), float(min_link_length_m))
    lower[-1] = max(lower[-1], TailDesign().fin_chord_m + LAST_LINK_SHELL_M)
    return lower


def _project(lengths, lower, total):
    """Onto Σ L = total, L ≥ lower (shares the spare length in proportion to the slack)."""
    slack = np.maximum(np.asarray(lengths, dtype=float) - lower, 0.0)
    spare = total - lower.sum()
    return lower + (slack * spare / slack.sum() if slack.sum() > 0 else spare / lower.size)


def kinematic_optimum(wave, lower, samples=32, base="pinned", species_name=""):
    """The S_sum-optimal lengths of a wave-following chain with per-link lower bounds:
    ``linkopt.optimize_link_lengths`` with the smallest bound for all links, then SLSQP
    from its (projected) result with the per-link bounds. Returns (lengths, mean S_sum)."""
    from scipy.optimize import minimize

    from fishdrake.linkopt import mean_s_sum

    total = wave.tail_length_m
    n = lower.size
    if lower.sum() > total * (1 + 1e-12):
        raise InfeasibleDesign(
            f"{n} links need at least {lower.sum() * 1e3:.1f} mm ({n - 1} × {lower[0] * 1e3:.1f} mm servos and a "
            f"{lower[-1] * 1e3:.1f} mm fin link) but the tail is {total * 1e3:.1f} mm long")
    first = optimize_link_lengths(wave, n, None, float(lower.min()), samples, base, species_name)
    start = _project(first.lengths_m, lower, total)
    best = (mean_s_sum(wave, start, samples, base), start)
    if np.any(first.lengths_m < lower - 1e-12):
        def cost(lengths):
            return mean_s_sum(wave, _project(lengths, lower, total), samples, base) * 1e6

        solution = minimize(cost, start, method="SLSQP", bounds=[(lo, total) for lo in lower],
                            constraints=[{"type": "eq", "fun": lambda L: (L.sum() - total) * 1e3}],
                            options={"ftol": 1e-10, "maxiter": 200})
        polished = _project(solution.x, lower, total)
        s = mean_s_sum(wave, polished, samples, base)
        if s < best[0]:
            best = (s, polished)
    return best[1], best[0]


class DesignProblem:
    """The study's functions of the decision vector z = (L / 0.1 m (N), A [rad] (N),
    φ [rad] (N), f / f_ref (1)), each with its exact Jacobian dz: S_sum (eq. 7) against
    the wave at equal phase of the beat (``driven_s_sum_gradient``; independent of f),
    Lighthill's mean thrust and the net mean thrust (``planar_dynamics``), and the motor
    line's two faces τ/τ_stall ± ω/ω₀ at K samples of one period (in [−1, 1] on the line
    |τ|/τ_stall + |ω|/ω₀ ≤ 1). Evaluations are cached by z: the cost and the constraints
    of one SNOPT iterate share one."""

    def __init__(self, wave, num_links, params, limits, samples, reference_frequency_hz, base="pinned",
                 max_heading_rad=DEFAULT_MAX_HEADING_RAD):
        self.wave, self.n, self.params, self.limits = wave, int(num_links), params, limits
        self.max_heading_rad = float(max_heading_rad)
        self.samples, self.f_ref, self.base = int(samples), float(reference_frequency_hz), base
        self.size = 3 * self.n + 1
        self.psi = 2 * np.pi * np.arange(self.samples) / self.samples
        self.times = self.psi / (2 * np.pi * wave.frequency_hz)  # the wave's instants at these phases
        scale = np.concatenate([np.full(self.n, LENGTH_UNIT_M), np.ones(2 * self.n)])
        self._s_sum_scale = scale  # ∂(L, A, φ)/∂z
        self._key, self._value = None, None

    def unpack(self, z):
        """(L [m], A [rad], φ [rad], f [Hz]) of z (floats)."""
        z = np.asarray(z, dtype=float)
        n = self.n
        return z[:n] * LENGTH_UNIT_M, z[n:2 * n], z[2 * n:3 * n], float(z[3 * n]) * self.f_ref

    def pack(self, lengths, amplitudes, phases, frequency_hz):
        return np.concatenate([np.asarray(lengths) / LENGTH_UNIT_M, amplitudes, phases,
                               [frequency_hz / self.f_ref]])

    def evaluate(self, z):
        z = np.asarray(z, dtype=float)
        key = z.tobytes()
        if key == self._key:
            return self._value
        n, m = self.n, self.size
        zd = Dual.seed(z, 0, m)
        lengths, amps, phases = zd[:n] * LENGTH_UNIT_M, zd[n:2 * n], zd[2 * n:3 * n]
        frequency = zd[3 * n] * self.f_ref
        q, v, vdot = harmonic_motion(amps, phases, frequency, self.psi)
        chain = chain_inverse_dynamics(lengths, q, v, vdot, self.params)
        torque = chain.tau * (1.0 / self.limits.torque_nm)
        speed = v * (1.0 / self.limits.speed_rad_s)
        line = [torque + speed, torque - speed]  # (K, N) each
        heading = cumsum(q, 1) * (1.0 / self.max_heading_rad)  # γ_i / γ_max, (K, N)
        thrust = mean(chain.thrust, 0)
        net = mean(chain.thrust - chain.drag_x, 0)
        L, A, phi, _ = self.unpack(z)
        s_sum, s_grad = driven_s_sum_gradient(self.wave, np.maximum(L, 1e-4), HarmonicDrive(
            np.maximum(A, 0.0), phi, self.wave.frequency_hz), self.times, self.base)
        value = dict(
            line=np.concatenate([f.value.ravel() for f in line]),
            line_jacobian=np.concatenate([f.deriv.reshape(-1, m) for f in line]),
            thrust=(float(thrust.value), thrust.deriv.ravel()),
            net_thrust=(float(net.value), net.deriv.ravel()),
            s_sum=(s_sum, np.append(s_grad * self._s_sum_scale, 0.0)),
            duty=np.maximum(np.abs(line[0].value), np.abs(line[1].value)),  # (K, N): |τ|/τs + |ω|/ω₀
            heading=heading.value.ravel(), heading_jacobian=heading.deriv.reshape(-1, m),
        )
        self._key, self._value = key, value
        return value


def _autodiff(fun):
    """``fun(z floats) → (values (m,), Jacobian (m, M))`` as a MathematicalProgram function:
    floats in, values out; AutoDiffXd in, AutoDiffXd with the Jacobian chained through z's."""

    def wrapped(z):
        z = np.asarray(z)
        if z.dtype != object:
            return fun(z)[0]
        values, jacobian = fun(ExtractValue(z).ravel())
        return InitializeAutoDiff(np.asarray(values, dtype=float).reshape(-1, 1),
                                  np.asarray(jacobian).reshape(-1, z.size) @ ExtractGradient(z)).ravel()

    return wrapped


def _scalar_autodiff(fun):
    wrapped = _autodiff(fun)

    def scalar(z):
        out = wrapped(z)
        return out[0] if np.ndim(out) else out

    return scalar


@dataclass
class OptimalDesign:
    """One optimum of the design question: its objective, bound and the constraints that bind."""

    objective: str  # "S_sum" (min), "thrust" (max Lighthill mean), "speed" (max eq. 28 speed)
    s_sum_bound_m2: float  # ε of the ε-constraint S_sum ≤ ε (inf: none)
    drive: HarmonicDrive
    check: DesignCheck  # the fine check (CHECK_OVERSAMPLING × samples)
    binding: tuple  # the active constraints at the solution (see ``binding_constraints``)
    solver_status: str = ""
    solver_success: bool = True
    validation: object = None  # a Validation once run in the swim diagram
    links_on_wave: tuple = ()  # links whose period-mean error area is ≈ 0 (1-based)
    line_bound: float = CONSTRAINT_TORQUE_FRACTION  # the sampled motor line's bound in the last solve

    @property
    def lengths_m(self):
        return self.check.lengths_m

    @property
    def frequency_hz(self):
        return float(self.drive.frequency_hz[0])

    @property
    def label(self):
        if self.objective == "S_sum":
            return "min S_sum"
        if self.objective == "speed":
            return "max speed"
        return "max thrust" + ("" if not np.isfinite(self.s_sum_bound_m2) else
                               f", S_sum ≤ {self.s_sum_bound_m2 * 1e6:.0f} mm²")


def binding_constraints(problem, z, lower, upper, s_sum_bound=math.inf, tolerance=None, fixed=(),
                        line_bound=CONSTRAINT_TORQUE_FRACTION):
    """Names of the constraints active at z: within ``tolerance`` (relative to each bound;
    default ACTIVE_TOLERANCE) of the motor line (per joint, at the constraint's
    ``line_bound``, CONSTRAINT_TORQUE_FRACTION unless a re-solve tightened it), the joint range, an idle joint (A = 0), the frequency
    bounds, a link's minimum length and the S_sum bound. ``fixed``: indices of z held fixed
    by equal bounds (not reported)."""
    tol = ACTIVE_TOLERANCE if tolerance is None else tolerance
    value = problem.evaluate(z)
    n = problem.n
    names = []
    duty = value["duty"].max(axis=0)
    for j in range(n):
        if duty[j] >= line_bound * (1 - tol):
            names.append(f"motor line, joint {j + 1}")
    headings = np.abs(value["heading"].reshape(problem.samples, n)).max(axis=0)
    for j in range(n):
        if headings[j] >= 1 - tol:
            names.append(f"heading, link {j + 1}")
    for j in range(n):
        a = n + j
        if a in fixed:
            continue
        if z[a] >= upper[a] * (1 - tol):
            names.append(f"joint range, joint {j + 1}")
        elif z[a] <= tol * upper[a]:
            names.append(f"joint {j + 1} idle (A = 0)")
    f = 3 * n
    if f not in fixed:
        if z[f] >= upper[f] * (1 - tol):
            names.append("frequency max")
        elif z[f] <= lower[f] * (1 + tol):
            names.append("frequency min")
    for j in range(n):
        if z[j] <= lower[j] * (1 + tol):
            names.append(f"link {j + 1} minimum")
    if np.isfinite(s_sum_bound) and value["s_sum"][0] >= s_sum_bound * (1 - tol):
        names.append("S_sum bound")
    return tuple(names)


@dataclass
class DesignResult:
    species: str
    num_links: int
    frequency_hz: float
    kinematic: DesignCheck = None  # the thesis's wave-following optimum
    drivable: DesignCheck = None  # the S_sum optimum at the species' frequency under the servos
    drive: HarmonicDrive = None  # its joint drive
    solver: str = ""
    solver_status: str = ""
    wall_time_s: float = 0.0
    infeasible_reason: str = ""  # N links do not fit in the tail
    base: str = "pinned"  # the one base convention both designs are scored with
    lower_bounds_m: np.ndarray = None  # per-link minimum lengths [m]
    solver_success: bool = True  # False: the solver ended without a solution status
    s_sum_design: OptimalDesign = None  # the drivable optimum with its binding constraints
    front: list = dataclasses.field(default_factory=list)  # max thrust for S_sum ≤ ε, ε ascending
    speed_design: OptimalDesign = None  # max eq. (28) speed
    frequency_bounds_hz: tuple = ()
    virtual_mass_kg_m: float = math.nan  # the Lighthill m the thrust and torques used
    virtual_mass_source: str = ""  # study_virtual_mass: given, the species' fitted value, or eq. (21)

    @property
    def fits(self):
        return not self.infeasible_reason

    @property
    def designs(self):
        """Every optimum of this row: the S_sum optimum, the thrust front, the speed optimum."""
        return [d for d in [self.s_sum_design, *self.front, self.speed_design] if d is not None]

    @property
    def warning(self):
        """One line naming every solve that ended without a solution status, else ""."""
        parts = []
        if not self.solver_success:
            why = ""
            if self.drivable is not None and self.drivable.s_sum_m2 < MATCH_S_SUM_M2:
                why = (" (the chain matches the wave, S_sum ≈ 0: |h − g| has a kink there, not a stationary point "
                       "SNOPT can certify)")
            parts.append(f"the S_sum optimum ended with {self.solver_status}, not a solution{why}; the drivable "
                         f"design is the best of its last iterate and its start")
        for d in [*self.front, self.speed_design]:
            if d is not None and not d.solver_success:
                why = ""
                if d.links_on_wave:
                    why = (f" (link {', '.join(map(str, d.links_on_wave))} lies on the wave, |h − g| ≈ 0: "
                           f"a kink SNOPT cannot certify)")
                parts.append(f"'{d.label}' ended with {d.solver_status}, not a solution{why}; its last iterate is "
                             f"shown")
        if not parts:
            return ""
        return f"{self.species}, N = {self.num_links}: {self.solver}: " + "; ".join(parts)


def _solver():
    snopt = SnoptSolver()
    if snopt.available() and snopt.enabled():
        return snopt, "SNOPT"
    ipopt = IpoptSolver()
    if ipopt.available():
        return ipopt, "IPOPT"
    raise RuntimeError("neither SNOPT nor IPOPT is available in this pydrake build")


def _solve(problem, objective, z0, lower, upper, total, s_sum_bound=math.inf, s_ref=1.0, thrust_ref=1.0,
           max_iterations=DEFAULT_MAJOR_ITERATIONS, line_bound=CONSTRAINT_TORQUE_FRACTION):
    """One SNOPT (or IPOPT) solve of ``problem``: minimize S_sum / s_ref ("S_sum"), or
    maximize the mean thrust ("thrust": Lighthill's; "speed": the net thrust, whose eq. (28)
    speed is monotone in it) over z in [lower, upper] with Σ L = total, the motor line at
    ``line_bound`` at every sample and S_sum ≤ ``s_sum_bound``. Returns
    (z, status, success, solver name)."""
    n, m = problem.n, problem.size
    prog = MathematicalProgram()
    z = prog.NewContinuousVariables(m, "z")
    prog.AddBoundingBoxConstraint(lower, upper, z)
    prog.AddLinearEqualityConstraint(np.concatenate([np.ones(n), np.zeros(m - n)])[None, :],
                                     [total / LENGTH_UNIT_M], z)
    if objective == "S_sum":
        def cost(values):
            s, g = problem.evaluate(values)["s_sum"]
            return np.array([s / s_ref]), g[None, :] / s_ref
    else:
        key = "thrust" if objective == "thrust" else "net_thrust"

        def cost(values):
            t, g = problem.evaluate(values)[key]
            return np.array([-t / thrust_ref]), -g[None, :] / thrust_ref
    prog.AddCost(_scalar_autodiff(cost), vars=z)

    def line(values):
        out = problem.evaluate(values)
        return out["line"], out["line_jacobian"]

    bound = line_bound
    prog.AddConstraint(_autodiff(line), np.full(2 * n * problem.samples, -bound),
                       np.full(2 * n * problem.samples, bound), z)
    def heading(values):
        out = problem.evaluate(values)
        return out["heading"], out["heading_jacobian"]

    prog.AddConstraint(_autodiff(heading), np.full(n * problem.samples, -1.0), np.full(n * problem.samples, 1.0), z)
    if np.isfinite(s_sum_bound):
        def s_sum(values):
            s, g = problem.evaluate(values)["s_sum"]
            return np.array([s / s_ref]), g[None, :] / s_ref
        prog.AddConstraint(_autodiff(s_sum), [-np.inf], [s_sum_bound / s_ref], z)
    solver, name = _solver()
    options = SolverOptions()
    if name == "SNOPT":
        options.SetOption(solver.solver_id(), "Major iterations limit", int(max_iterations))
        options.SetOption(solver.solver_id(), "Major optimality tolerance", 1e-4)
        options.SetOption(solver.solver_id(), "Major feasibility tolerance", 1e-6)
    else:
        options.SetOption(solver.solver_id(), "max_iter", int(max_iterations))
    solution = solver.Solve(prog, np.clip(z0, lower, upper), options)
    status = str(solution.get_solution_result()).split(".")[-1]
    if name == "SNOPT" and not solution.is_success():
        status += f" (SNOPT info {solution.get_solver_details().info})"
    return np.asarray(solution.GetSolution(z)), status, bool(solution.is_success()), name


def _time_shifted(problem, z, phase_1):
    """z with every phase shifted so that φ₁ = ``phase_1`` (the same motion, later or earlier)."""
    z = np.array(z, dtype=float)
    n = problem.n
    z[2 * n:3 * n] += phase_1 - z[2 * n]
    return z


def _within(design, s_sum_bound):
    """Whether a design meets its S_sum bound and the motor line on the fine check."""
    return bool(design.check.feasible and design.check.s_sum_m2 <= s_sum_bound * (1 + 1e-6))


def _better(a, b, objective):
    """Whether design a beats b: feasible first, then the higher thrust (net for "speed")."""
    key = (lambda d: d.check.net_thrust_n) if objective == "speed" else (lambda d: d.check.mean_thrust_n)
    return (a.check.feasible, key(a)) > (b.check.feasible, key(b))


def _validate_options(num_links, samples, joint_range_rad, frequency_factors, pareto_fractions, max_heading_rad):
    if int(num_links) != num_links or num_links < 1:
        raise ValueError(f"num_links = {num_links!r} must be an integer ≥ 1")
    if int(samples) != samples or samples < 8:
        raise ValueError(f"samples = {samples!r} must be an integer ≥ 8 per period")
    if not np.isfinite(joint_range_rad) or not 0 < joint_range_rad <= np.pi / 2:
        raise ValueError(f"joint_range_rad = {joint_range_rad!r} must be in (0, π/2]")
    if not np.isfinite(max_heading_rad) or not 0 < max_heading_rad < np.pi / 2:
        raise ValueError(f"max_heading_rad = {max_heading_rad!r} must be in (0, π/2)")
    low, high = frequency_factors
    if not (np.isfinite(low) and np.isfinite(high) and 0 < low <= 1 <= high):
        raise ValueError(f"frequency_factors = {frequency_factors!r}: need 0 < low ≤ 1 ≤ high (multiples of the "
                         f"species' frequency)")
    for fraction in pareto_fractions:
        if not 0 < fraction < 1:
            raise ValueError(f"pareto_fractions = {tuple(pareto_fractions)!r}: each must be in (0, 1), the share of "
                             f"the S_sum range between the front's ends")


def study_virtual_mass(species_name, virtual_mass_kg_m=None, hydro=None):
    """(m [kg/m], where it came from) for the study's Lighthill thrust
    (``scenarios.lighthill_virtual_mass`` on the built tail's fin and ``hydro``'s water):
    by default the species' fitted value, the m ``fishdrake simulate`` uses, so the study's
    thrusts and speeds are on the rig's scale."""
    from fishdrake.scenarios import lighthill_virtual_mass

    hydro = HydroConfig() if hydro is None else hydro
    return lighthill_virtual_mass(species_name, TailDesign().fin_width_m, virtual_mass_kg_m,
                                  hydro.water_density_kg_m3, hydro.beta)


def optimize_design(species, num_links, limits=ServoLimits(), frequency_hz=None, samples=32, base="pinned",
                    hydro=None, virtual_mass_kg_m=None, min_link_length_m=MIN_LINK_LENGTH_M,
                    joint_range_rad=DEFAULT_JOINT_RANGE_RAD, optimize_drive=True,
                    max_iterations=DEFAULT_MAJOR_ITERATIONS, pareto_fractions=DEFAULT_PARETO_FRACTIONS,
                    frequency_factors=DEFAULT_FREQUENCY_FACTORS, speed_design=True,
                    max_heading_rad=DEFAULT_MAX_HEADING_RAD):
    """The study's optima for one species and N (see the module docstring): the
    wave-following chain, the S_sum optimum under the servos at the species' frequency,
    the thrust front (max thrust with S_sum ≤ ε, ε spread by ``pareto_fractions`` between
    that optimum's S_sum and the unbounded thrust optimum's) and the speed optimum, these
    with the frequency free in ``frequency_factors`` × the species' frequency; every link
    within ±``max_heading_rad`` of the body axis. ``pareto_fractions=()`` and
    ``speed_design=False`` leave out the drive-and-thrust half."""
    species = get_species(species) if isinstance(species, str) else species
    _validate_options(num_links, samples, joint_range_rad, frequency_factors, pareto_fractions, max_heading_rad)
    n, samples = int(num_links), int(samples)
    wave = species.wave
    if frequency_hz is not None:
        if not np.isfinite(frequency_hz) or frequency_hz <= 0:
            raise ValueError(f"frequency_hz = {frequency_hz!r} must be a finite number > 0 Hz")
        wave = dataclasses.replace(wave, frequency_hz=float(frequency_hz))
    f = wave.frequency_hz
    result = DesignResult(species.name, n, f, base=base)
    virtual_mass_kg_m, result.virtual_mass_source = study_virtual_mass(species.name, virtual_mass_kg_m, hydro)
    result.virtual_mass_kg_m = virtual_mass_kg_m
    start = time.perf_counter()
    try:
        lower = result.lower_bounds_m = lower_link_bounds(n, min_link_length_m)
        kinematic_lengths, _ = kinematic_optimum(wave, lower, samples, base, species.name)
    except InfeasibleDesign as error:
        result.infeasible_reason = str(error)
        return result
    total = wave.tail_length_m
    cache = _LoadsCache(hydro, virtual_mass_kg_m)
    fine = samples * CHECK_OVERSAMPLING
    wave_traj, chain = wave_trajectory(wave, kinematic_lengths, fine, base)
    # Both designs are scored with one measure: chain_s_sum at the same K samples and base.
    kinematic_chain = discretize(wave, kinematic_lengths, period_times(wave, samples), base=base)
    kinematic_s_sum = chain_s_sum(wave, kinematic_chain.points, kinematic_chain.times)
    result.kinematic = check_trajectory(cache(kinematic_lengths), wave_traj, limits, kinematic_s_sum)
    _, amp0, phase0 = fit_first_harmonic(chain.times, chain.theta, f)
    amp_max = joint_range_rad
    # The start: the wave's first harmonics, slowed onto the motor line if they are off it.
    speed_share = np.max(amp0) * 2 * np.pi * f / limits.speed_rad_s
    amp0 = np.clip(amp0 * (min(1.0, 0.8 / speed_share) if speed_share > 0 else 1.0), MIN_AMPLITUDE_RAD, amp_max)

    params = cache(kinematic_lengths).params
    problem = DesignProblem(wave, n, params, limits, samples, f, base, max_heading_rad)
    f_low, f_high = frequency_factors
    result.frequency_bounds_hz = (f_low * f, f_high * f)
    length_low, length_high = lower / LENGTH_UNIT_M, np.full(n, total / LENGTH_UNIT_M)
    lower_z = np.concatenate([length_low, np.full(n, MIN_AMPLITUDE_RAD), phase0 - np.pi, [1.0]])
    upper_z = np.concatenate([length_high, np.full(n, amp_max), phase0 + np.pi, [1.0]])
    s_ref = max(kinematic_s_sum, 1e-6)  # 1 mm² floor: the boxfish's chain can match its wave exactly
    z0 = problem.pack(kinematic_lengths, amp0, phase0, f)

    def finish(z, objective, bound, status, success, fixed, line_bound=CONSTRAINT_TORQUE_FRACTION):
        lengths, amps, phases, frequency = problem.unpack(z)
        lengths = _project(lengths, lower, total)
        drive = HarmonicDrive(np.clip(amps, 0.0, amp_max), phases, frequency)
        z = problem.pack(lengths, drive.amplitudes_rad, phases, frequency)
        times = problem.times
        s = driven_s_sum(wave, lengths, _shape_drive(drive, wave).positions(times), times, base)
        check = check_trajectory(cache(lengths), harmonic_trajectory(drive, fine), limits, s)
        points = planar_chain_points(_shape_drive(drive, wave).positions(times), lengths, (wave.tail_start_m, 0.0))
        areas, _ = link_error_area_gradients(wave, points, np.zeros(points.shape + (0,)), times, 33, "linear")
        on_wave = tuple(int(i) + 1 for i in np.flatnonzero(areas.mean(axis=0) < MATCH_S_SUM_M2))
        return OptimalDesign(objective, bound, drive, check,
                             binding_constraints(problem, z, lower_z_of(objective), upper_z_of(objective), bound,
                                                 fixed=fixed, line_bound=line_bound), status, success,
                             links_on_wave=on_wave, line_bound=line_bound)

    def lower_z_of(objective):
        return lower_z if objective == "S_sum" else free_lower

    def upper_z_of(objective):
        return upper_z if objective == "S_sum" else free_upper

    def solve(objective, z_start, lo, hi, bound, fixed):
        """_solve, then the fine check; while the line is exceeded between the K samples,
        tighten the sampled line by the excess and solve again from there (at most
        LINE_RETRIES times)."""
        line_bound = CONSTRAINT_TORQUE_FRACTION
        z_start = np.array(z_start, dtype=float)
        free = slice(2 * n, 3 * n)
        wrapped = lo[free] + np.mod(z_start[free] - lo[free], 2 * np.pi)  # same motion, inside [lo, lo + 2π)
        z_start[free] = np.where(hi[free] > lo[free], wrapped, z_start[free])
        for attempt in range(LINE_RETRIES + 1):
            z, status, success, name = _solve(problem, objective, z_start, lo, hi, total, bound, s_ref, thrust_ref,
                                              max_iterations, line_bound)
            design = finish(z, objective, bound, status, success, fixed, line_bound)
            peak = float(design.check.peak_motor_duty.max())
            if peak <= 1 + LINE_TOLERANCE or attempt == LINE_RETRIES:
                return design, z, name
            line_bound *= (1 - 2e-3) / peak
            z_start = z

    thrust_ref = 1.0
    free_lower, free_upper = lower_z.copy(), upper_z.copy()
    free_lower[3 * n], free_upper[3 * n] = f_low, f_high
    frequency_index = 3 * n

    if not optimize_drive:
        result.solver, result.solver_status = "none (harmonic fit only)", ""
        result.s_sum_design = finish(z0, "S_sum", math.inf, "", True, (frequency_index,))
    else:
        solved, _, name = solve("S_sum", z0, lower_z, upper_z, math.inf, (frequency_index,))
        status, success = solved.solver_status, solved.solver_success
        result.solver, result.solver_status, result.solver_success = name, status, success
        # Keep the better of the solution and the start, both judged on the fine check, so a
        # stalled solve never reports worse (the start is drivable when it is on the line).
        candidates = [solved, finish(z0, "S_sum", math.inf, status, success, (frequency_index,))]
        result.s_sum_design = min(candidates, key=lambda d: (not d.check.feasible, d.check.s_sum_m2))
    result.drivable, result.drive = result.s_sum_design.check, result.s_sum_design.drive

    if optimize_drive and (pareto_fractions or speed_design):
        base_design = result.s_sum_design
        s_min = base_design.check.s_sum_m2
        z_base = problem.pack(base_design.lengths_m, base_design.drive.amplitudes_rad, base_design.drive.phases_rad, f)
        thrust_ref = max(base_design.check.mean_thrust_n, 1e-3)  # the costs' scale: of order one
        # Time shifts leave the thrust unchanged: without an S_sum bound, φ₁ is held.
        lo, hi = free_lower.copy(), free_upper.copy()
        lo[2 * n] = hi[2 * n] = z_base[2 * n]
        unbounded, z_free, _ = solve("thrust", z_base, lo, hi, math.inf, (2 * n,))
        if pareto_fractions:
            # ε between the front's two ends: S_sum ≤ S_min + w (S_sum of the unbounded optimum − S_min).
            span = unbounded.check.s_sum_m2 - s_min
            # From the S_sum optimum, unless a link of it lies exactly on the wave: |h − g| ≡ 0 there
            # is a kink where SNOPT cannot move (the boxfish), so start from the unbounded optimum.
            z_start, previous = (z_free if base_design.links_on_wave else z_base), base_design
            for fraction in sorted(pareto_fractions):
                bound = s_min + fraction * span
                # SNOPT is local: each bound is solved from the previous point of the front and
                # from the unbounded optimum (the front's two neighbours), and the previous point
                # itself (it meets this looser bound) is the fallback; the most thrust within the
                # bound wins.
                design, z_next, _ = solve("thrust", z_start, free_lower, free_upper, bound, ())
                retry, z_retry, _ = solve("thrust", z_free, free_lower, free_upper, bound, ())
                z_prev = problem.pack(previous.lengths_m, previous.drive.amplitudes_rad,
                                      previous.drive.phases_rad, previous.frequency_hz)
                held = finish(z_prev, "thrust", bound, design.solver_status, False, ())
                options = [(design, z_next), (retry, z_retry), (held, z_prev)]
                design, z_next = max(options, key=lambda o: (_within(o[0], bound), o[0].check.mean_thrust_n * (
                    1 + 1e-6 * o[0].solver_success)))
                z_start, previous = z_next, design
                result.front.append(design)
            # SNOPT is local: the unbounded optimum is also sought from the loosest bounded one,
            # and the better kept, so the front's end is at least as good as any point on it.
            again, z_again, _ = solve("thrust", _time_shifted(problem, z_start, z_base[2 * n]), lo, hi, math.inf,
                                      (2 * n,))
            if _better(again, unbounded, "thrust"):
                unbounded, z_free = again, z_again
            result.front.append(unbounded)
        if speed_design:
            best = max([unbounded, *result.front], key=lambda d: d.check.net_thrust_n)
            z_v = problem.pack(best.lengths_m, best.drive.amplitudes_rad,
                               best.drive.phases_rad, best.frequency_hz)
            result.speed_design, _, _ = solve("speed", _time_shifted(problem, z_v, z_base[2 * n]), lo, hi, math.inf,
                                              (2 * n,))
            if _better(best, result.speed_design, "speed") and best.check.feasible:
                result.speed_design = dataclasses.replace(best, objective="speed", s_sum_bound_m2=math.inf)
    result.wall_time_s = time.perf_counter() - start
    return result


# ----------------------------------------------------------------------------- validation

#: The swim diagram's servo gains for an N-link tail (Dynamixel units): Table 3.3's motor
#: 1 and 2 gains (P 800) on every joint but the last, motor 3's (P 3000, D 250) on the last.
VALIDATION_BODY_GAINS = (800, 0, 0)
VALIDATION_TIP_GAINS = (3000, 0, 250)
#: Simulated time of a validation run [s]: the periodic path repeats the converged period,
#: so this mostly lengthens the swim dynamics' integration (~3 of its time constants).
DEFAULT_VALIDATION_DURATION_S = 60.0
#: Within this relative difference the study's prediction counts as confirmed.
VALIDATION_TOLERANCE = 0.10


@dataclass
class Validation:
    """An optimum run in the swim diagram (``simulate.run``) against the study's prediction.

    ``tracked_*`` re-evaluates the study's model on the joint motion the simulated servos
    actually produced (their measured angles and rates over the analysis window), which
    separates the servos' tracking from the rest of the model; ``amplitude_ratio``,
    ``phase_lag_deg`` and ``harmonic_distortion`` describe that tracking per joint."""

    lighthill_thrust_n: float  # simulated mean of eq. (20) at the tip
    net_thrust_n: float  # simulated mean load-cell thrust
    speed_m_s: float  # simulated steady speed (eq. 22–28 driven by the load cell)
    predicted_lighthill_thrust_n: float
    predicted_net_thrust_n: float
    predicted_speed_m_s: float
    tracked_lighthill_thrust_n: float
    tracked_net_thrust_n: float
    amplitude_ratio: np.ndarray  # measured / commanded first-harmonic amplitude per joint (nan: idle joint)
    phase_lag_deg: np.ndarray  # per joint
    harmonic_distortion: np.ndarray  # RMS of the motion beyond its first harmonic / that harmonic's RMS
    wall_time_s: float

    @staticmethod
    def _difference(simulated, predicted):
        return (simulated - predicted) / abs(predicted) if predicted else math.nan

    @property
    def thrust_difference(self):
        return self._difference(self.lighthill_thrust_n, self.predicted_lighthill_thrust_n)

    @property
    def net_thrust_difference(self):
        return self._difference(self.net_thrust_n, self.predicted_net_thrust_n)

    @property
    def speed_difference(self):
        return self._difference(self.speed_m_s, self.predicted_speed_m_s)

    @property
    def tracked_thrust_difference(self):
        return self._difference(self.lighthill_thrust_n, self.tracked_lighthill_thrust_n)

    @property
    def within_tolerance(self):
        return all(abs(d) <= VALIDATION_TOLERANCE for d in (self.thrust_difference, self.speed_difference))

    @property
    def reason(self):
        """Why the simulation differs from the study by more than VALIDATION_TOLERANCE ("" when it does not)."""
        if self.within_tolerance:
            return ""
        moving = np.flatnonzero(np.isfinite(self.amplitude_ratio))
        if moving.size == 0:
            return "no joint moves"
        tracking = ", ".join(f"joint {j + 1} {self.amplitude_ratio[j] * 100:.0f} %, lag {self.phase_lag_deg[j]:.0f}°"
                             for j in moving)
        distorted = int(moving[np.argmax(self.harmonic_distortion[moving])])
        return (f"servo tracking (amplitude reached, phase): {tracking}; joint {distorted + 1} has "
                f"{self.harmonic_distortion[distorted] * 100:.0f} % of its motion beyond the first harmonic; the "
                f"study's model on the simulated joint motion gives the simulated Lighthill thrust within "
                f"{abs(self.tracked_thrust_difference) * 100:.1f} %")


def validation_scenario(species_name, design, hydro=None, virtual_mass_kg_m=None,
                        duration_s=DEFAULT_VALIDATION_DURATION_S, time_step_s=None):
    """The tethered Scenario of an optimum: its link lengths and harmonic drive (the
    scenario's ``drive``), the study's hydrodynamics and virtual mass (``study_virtual_mass``),
    VALIDATION_*_GAINS on the servos, Lighthill's thrust with the load cell
    driving the swim dynamics (the schema's default)."""
    from fishdrake.scenario import HarmonicDriveConfig, SimulatedTail, validate_scenario

    hydro = HydroConfig() if hydro is None else hydro
    n = len(design.lengths_m)
    scenario = Scenario(species=species_name, trajectory="harmonic", duration_s=float(duration_s))
    scenario.tail.link_lengths_m = [float(v) for v in design.lengths_m]
    m, _ = study_virtual_mass(species_name, virtual_mass_kg_m, hydro)
    _, tail, m = _tail_setup(design.lengths_m, hydro, m, None)
    scenario.tail.fin_width_m = tail.fin_width_m
    scenario.hydro = dataclasses.replace(hydro, virtual_mass_kg_m=m)
    drive = design.drive
    frequencies = np.unique(np.atleast_1d(drive.frequency_hz))
    if frequencies.size != 1:
        raise ValueError(f"validation runs a drive of one frequency; this one has {frequencies.tolist()} Hz")
    scenario.drive = HarmonicDriveConfig(np.rad2deg(drive.amplitudes_rad).tolist(), np.rad2deg(drive.phases_rad).tolist(),
                                         float(frequencies[0]), np.rad2deg(drive.offsets_rad).tolist())
    gains = [VALIDATION_BODY_GAINS] * (n - 1) + [VALIDATION_TIP_GAINS]
    scenario.servo.p_gains, scenario.servo.i_gains, scenario.servo.d_gains = (list(g) for g in zip(*gains))
    if time_step_s is not None:
        scenario.driver = SimulatedTail(time_step_s=float(time_step_s))
    return scenario, validate_scenario


def validate_design(species_name, design, hydro=None, virtual_mass_kg_m=None,
                    duration_s=DEFAULT_VALIDATION_DURATION_S, time_step_s=None):
    """Runs ``design`` (an OptimalDesign) in the swim diagram and compares (``Validation``)."""
    from fishdrake import ports
    from fishdrake.simulate import run

    scenario, validate_scenario = validation_scenario(species_name, design, hydro, virtual_mass_kg_m, duration_s,
                                                      time_step_s)
    start = time.perf_counter()
    validate_scenario(scenario)
    result = run(scenario)
    summary, logs = result.summary, result.logs
    t = logs.time_s
    window = t >= summary.window_s[0] - 1e-9
    q = logs[ports.POSITION_MEASURED][window]
    v = logs[ports.VELOCITY_MEASURED][window]
    offsets, amps, phases = fit_first_harmonic(t[window], q, design.frequency_hz)
    first = offsets + amps * np.sin(2 * np.pi * design.frequency_hz * t[window][:, None] + phases)
    distortion = np.sqrt(np.mean((q - first) ** 2, axis=0)) / np.maximum(amps / np.sqrt(2), 1e-12)
    moving = design.drive.amplitudes_rad > 1e-6
    loads = PlanarTail(design.lengths_m, hydro, scenario.hydro.virtual_mass_kg_m)
    # The thrust and the drag depend on the motion's q and v alone (v̇ only enters the torques).
    chain = loads.chain_loads(q, v, np.zeros_like(q))
    tracked_thrust = float(np.mean(chain.thrust))
    return Validation(summary.mean_lighthill_thrust_n, summary.mean_thrust_n, summary.steady_speed_m_s,
                      design.check.mean_thrust_n, design.check.net_thrust_n, design.check.speed_m_s,
                      tracked_thrust, float(tracked_thrust - np.mean(chain.drag_x)),
                      np.where(moving, amps / np.where(moving, design.drive.amplitudes_rad, 1.0), np.nan),
                      np.where(moving, np.asarray(summary.phase_lag_deg, dtype=float), np.nan),
                      np.where(moving, distortion, np.nan), time.perf_counter() - start)


def _design_task(task):
    """One design of the link study, as an executor task: (species, N, options)."""
    name, n, options = task
    return optimize_design(name, n, **options)


def link_study(species_names=None, link_counts=STUDY_LINK_COUNTS, progress=None, executor=None, **options):
    """``optimize_design`` for every species and N, in that order; ``progress`` (a tqdm
    bar) is updated once per design. ``executor`` (a ``fishdrake.executor.Executor``)
    runs the designs, e.g. on Dask worker processes; default: one after the other in this
    process. A design that raises stops the study with a RuntimeError naming it."""
    from fishdrake.executor import Executor
    from fishdrake.species import SPECIES_NAMES

    names = SPECIES_NAMES if species_names is None else tuple(species_names)
    tasks = [(name, n, options) for name in names for n in link_counts]
    executor = Executor(workers=0) if executor is None else executor
    outcomes = executor.map(_design_task, tasks, [f"{name}:{n}" for name, n, _ in tasks],
                            on_result=None if progress is None else lambda i, outcome: progress.update(1))
    for (name, n, _), outcome in zip(tasks, outcomes):
        if not outcome.ok:
            raise RuntimeError(f"link study: {name}, N = {n} failed: {outcome.error}")
    return [outcome.result for outcome in outcomes]




def _validation_task(task):
    species_name, design, options = task
    return validate_design(species_name, design, **options)


def validate_study(results, progress=None, executor=None, hydro=None, virtual_mass_kg_m=None,
                   duration_s=DEFAULT_VALIDATION_DURATION_S, time_step_s=None):
    """Runs every optimum of ``results`` (``DesignResult.designs``) in the swim diagram on
    ``executor`` and stores each ``Validation`` in its design; ``progress`` is updated once
    per run. Returns the number of runs."""
    from fishdrake.executor import Executor

    options = dict(hydro=hydro, virtual_mass_kg_m=virtual_mass_kg_m, duration_s=duration_s, time_step_s=time_step_s)
    targets = [(r, d) for r in results if r.fits for d in r.designs]
    tasks = [(r.species, d, options) for r, d in targets]
    executor = Executor(workers=0) if executor is None else executor
    keys = [f"{r.species}:{r.num_links}:{i}" for i, (r, _) in enumerate(targets)]
    outcomes = executor.map(_validation_task, tasks, keys,
                            on_result=None if progress is None else lambda i, outcome: progress.update(1))
    for (r, d), outcome in zip(targets, outcomes):
        if not outcome.ok:
            raise RuntimeError(f"link study validation: {r.species}, N = {r.num_links}, '{d.label}' failed: "
                               f"{outcome.error}")
        d.validation = outcome.result
    return len(targets)


# ----------------------------------------------------------------------------- reporting


def _list(values, scale=1.0, fmt=".1f"):
    return ", ".join(format(v * scale, fmt) for v in values)


def _warnings(results):
    return [r.warning for r in results if r.fits and r.warning]


def study_table(results):
    """(headers, rows, notes) in the thesis's units: the wave-following chain and the S_sum
    optimum under the servos at the species' frequency."""
    headers = ["species", "N", "design", "lengths (mm)", "S_sum (mm²)", "peak τ (N·m)", "peak ω (rad/s)",
               "motor duty", "thrust (mN)", "speed (cm/s)", "servos"]
    rows, notes = [], []
    bases = sorted({r.base for r in results})
    if bases:
        notes.append(f"both designs of every row scored with the {' and '.join(bases)} base: the wave-following "
                     f"chain has its joints on the wave (eq. 8), the drivable optimum's joints are free, so its "
                     f"S_sum can be lower")
    masses = {(r.species, r.virtual_mass_kg_m, r.virtual_mass_source) for r in results
              if r.virtual_mass_source}
    if masses:
        notes.append("Lighthill's virtual mass m: " + "; ".join(
            f"{name} {m:.4g} kg/m from {source}" for name, m, source in sorted(masses)))
    bounds = [r.lower_bounds_m for r in results if r.fits and r.lower_bounds_m is not None]
    if bounds:
        servo_min, fin_min = min(float(b[:-1].min()) if b.size > 1 else np.inf for b in bounds), \
            max(float(b[-1]) for b in bounds)
        if np.isfinite(servo_min):
            notes.append(f"links ≥ {servo_min * 1e3:.1f} mm (the servo, as optimize-links) and the fin link ≥ "
                         f"{fin_min * 1e3:.1f} mm (50 mm fin chord + {LAST_LINK_SHELL_M * 1e3:.1f} mm shell, "
                         f"which optimize-links does not require)")
    notes.append("motor duty: the peak of |τ|/τ_stall + |ω|/ω₀ (the XM430's torque–speed line; > 1: the servo "
                 "cannot follow); thrust: eq. (20)'s period mean at U = 0; speed: eq. (28) with the net thrust")
    for warning in _warnings(results):
        notes.append("WARNING: " + warning)
    for r in results:
        if not r.fits:
            rows.append([r.species, r.num_links, "—", "does not fit (see below)"])
            notes.append(f"{r.species}, N = {r.num_links}: {r.infeasible_reason}")
            continue
        for label, check in (("wave-following", r.kinematic), ("drivable opt.", r.drivable)):
            verdict = "ok" if check.feasible else "CANNOT DRIVE"
            rows.append([r.species, r.num_links, label, _list(check.lengths_m, 1e3), check.s_sum_m2 * 1e6,
                         float(check.peak_torque_nm.max()), float(check.peak_speed_rad_s.max()),
                         float(check.peak_motor_duty.max()), check.mean_thrust_n * 1e3, check.speed_m_s * 100,
                         verdict])
            if not check.feasible:
                notes.append(f"{r.species}, N = {r.num_links}, {label}: {check.reason}")
    return headers, rows, notes


_SHORT_BINDING = (("motor line, joint ", "line "), ("joint range, joint ", "range "), ("heading, link ", "heading "),
                  ("frequency max", "f max"), ("frequency min", "f min"), (" idle (A = 0)", " idle"),
                  ("link ", "L"), (" minimum", " min"), ("S_sum bound", "ε"))


def short_binding(names):
    """The binding constraints in a table cell's words ("line 2, f max, L1 min, ε")."""
    out = []
    for name in names:
        for long, short in _SHORT_BINDING:
            name = name.replace(long, short)
        out.append(name)
    return ", ".join(out) if out else "none"


def front_table(results):
    """(headers, rows, notes): every optimum of the design question per species and N."""
    headers = ["species", "N", "design", "lengths (mm)", "f (Hz)", "amplitudes (°)", "S_sum (mm²)", "thrust (mN)",
               "net thrust (mN)", "speed (cm/s)", "motor duty", "binds", "status"]
    rows, notes = [], []
    for r in results:
        if not r.fits or not r.designs:
            continue
        for d in r.designs:
            c = d.check
            status = "ok" if d.solver_success else "WARNING " + d.solver_status
            if not c.feasible:
                status += "; CANNOT DRIVE"
            rows.append([r.species, r.num_links, d.label, _list(c.lengths_m, 1e3), d.frequency_hz,
                         _list(np.rad2deg(d.drive.amplitudes_rad), 1.0, ".0f"), c.s_sum_m2 * 1e6,
                         c.mean_thrust_n * 1e3, c.net_thrust_n * 1e3, c.speed_m_s * 100,
                         float(c.peak_motor_duty.max()), short_binding(d.binding), status])
    if rows:
        ranges = sorted({(round(lo, 3), round(hi, 3)) for r in results if r.frequency_bounds_hz
                         for lo, hi in [r.frequency_bounds_hz]})
        notes.append("the front: max thrust subject to S_sum ≤ ε (ε-constraint; ε spread between the S_sum optimum "
                     "and the unbounded thrust optimum), lengths, amplitudes, phases and frequency free; "
                     f"frequency within {', '.join(f'{lo:g}–{hi:g} Hz' for lo, hi in ranges)}")
        notes.append(f"binds: constraints within {ACTIVE_TOLERANCE:g} of their bound at the solution — line j: "
                     f"the motor line |τ|/τ_stall + |ω|/ω₀ ≤ {CONSTRAINT_TORQUE_FRACTION} on joint j; range j: "
                     f"|θ_j| ≤ the joint range; heading j: |γ_j| ≤ the heading limit; f max/min: the frequency "
                     f"bounds; Lj min: link j at its minimum; ε: the S_sum bound; j idle: A_j = 0")
        notes.append("max speed: eq. (28)'s steady speed is monotone in the net thrust (Lighthill's minus the "
                     "panels' drag along x, what the load cell reads), so it is that thrust's maximum")
    return headers, rows, notes


def validation_table(results):
    """(headers, rows, notes) of the optimum runs in the swim diagram, where validated."""
    headers = ["species", "N", "design", "thrust study (mN)", "thrust sim (mN)", "Δ thrust", "net study (mN)",
               "net sim (mN)", "speed study (cm/s)", "speed sim (cm/s)", "Δ speed", "Δ thrust, tracked motion",
               "verdict"]
    rows, notes = [], []
    for r in results:
        for d in (r.designs if r.fits else []):
            v = d.validation
            if v is None:
                continue
            tracked = v.tracked_thrust_difference
            rows.append([r.species, r.num_links, d.label, v.predicted_lighthill_thrust_n * 1e3,
                         v.lighthill_thrust_n * 1e3, f"{v.thrust_difference * 100:+.1f} %",
                         v.predicted_net_thrust_n * 1e3, v.net_thrust_n * 1e3, v.predicted_speed_m_s * 100,
                         v.speed_m_s * 100, f"{v.speed_difference * 100:+.1f} %", f"{tracked * 100:+.1f} %",
                         "within 10 %" if v.within_tolerance else "see note"])
            if not v.within_tolerance:
                notes.append(f"{r.species}, N = {r.num_links}, {d.label}: {v.reason}")
    if rows:
        notes.insert(0, "sim: simulate.run (tethered, the servos' PID on the MultibodyPlant, 5 ms steps) with the "
                        "optimum's lengths and harmonic drive; the study assumes the joints follow the drive exactly. "
                        "'tracked motion': the study's model on the joint motion the simulated servos produced")
    return headers, rows, notes


def format_study(results, title=None):
    from fishdrake.report import format_table

    headers, rows, notes = study_table(results)
    text = format_table(headers, rows, float_format=".2f", title=title)
    text += ("\n" + "\n".join(notes) if notes else "")
    headers, rows, notes = front_table(results)
    if rows:
        text += "\n\n" + format_table(headers, rows, float_format=".3g",
                                      title="the design question: S_sum against thrust where the servos bind")
        text += "\n" + "\n".join(notes)
    headers, rows, notes = validation_table(results)
    if rows:
        text += "\n\n" + format_table(headers, rows, float_format=".1f", title="the optima in the swim diagram")
        text += "\n" + "\n".join(notes)
    return text


def _wrapped_title(figure, title, width_in, results=()):
    """The title wrapped to the figure's width (a long single line is cut at the edges),
    with a WARNING line when any solve of ``results`` ended without a solution status."""
    import textwrap

    characters = max(40, int(width_in * 11))  # ~11 characters per inch at the suptitle's 11 pt
    lines = textwrap.wrap(title or "", characters)
    warnings = _warnings(results)
    if warnings:
        lines.append(f"WARNING: {len(warnings)} row(s) have solves without a solution status (red rings); "
                     f"see the table")
    if lines:
        figure.suptitle("\n".join(lines), fontsize=11)


def plot_study(results, path, limits=ServoLimits(), title=None, dpi=110):
    """S_sum, peak torque, peak speed, and predicted thrust and speed against N, per species;
    filled markers: the drivable optimum; open: the wave-following chain, crossed out (×)
    where the servos cannot drive it."""
    from fishdrake.plotting import _new_figure

    width = 13
    figure = _new_figure(width, 8)
    axes = figure.subplots(2, 3).ravel()
    quantities = [("S_sum (mm²)", lambda c: c.s_sum_m2 * 1e6),
                  ("peak joint torque (N·m)", lambda c: float(c.peak_torque_nm.max())),
                  ("peak joint speed (rad/s)", lambda c: float(c.peak_speed_rad_s.max())),
                  ("predicted mean thrust (mN)", lambda c: c.mean_thrust_n * 1e3),
                  ("predicted speed (cm/s)", lambda c: c.speed_m_s * 100),
                  ("peak motor duty (torque–speed line)", lambda c: float(c.peak_motor_duty.max()))]
    species = list(dict.fromkeys(r.species for r in results))
    for ax, (label, get) in zip(axes, quantities):
        for s_index, name in enumerate(species):
            color = f"C{s_index}"
            rows = [r for r in results if r.species == name and r.fits]
            ns = [r.num_links for r in rows]
            ax.plot(ns, [get(r.drivable) for r in rows], "o-", color=color, label=f"{name}, drivable optimum")
            ax.plot(ns, [get(r.kinematic) for r in rows], "o--", color=color, mfc="none",
                    label=f"{name}, wave-following")
            bad = [r for r in rows if not r.kinematic.feasible]
            if bad:
                ax.plot([r.num_links for r in bad], [get(r.kinematic) for r in bad], "x", color="k", ms=10,
                        mew=2, label="servos cannot drive" if s_index == 0 else None)
            failed = [r for r in rows if not r.solver_success]
            if failed:
                ax.plot([r.num_links for r in failed], [get(r.drivable) for r in failed], "o", mfc="none",
                        mec="tab:red", ms=12, mew=1.5, label="no solution status" if s_index == 0 else None)
        if "torque (N" in label:
            ax.axhline(limits.torque_nm, color="tab:red", ls=":", label="stall torque")
        if "speed (rad" in label:
            ax.axhline(limits.speed_rad_s, color="tab:red", ls=":", label="no-load speed")
        if "duty" in label:
            ax.axhline(1.0, color="tab:red", ls=":", label="motor line")
        ax.set(xlabel="number of links N", ylabel=label)
        ax.set_xticks(sorted({r.num_links for r in results}))
    handles, labels = [], []
    for ax in axes:
        for h, l in zip(*ax.get_legend_handles_labels()):
            if l not in labels:
                handles.append(h)
                labels.append(l)
    figure.legend(handles, labels, loc="outside lower center", ncol=4, fontsize=8)
    _wrapped_title(figure, title, width, results)
    figure.savefig(path, dpi=dpi)
    return path


_MARKERS = (("motor line", "^", "motor line binds"), ("joint range", "D", "joint range binds"),
            ("heading", "v", "heading limit binds"), ("frequency", "s", "frequency bound binds"))


def _marker(binding):
    for key, marker, _ in _MARKERS:
        if any(name.startswith(key) for name in binding):
            return marker
    return "o"


def plot_front(results, path, title=None, dpi=110):
    """Per species: S_sum against Lighthill's mean thrust for each N — the thrust front
    (max thrust for S_sum ≤ ε), the S_sum optimum at its left end and the speed optimum —
    with the marker naming the first servo-side constraint that binds (the motor line
    before the joint range, the heading and the frequency bound). Crosses: the swim
    diagram's thrust where validated; hollow red rings: no solution status."""
    from matplotlib.lines import Line2D

    from fishdrake.plotting import _new_figure

    species = list(dict.fromkeys(r.species for r in results if r.fits and r.designs))
    width = max(5.0 * len(species), 7.0)
    figure = _new_figure(width, 5.6)
    axes = np.atleast_1d(figure.subplots(1, max(len(species), 1), squeeze=False).ravel())
    counts = sorted({r.num_links for r in results if r.fits and r.designs})
    for ax, name in zip(axes, species):
        for r in [r for r in results if r.species == name and r.fits and r.designs]:
            color = f"C{counts.index(r.num_links)}"
            chain = [r.s_sum_design, *r.front]
            ax.plot([d.check.mean_thrust_n * 1e3 for d in chain], [d.check.s_sum_m2 * 1e6 for d in chain], "-",
                    color=color, lw=1.2, label=f"N = {r.num_links}")
            for d in r.designs:
                x, y = d.check.mean_thrust_n * 1e3, d.check.s_sum_m2 * 1e6
                face = "white" if d.objective == "speed" else color
                ax.plot([x], [y], _marker(d.binding), color=color, mfc=face, ms=7)
                if not d.solver_success or not d.check.feasible:
                    ax.plot([x], [y], "o", mfc="none", mec="tab:red", ms=13, mew=1.5)
                if d.validation is not None:
                    ax.plot([d.validation.lighthill_thrust_n * 1e3], [y], "x", color=color, ms=7, mew=1.5)
        ax.set(xlabel="predicted mean thrust, eq. (20) at U = 0 (mN)", ylabel="S_sum (mm²)", title=name)
        ax.set_xscale("log")
        ax.grid(True, which="both", alpha=0.3)
    handles, labels = [], []
    for ax in axes:
        for h, l in zip(*ax.get_legend_handles_labels()):
            if l not in labels:
                handles.append(h)
                labels.append(l)
    gray = dict(color="0.3", ls="none")
    handles += [Line2D([], [], marker=m, **gray, label=text) for _, m, text in _MARKERS]
    handles += [Line2D([], [], marker="o", **gray, label="no servo-side bind"),
                Line2D([], [], marker="o", mfc="white", **gray, label="max-speed design (open)"),
                Line2D([], [], marker="x", **gray, label="swim diagram (validated)"),
                Line2D([], [], marker="o", mfc="none", mec="tab:red", ls="none", ms=11,
                       label="no solution status / cannot drive")]
    figure.legend(handles=handles, loc="outside lower center", ncol=max(2, min(6, int(width // 2.4))), fontsize=8)
    _wrapped_title(figure, title, width, results)
    figure.savefig(path, dpi=dpi)
    return path
