"""The link-length design study under the servos' limits (extends thesis §3.1.2).

The thesis optimized the link lengths of its 3-link tail for the error area S_sum (eq. 7)
alone and remarked that more links follow the wave better but load the servos more. This
study answers that for N = 2…6 and each species:

1. Kinematic optimum (the thesis's method, ``fishdrake.linkopt``): the lengths that
   minimize S_sum for a chain whose joints lie on the wave, Σ L = the tail, L_i ≥ the
   servo's 46.5 mm. Its joint trajectory (the discretized wave) is then checked against
   the servos: is it drivable?
2. Drivable optimum (``MathematicalProgram``): the link lengths L *and* the joints'
   harmonic amplitudes A_i and phases φ_i of eq. (3), θ_i = A_i sin(2π f t + φ_i), that
   minimize the period-mean S_sum of the driven chain against the wave, subject to

       Σ L_i = L_tail,  L_i ≥ L_min,  0 ≤ A_i ≤ joint range,
       |θ̇_i| ≤ ω_no-load   ⇔  A_i·2π f ≤ 4.82 rad/s         (exact for a harmonic: a bound on A_i)
       |τ_i(t_k)| ≤ τ_stall = 4.1 N·m at K samples t_k of one period,

   with τ(t) = the joint torques from ``MultibodyPlant.CalcInverseDynamics`` of the plant
   built from ``make_tail_urdf(TailDesign(link_lengths_m=L))`` with the hydrodynamic loads
   along the trajectory applied as external forces: each link's and the fin's quadratic
   drag (``hydrodynamics.planar_panel_drag`` on the simulation's panels,
   ``station.drag_panels``) and Lighthill's thrust at the tip (eq. 20, U = 0 as on the
   rig), as the simulation applies them. Started from the first-harmonic fit of the
   kinematic optimum's joint motion.

Predicted thrust: eq. (20)'s period mean from the tip's lateral velocity (U = 0, the
tethered rig); predicted speed: eq. (28)'s steady balance with that thrust.

Choices where the thesis is silent:
  * Base: "pinned" (default) — the chain's base is the rig's fixed axis, so the trajectory
    whose S_sum is scored is the one whose torques are checked on the welded plant.
  * Joint torque is the load the servo must deliver at its output: the plant is built
    with zero joint damping (the simulation's damping stands for the motor's own
    torque–speed slope, which is the servo's, not the load's). The motor's torque–speed
    line τ ≤ τ_stall(1 − |ω|/ω_no-load) is stricter than the two separate limits; its peak
    duty (τ + τ_stall ω/ω_no-load)/τ_stall is reported beside them (>1: the servo would
    saturate) but the feasibility test is the two limits as the study was posed.
  * Link lengths: every link ≥ the servo's 46.5 mm, and the last ≥ the simulated fin's 50 mm
    chord + 1.5 mm of shell (``lower_link_bounds``). The kinematic optimum is
    ``linkopt.optimize_link_lengths`` (46.5 mm for all) polished by SLSQP with these bounds.
  * Samples: K = ``samples`` per period for the torque constraints, which hold at 0.99 τ_stall
    so that a peak between samples stays below the limit; the reported peaks and the
    feasibility verdict use 4 K samples.

Solver: SNOPT (``pydrake.solvers.SnoptSolver``, shipped with Drake's wheels) when it is
available, else IPOPT. The cost's gradient is exact (``driven_s_sum_gradient``: the chain's
points differentiated in L, A and φ through the error area). The area integrates |h − g| of
the gap's piecewise-linear interpolant on the nodes exactly (``quadrature="linear"``), which
is C¹ in the design; the trapezoid rule on |h − g| has a kink wherever a node's gap is zero,
and there SNOPT stopped with info 41 ("current point cannot be improved"). Both designs of
a row are scored with this one measure (``chain_s_sum``) at the same K samples and base.
The torque constraints are Python functions of floats through a plant rebuilt per link
length, so their gradients are still finite differences (central, supplied through AutoDiffXd).
With the exact cost, SNOPT ends with a solution status within the major-iteration limit
(default 300); any other status is kept in the result (``DesignResult.warning``) and
printed as a warning by ``fishdrake study links`` and ``format_study``.
"""

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np
from pydrake.autodiffutils import AutoDiffXd, ExtractGradient, ExtractValue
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


class TailLoads:
    """Inverse dynamics of one tail design in water: the joint torques [N·m] that make the
    welded tail follow (q, v, v̇) while the drag panels and the tip's Lighthill thrust act
    on it (see the module docstring)."""

    def __init__(self, link_lengths_m, hydro=None, virtual_mass_kg_m=None, design=None):
        self.hydro = HydroConfig() if hydro is None else hydro
        base = TailDesign() if design is None else design
        self.design = dataclasses.replace(base, link_lengths_m=tuple(float(v) for v in link_lengths_m),
                                          joint_damping_nm_s=0.0)
        if virtual_mass_kg_m is None:
            scenario = Scenario(hydro=self.hydro)
            scenario.tail.fin_width_m = self.design.fin_width_m
            virtual_mass_kg_m = virtual_mass_from(scenario)
        if not np.isfinite(virtual_mass_kg_m) or virtual_mass_kg_m < 0:
            raise ValueError(f"virtual_mass_kg_m = {virtual_mass_kg_m!r} must be finite and ≥ 0")
        self.virtual_mass_kg_m = float(virtual_mass_kg_m) if self.hydro.enable_thrust else 0.0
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


class _LoadsCache:
    """TailLoads per link-length vector (finite differences revisit the same ones)."""

    def __init__(self, hydro, virtual_mass_kg_m, size=64):
        self.hydro, self.virtual_mass_kg_m, self.size = hydro, virtual_mass_kg_m, size
        self._items = {}

    def __call__(self, lengths):
        key = np.asarray(lengths, dtype=float).tobytes()
        loads = self._items.get(key)
        if loads is None:
            if len(self._items) >= self.size:
                self._items.pop(next(iter(self._items)))
            loads = self._items[key] = TailLoads(lengths, self.hydro, self.virtual_mass_kg_m)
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
    peak_motor_duty: np.ndarray  # per joint: max (|τ| + τ_stall |ω|/ω_no-load)/τ_stall
    mean_thrust_n: float  # eq. (20), U = 0
    speed_m_s: float  # eq. (28) steady speed with that thrust
    feasible: bool
    reason: str = ""  # why the servos cannot drive it ("" when feasible)


def check_trajectory(loads, trajectory, limits=ServoLimits(), s_sum_m2=math.nan, swim=None):
    """Peak joint torque and speed of ``trajectory`` on the design of ``loads``, against
    ``limits``; predicted thrust and speed. The verdict names the first limit exceeded."""
    tau, tip_v, _ = loads.joint_torques(trajectory.q, trajectory.v, trajectory.vdot)
    peak_tau = np.max(np.abs(tau), axis=0)
    peak_speed = np.max(np.abs(trajectory.v), axis=0)
    duty = np.max((np.abs(tau) + limits.torque_nm * np.abs(trajectory.v) / limits.speed_rad_s)
                  / limits.torque_nm, axis=0)
    thrust = lighthill_mean_thrust(tip_v, loads.virtual_mass_kg_m)
    speed = float(steady_speed(thrust, SwimParams() if swim is None else swim))
    reasons = []
    for i in range(loads.num_links):
        if peak_tau[i] > limits.torque_nm:
            reasons.append(f"joint {i + 1} torque {peak_tau[i]:.2f} N·m > {limits.torque_nm:.2f} N·m stall")
        if peak_speed[i] > limits.speed_rad_s:
            reasons.append(f"joint {i + 1} speed {peak_speed[i]:.2f} rad/s > {limits.speed_rad_s:.2f} rad/s no-load")
    return DesignCheck(np.asarray(loads.design.link_lengths_m), s_sum_m2, peak_tau, peak_speed, duty, thrust, speed,
                       not reasons, "; ".join(reasons))


def check_drive(link_lengths_m, drive, limits=ServoLimits(), wave=None, samples=128, hydro=None,
                virtual_mass_kg_m=None, base="pinned"):
    """``check_trajectory`` for a harmonic drive on a tail with these link lengths (S_sum
    against ``wave`` when given)."""
    trajectory = harmonic_trajectory(drive, samples)
    loads = TailLoads(link_lengths_m, hydro, virtual_mass_kg_m)
    s = driven_s_sum(wave, link_lengths_m, trajectory.q, trajectory.times, base) if wave is not None else math.nan
    return check_trajectory(loads, trajectory, limits, s)


# ----------------------------------------------------------------------------- optimization


def _finite_difference_function(fun, relative_step=1e-5, absolute_step=1e-6):
    """Wraps ``fun`` (float array → float array) for MathematicalProgram: on floats it is
    ``fun``; on AutoDiffXd it returns values with central-difference gradients chained
    through the input's gradient. Central, not forward: with forward differences' O(step)
    error in the torque Jacobian SNOPT stopped with info 41 (butterfish, N = 4 and 5)."""

    def wrapped(z):
        z = np.asarray(z)
        if z.dtype != object:
            return fun(z)
        values = ExtractValue(z).ravel()
        dz = ExtractGradient(z)
        f0 = np.atleast_1d(fun(values))
        jac = np.empty((f0.size, values.size))
        for j in range(values.size):
            step = relative_step * max(abs(values[j]), 1.0) + absolute_step
            plus, minus = values.copy(), values.copy()
            plus[j] += step
            minus[j] -= step
            jac[:, j] = (np.atleast_1d(fun(plus)) - np.atleast_1d(fun(minus))) / (2 * step)
        out = jac @ dz
        return np.array([AutoDiffXd(f0[i], out[i]) for i in range(f0.size)])

    return wrapped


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


@dataclass
class DesignResult:
    species: str
    num_links: int
    frequency_hz: float
    kinematic: DesignCheck = None  # the thesis's wave-following optimum
    drivable: DesignCheck = None  # the MathematicalProgram optimum
    drive: HarmonicDrive = None  # its joint drive
    solver: str = ""
    solver_status: str = ""
    wall_time_s: float = 0.0
    infeasible_reason: str = ""  # N links do not fit in the tail
    base: str = "pinned"  # the one base convention both designs are scored with
    lower_bounds_m: np.ndarray = None  # per-link minimum lengths [m]
    solver_success: bool = True  # False: the solver ended without a solution status

    @property
    def fits(self):
        return not self.infeasible_reason

    @property
    def warning(self):
        """One line naming the solver's status when it is not a solution, else ""."""
        if self.solver_success:
            return ""
        why = ""
        if self.drivable is not None and self.drivable.s_sum_m2 < EXACT_MATCH_S_SUM_M2:
            why = (" (the chain matches the wave, S_sum ≈ 0: |h − g| has a kink there, not a stationary point "
                   "SNOPT can certify)")
        return (f"{self.species}, N = {self.num_links}: {self.solver} ended with {self.solver_status}, not a "
                f"solution{why}; the drivable design is the best of its last iterate and its start")


def _solver():
    snopt = SnoptSolver()
    if snopt.available() and snopt.enabled():
        return snopt, "SNOPT"
    ipopt = IpoptSolver()
    if ipopt.available():
        return ipopt, "IPOPT"
    raise RuntimeError("neither SNOPT nor IPOPT is available in this pydrake build")


def optimize_design(species, num_links, limits=ServoLimits(), frequency_hz=None, samples=32, base="pinned",
                    hydro=None, virtual_mass_kg_m=None, min_link_length_m=MIN_LINK_LENGTH_M,
                    joint_range_rad=DEFAULT_JOINT_RANGE_RAD, optimize_drive=True,
                    max_iterations=DEFAULT_MAJOR_ITERATIONS):
    """Both optima of the study for one species and N (see the module docstring)."""
    species = get_species(species) if isinstance(species, str) else species
    if int(num_links) != num_links or num_links < 1:
        raise ValueError(f"num_links = {num_links!r} must be an integer ≥ 1")
    if int(samples) != samples or samples < 8:
        raise ValueError(f"samples = {samples!r} must be an integer ≥ 8 per period")
    if not np.isfinite(joint_range_rad) or not 0 < joint_range_rad <= np.pi / 2:
        raise ValueError(f"joint_range_rad = {joint_range_rad!r} must be in (0, π/2]")
    n, samples = int(num_links), int(samples)
    wave = species.wave
    if frequency_hz is not None:
        if not np.isfinite(frequency_hz) or frequency_hz <= 0:
            raise ValueError(f"frequency_hz = {frequency_hz!r} must be a finite number > 0 Hz")
        wave = dataclasses.replace(wave, frequency_hz=float(frequency_hz))
    f = wave.frequency_hz
    result = DesignResult(species.name, n, f, base=base)
    start = time.perf_counter()
    try:
        lower = result.lower_bounds_m = lower_link_bounds(n, min_link_length_m)
        kinematic_lengths, kinematic_s_sum = kinematic_optimum(wave, lower, samples, base, species.name)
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
    omega = 2 * np.pi * f
    amp_max = min(joint_range_rad, limits.speed_rad_s / omega)
    times = np.arange(samples) / (samples * f)

    # Decision variables z = (L / 0.1 m, A [rad], φ [rad]): all of order one; the cost is S_sum
    # relative to the kinematic optimum's, also of order one, which keeps SNOPT's tolerances meaningful.
    unit = LENGTH_UNIT_M
    s_ref = max(kinematic_s_sum, 1e-6)  # 1 mm² floor: the boxfish's chain can match its wave exactly

    def unpack(z):
        z = np.asarray(z, dtype=float)
        return np.maximum(z[:n] * unit, 1e-4), np.maximum(z[n:2 * n], 0.0), z[2 * n:]

    scale = np.concatenate([np.full(n, unit), np.ones(2 * n)])  # ∂(L, A, φ)/∂z

    def cost(z):
        """S_sum / s_ref; on AutoDiffXd with its exact gradient (``driven_s_sum_gradient``)."""
        z = np.asarray(z)
        values = ExtractValue(z).ravel() if z.dtype == object else z
        lengths, amps, phases = unpack(values)
        value, gradient = driven_s_sum_gradient(wave, lengths, HarmonicDrive(amps, phases, f), times, base)
        if z.dtype != object:
            return value / s_ref
        return AutoDiffXd(value / s_ref, (gradient * scale / s_ref) @ ExtractGradient(z))

    def torque(z):
        lengths, amps, phases = unpack(z)
        drive = HarmonicDrive(amps, phases, f)
        tau, _, _ = cache(lengths).joint_torques(drive.positions(times), drive.velocities(times),
                                                 drive.accelerations(times))
        return tau.ravel() / (CONSTRAINT_TORQUE_FRACTION * limits.torque_nm)

    z0 = np.concatenate([kinematic_lengths / unit, np.clip(amp0, 0.0, amp_max), phase0])
    candidates = [z0]
    if optimize_drive:
        prog = MathematicalProgram()
        z = prog.NewContinuousVariables(3 * n, "z")
        lengths_v, amps_v, phases_v = z[:n], z[n:2 * n], z[2 * n:]
        prog.AddBoundingBoxConstraint(lower / unit, np.full(n, total / unit), lengths_v)
        prog.AddLinearEqualityConstraint(np.ones((1, n)), [total / unit], lengths_v)
        prog.AddBoundingBoxConstraint(np.zeros(n), np.full(n, amp_max), amps_v)
        prog.AddBoundingBoxConstraint(phase0 - np.pi, phase0 + np.pi, phases_v)
        prog.AddCost(cost, vars=z)
        prog.AddConstraint(_finite_difference_function(torque), np.full(n * samples, -1.0),
                           np.full(n * samples, 1.0), z)
        prog.SetInitialGuess(z, z0)
        solver, name = _solver()
        options = SolverOptions()
        if name == "SNOPT":
            options.SetOption(solver.solver_id(), "Major iterations limit", int(max_iterations))
            options.SetOption(solver.solver_id(), "Major optimality tolerance", 1e-4)
            options.SetOption(solver.solver_id(), "Major feasibility tolerance", 1e-6)
        else:
            options.SetOption(solver.solver_id(), "max_iter", int(max_iterations))
        solution = solver.Solve(prog, z0, options)
        result.solver = name
        result.solver_status = str(solution.get_solution_result()).split(".")[-1]
        result.solver_success = bool(solution.is_success())
        if name == "SNOPT" and not solution.is_success():
            result.solver_status += f" (SNOPT info {solution.get_solver_details().info})"
        # Keep the better of the solution and the start (feasible by construction when its
        # torques are), both judged on the fine check, so a stalled solve never reports worse.
        candidates.insert(0, solution.GetSolution(z))
    else:
        result.solver, result.solver_status = "none (harmonic fit only)", ""

    best = None
    for z_c in candidates:
        lengths, amps, phases = unpack(z_c)
        lengths = _project(lengths, lower, total)
        drive = HarmonicDrive(np.clip(amps, 0.0, amp_max), phases, f)
        check = check_trajectory(cache(lengths), harmonic_trajectory(drive, fine), limits,
                                 driven_s_sum(wave, lengths, drive.positions(times), times, base))
        key = (not check.feasible, check.s_sum_m2)
        if best is None or key < best[0]:
            best = (key, check, drive)
    result.drivable, result.drive = best[1], best[2]
    result.wall_time_s = time.perf_counter() - start
    return result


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


# ----------------------------------------------------------------------------- reporting


def _list(values, scale=1.0, fmt=".1f"):
    return ", ".join(format(v * scale, fmt) for v in values)


def study_table(results):
    """(headers, rows, notes) in the thesis's units."""
    headers = ["species", "N", "design", "lengths (mm)", "S_sum (mm²)", "peak τ (N·m)", "peak ω (rad/s)",
               "motor duty", "thrust (mN)", "speed (cm/s)", "servos"]
    rows, notes = [], []
    bases = sorted({r.base for r in results})
    if bases:
        notes.append(f"both designs of every row scored with the {' and '.join(bases)} base: the wave-following "
                     f"chain has its joints on the wave (eq. 8), the drivable optimum's joints are free, so its "
                     f"S_sum can be lower")
    bounds = [r.lower_bounds_m for r in results if r.fits and r.lower_bounds_m is not None]
    if bounds:
        servo_min, fin_min = min(float(b[:-1].min()) if b.size > 1 else np.inf for b in bounds), \
            max(float(b[-1]) for b in bounds)
        if np.isfinite(servo_min):
            notes.append(f"links ≥ {servo_min * 1e3:.1f} mm (the servo, as optimize-links) and the fin link ≥ "
                         f"{fin_min * 1e3:.1f} mm (50 mm fin chord + {LAST_LINK_SHELL_M * 1e3:.1f} mm shell, "
                         f"which optimize-links does not require)")
    for r in results:
        if r.fits and r.warning:
            notes.append("WARNING: " + r.warning)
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


def format_study(results, title=None):
    from fishdrake.report import format_table

    headers, rows, notes = study_table(results)
    text = format_table(headers, rows, float_format=".2f", title=title)
    return text + ("\n" + "\n".join(notes) if notes else "")


def plot_study(results, path, limits=ServoLimits(), title=None, dpi=110):
    """S_sum, peak torque, peak speed, and predicted thrust and speed against N, per species;
    filled markers: the drivable optimum; open: the wave-following chain, crossed out (×)
    where the servos cannot drive it."""
    from fishdrake.plotting import _new_figure

    figure = _new_figure(13, 7.5)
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
        if "torque (N" in label:
            ax.axhline(limits.torque_nm, color="tab:red", ls=":", label="stall torque")
        if "speed (rad" in label:
            ax.axhline(limits.speed_rad_s, color="tab:red", ls=":", label="no-load speed")
        if "duty" in label:
            ax.axhline(1.0, color="tab:red", ls=":")
        ax.set(xlabel="number of links N", ylabel=label)
        ax.set_xticks(sorted({r.num_links for r in results}))
    handles, labels = axes[0].get_legend_handles_labels()
    for ax in axes[1:3]:
        for h, l in zip(*ax.get_legend_handles_labels()):
            if l not in labels:
                handles.append(h)
                labels.append(l)
    figure.legend(handles, labels, loc="outside lower center", ncol=4, fontsize=7)
    if title:
        figure.suptitle(title)
    figure.savefig(path, dpi=dpi)
    return path
