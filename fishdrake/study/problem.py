"""The design problem: the decision vector z = (L / 0.1 m, A, φ, f / f_ref), its bounds,
and the functions of z the solves use — S_sum (eq. 7), Lighthill's mean thrust, the net
thrust, the motor line's two faces and the links' headings, each with its exact Jacobian
(``DesignProblem``) — and which constraints bind at a solution (``binding_constraints``).
The wave-following chain that starts every solve is ``kinematic_optimum``."""

import collections
import copy
import math

import numpy as np
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff

from fishdrake import plausibility
from fishdrake.linkopt import InfeasibleDesign, optimize_link_lengths
from fishdrake.planar_dynamics import Dual, chain_inverse_dynamics, cumsum, harmonic_motion, mean
from fishdrake.study.measures import NO_STEADY_SPEED_M_S, NoSteadySwimming, driven_s_sum_gradient, swimming_speed
from fishdrake.study.servo_model import RESPONSE_ITERATIONS, command_phasor, response_harmonics, servo_response
from fishdrake.tail_design import MIN_LINK_LENGTH_M
from fishdrake.tail_model import TailDesign
from fishdrake.waves import HarmonicDrive

#: The rig's configured joint range (hw/rig.yaml: ±60°); the URDF's ±90° is where links collide.
DEFAULT_JOINT_RANGE_RAD = np.deg2rad(60.0)
#: The sampled motor line's bound: |τ|/τ_stall + |ω|/ω₀ ≤ this at the K samples.
CONSTRAINT_TORQUE_FRACTION = 0.99
#: XM430-W350 case [m]: 46.5 mm long (along the tail) and 28.5 mm wide (hardware.md).
XM430_CASE_LENGTH_M, XM430_CASE_WIDTH_M = 0.0465, 0.0285
#: The shortest joint pitch (joint axis to the next joint axis) a link may have [m]: the next
#: servo's case (46.5 mm, a lower bound: cases end to end, nothing between them) plus the
#: clearance of the joint's hinge, half a case width (14.25 mm): the driven link's end turns
#: about the joint axis inside a half-disc of radius w/2 (a clevis round the horn), so the
#: axis must stand w/2 clear of the case in front of it for the link to swing through its
#: range. 46.5 + 14.25 = 60.75 mm, rounded up to 61 mm; the thesis's built links are 67–108 mm
#: (Table 4.1: 107.52, 77.56, 67.46 mm), its shortest servo-to-servo pitch 77.56 mm. A
#: parameter (``optimize_design(min_link_length_m=…)``, ``study links --min-pitch``).
DEFAULT_MIN_JOINT_PITCH_M = 0.061
#: The last link holds the caudal fin (the simulation's 50 mm chord, TailDesign.fin_chord_m)
#: and a shell in front of it: it must be longer than the chord by this much [m].
LAST_LINK_SHELL_M = 0.0015
LENGTH_UNIT_M = 0.1  # decision-variable unit of the link lengths
#: The drive frequency's range in the thrust and speed problems, × the species' frequency.
DEFAULT_FREQUENCY_FACTORS = (0.5, 2.0)
#: A constraint binds when it is within this fraction of its bound at the solution.
ACTIVE_TOLERANCE = 1e-3
#: How many of its latest evaluations a ``DesignProblem`` keeps: 5–7 % of the points the
#: solves of one design evaluate were evaluated before (trevally and boxfish N = 3: 46 of 925
#: and of 671), each a solve's start, a restart's or the fine check's point at a solution.
EVALUATION_CACHE_SIZE = 16
#: The amplitudes' lower bound [rad]: a joint at exactly 0 leaves a link lying on a straight
#: stretch of the wave (the boxfish's rigid front), where |h − g| ≡ 0 is a kink and SNOPT
#: sees a zero gradient; 1e-6 rad is an idle joint with a one-sided derivative (its link's
#: error area is ~0.01 mm²).
MIN_AMPLITUDE_RAD = 1e-6
#: The solver's S_sum is the trapezoid rule on √((h − g)² + δ²) with this δ [m]
#: (``kinematics.link_error_area_gradients``, quadrature "smooth"): smooth where a link lies
#: exactly on the wave (the boxfish's rigid front, where |h − g| has a kink SNOPT cannot
#: certify) and never below the reported S_sum, so S_sum ≤ ε in the solve holds for the
#: reported value too. Every S_sum the study reports is the exact one (quadrature "linear").
#: 0: the solver sees the exact S_sum as well.
S_SUM_SMOOTHING_M = 1e-5
#: Every link's heading γ_i = θ_1 + … + θ_i stays within ±this of the body axis [rad]: the
#: links run downstream (S_sum measures the area over each link's x span, which vanishes
#: and then turns negative as a link turns through 90°); 75° leaves a margin below that.
DEFAULT_MAX_HEADING_RAD = np.deg2rad(75.0)


def lower_link_bounds(num_links, min_link_length_m=DEFAULT_MIN_JOINT_PITCH_M):
    """Per-link lower bounds [m]: the minimum joint pitch (DEFAULT_MIN_JOINT_PITCH_M; never
    below the servo's case length), and for the last link at least the fin's chord plus a
    shell (see the module docstring)."""
    if not np.isfinite(min_link_length_m) or min_link_length_m < MIN_LINK_LENGTH_M * (1 - 1e-12):
        raise ValueError(f"min_link_length_m = {min_link_length_m!r} m: the minimum joint pitch must be at least "
                         f"the XM430's case length, {MIN_LINK_LENGTH_M * 1e3:.1f} mm (default "
                         f"{DEFAULT_MIN_JOINT_PITCH_M * 1e3:g} mm, the case and its hinge's clearance)")
    lower = np.full(int(num_links), float(min_link_length_m))
    lower[-1] = max(lower[-1], TailDesign().fin_chord_m + LAST_LINK_SHELL_M)
    return lower


def project_lengths(lengths, lower, total):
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
    start = project_lengths(first.lengths_m, lower, total)
    best = (mean_s_sum(wave, start, samples, base), start)
    if np.any(first.lengths_m < lower - 1e-12):
        def cost(lengths):
            return mean_s_sum(wave, project_lengths(lengths, lower, total), samples, base) * 1e6

        solution = minimize(cost, start, method="SLSQP", bounds=[(lo, total) for lo in lower],
                            constraints=[{"type": "eq", "fun": lambda L: (L.sum() - total) * 1e3}],
                            options={"ftol": 1e-10, "maxiter": 200})
        polished = project_lengths(solution.x, lower, total)
        s = mean_s_sum(wave, polished, samples, base)
        if s < best[0]:
            best = (s, polished)
    return best[1], best[0]


class DesignProblem:
    """The study's functions of the decision vector z = (L / 0.1 m (N), A [rad] (N),
    φ [rad] (N), f / f_ref (1)), each with its exact Jacobian dz: S_sum (eq. 7) against
    the wave at equal phase of the beat (``driven_s_sum_gradient``; independent of f),
    Lighthill's mean thrust and the net mean thrust (``planar_dynamics``), and the motor
    line's two faces τ/τ_stall ± ω/ω₀ at K samples of one period, as shares of the line less
    its margin (in [−1, 1] on |τ|/τ_stall + |ω|/ω₀ ≤ 1 − ``limits.line_margin``). Evaluations are cached by z (the EVALUATION_CACHE_SIZE
    latest): the cost and the constraints of one SNOPT iterate share one, and a point
    evaluated again (a solve's start, a restart from its last iterate, the fine check's
    binding constraints at a solution) is read back. ``response_iterations``: the Newton steps of
    ``servo_response`` on the servos' answer to the effort's higher harmonics (0: the
    motion is the command's first harmonic alone, one chain evaluation instead of
    ``response_iterations`` + 1), from ``response_start`` (the harmonics the steps start
    from, ``response_start_at``; None: 0); ``with_response_iterations`` makes that copy."""

    def __init__(self, wave, num_links, params, limits, samples, reference_frequency_hz, base="pinned",
                 max_heading_rad=DEFAULT_MAX_HEADING_RAD, s_sum_smoothing_m=None, gains=None,
                 command_range_rad=DEFAULT_JOINT_RANGE_RAD, response_iterations=RESPONSE_ITERATIONS):
        self.wave, self.n, self.params, self.limits = wave, int(num_links), params, limits
        self.swim = None  # the body's SwimParams for the speed (None: the scenario's)
        self.response_iterations = int(response_iterations)
        self.response_start = None
        self.gains = None if gains is None else [tuple(g) for g in gains]  # (P, I, D) per joint: the servo loop
        self.command_range_rad = float(command_range_rad)
        self.s_sum_smoothing_m = S_SUM_SMOOTHING_M if s_sum_smoothing_m is None else float(s_sum_smoothing_m)
        self.max_heading_rad = float(max_heading_rad)
        self.samples, self.f_ref, self.base = int(samples), float(reference_frequency_hz), base
        self.size = 3 * self.n + 1
        self.psi = 2 * np.pi * np.arange(self.samples) / self.samples
        self.times = self.psi / (2 * np.pi * wave.frequency_hz)  # the wave's instants at these phases
        scale = np.concatenate([np.full(self.n, LENGTH_UNIT_M), np.ones(2 * self.n)])
        self._s_sum_scale = scale  # ∂(L, A, φ)/∂z
        self._cache = collections.OrderedDict()  # z bytes → evaluation, the EVALUATION_CACHE_SIZE latest

    def with_response_iterations(self, iterations, start=None):
        """This problem with ``servo_response`` run for ``iterations`` Newton steps from
        ``start`` (own cache)."""
        other = copy.copy(self)
        other.response_iterations, other.response_start = int(iterations), start
        other._cache = collections.OrderedDict()
        return other

    def with_limits(self, limits):
        """This problem under other servo limits (e.g. another line margin; own cache)."""
        other = copy.copy(self)
        other.limits = limits
        other._cache = collections.OrderedDict()
        return other

    def response_start_at(self, z):
        """The servos' higher harmonics (Re Θ_k, Im Θ_k) at z (``servo_model.response_harmonics``)."""
        lengths, amps, phases, frequency = self.unpack(z)
        q, v, vdot = harmonic_motion(amps, phases, frequency, self.psi)
        return response_harmonics(lengths, q, v, vdot, self.psi, frequency, self.params, self.gains,
                                  self.limits.torque_nm / self.limits.speed_rad_s)

    def _s_sum_quadrature(self):
        if self.s_sum_smoothing_m > 0:
            return dict(quadrature="smooth", smoothing_m=self.s_sum_smoothing_m)
        return dict(quadrature="linear")

    def unpack(self, z):
        """(L [m], A [rad], φ [rad], f [Hz]) of z (floats)."""
        z = np.asarray(z, dtype=float)
        n = self.n
        return z[:n] * LENGTH_UNIT_M, z[n:2 * n], z[2 * n:3 * n], float(z[3 * n]) * self.f_ref

    def pack(self, lengths, amplitudes, phases, frequency_hz):
        """The decision vector z for link lengths [m], amplitudes and phases [rad] and a frequency
        [Hz]."""
        return np.concatenate([np.asarray(lengths) / LENGTH_UNIT_M, amplitudes, phases,
                               [frequency_hz / self.f_ref]])

    def evaluate(self, z):
        """Everything the solver asks of a decision vector ``z`` in one pass with exact derivatives:
        the motor line's samples, thrust and net thrust, S_sum, the motor duty, the links'
        headings and the command's amplitude. The latest evaluations are cached."""
        z = np.asarray(z, dtype=float)
        key = z.tobytes()
        if key in self._cache:
            self._cache.move_to_end(key)
            return self._cache[key]
        n, m = self.n, self.size
        zd = Dual.seed(z, 0, m)
        lengths, amps, phases = zd[:n] * LENGTH_UNIT_M, zd[n:2 * n], zd[2 * n:3 * n]
        frequency = zd[3 * n] * self.f_ref
        q, v, vdot = harmonic_motion(amps, phases, frequency, self.psi)
        if self.gains is None:  # the motion as prescribed
            chain = chain_inverse_dynamics(lengths, q, v, vdot, self.params)
        else:  # (A, φ) is the first harmonic; the servos add their answer to the effort's higher ones
            q, v, vdot, chain = servo_response(lengths, q, v, vdot, self.psi, frequency, self.params, self.gains,
                                               self.limits.torque_nm / self.limits.speed_rad_s,
                                               iterations=self.response_iterations, start=self.response_start)
        usable = self.limits.usable_line  # the line's faces as shares of the line less its margin
        torque = chain.tau * (1.0 / (self.limits.torque_nm * usable))
        speed = v * (1.0 / (self.limits.speed_rad_s * usable))
        line = [torque + speed, torque - speed]  # (K, N) each
        heading = cumsum(q, 1) * (1.0 / self.max_heading_rad)  # γ_i / γ_max, (K, N)
        thrust = mean(chain.thrust, 0)
        net = mean(chain.thrust - chain.drag_x, 0)
        L, A, phi, _ = self.unpack(z)
        s_sum, s_grad = driven_s_sum_gradient(self.wave, np.maximum(L, 1e-4), HarmonicDrive(
            np.maximum(A, 0.0), phi, self.wave.frequency_hz), self.times, self.base,
            **self._s_sum_quadrature())
        value = dict(
            line=np.concatenate([f.value.ravel() for f in line]),
            line_jacobian=np.concatenate([f.deriv.reshape(-1, m) for f in line]),
            thrust=(float(thrust.value), thrust.deriv.ravel()),
            net_thrust=(float(net.value), net.deriv.ravel()),
            s_sum=(s_sum, np.append(s_grad * self._s_sum_scale, 0.0)),
            duty=np.maximum(np.abs(line[0].value), np.abs(line[1].value)),  # (K, N): (|τ|/τs + |ω|/ω₀)/(1 − margin)
            heading=heading.value.ravel(), heading_jacobian=heading.deriv.reshape(-1, m),
            _swim=(lengths, q, v, vdot, frequency),  # ``speed``'s inputs: the motion the servos produce
        )
        if self.gains is not None:
            # The command's amplitude² / range² per joint (servo_model: the servo law's inverse).
            effort = chain.tau + v * (self.limits.torque_nm / self.limits.speed_rad_s)
            g_re, g_im, _ = command_phasor(effort, self.psi, amps, phases, frequency, self.gains)
            command = (g_re * g_re + g_im * g_im) * (1.0 / self.command_range_rad**2)
            value.update(command=command.value.ravel(), command_jacobian=command.deriv.reshape(-1, m))
        self._cache[key] = value
        if len(self._cache) > EVALUATION_CACHE_SIZE:
            self._cache.popitem(last=False)
        return value


    def speed(self, z):
        """(the free swimmer's speed U [m/s], its gradient dz): ``measures.swimming_speed``
        of the motion at the K samples (the thrust and the drag at U), what the speed optimum
        maximizes (the check reports it at CHECK_OVERSAMPLING × K)."""
        value = self.evaluate(z)
        if "speed" not in value:
            try:
                value["speed"] = swimming_speed(*value["_swim"], self.params, self.swim)[:2]
            except NoSteadySwimming:  # an iterate past the heading bound: a poor point to step back from
                value["speed"] = (NO_STEADY_SPEED_M_S, np.zeros(self.size))
        return value["speed"]


def autodiff_function(fun):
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


def scalar_autodiff_function(fun):
    """``autodiff_function`` for a function with one output: the scalar (or scalar AutoDiff) SNOPT's
    cost takes."""
    wrapped = autodiff_function(fun)

    def scalar(z):
        out = wrapped(z)
        return out[0] if np.ndim(out) else out

    return scalar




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
    if "command" in value:
        for j in np.flatnonzero(value["command"] >= (1 - tol) ** 2):
            names.append(f"command range, joint {j + 1}")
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




def check_options(num_links, samples, joint_range_rad, frequency_factors, pareto_fractions, max_heading_rad):
    """Raises ``ValueError`` naming the bad option and its allowed range: link count, samples per
    period, joint range, frequency factors, front fractions and the maximum heading."""
    if int(num_links) != num_links or num_links < 1:
        raise ValueError(f"num_links = {num_links!r} must be an integer ≥ 1")
    if int(samples) != samples or samples < 8:
        raise ValueError(f"samples = {samples!r} must be an integer ≥ 8 per period")
    if not np.isfinite(joint_range_rad) or not 0 < joint_range_rad <= np.pi / 2:
        raise ValueError(f"joint_range_rad = {joint_range_rad!r} must be in (0, π/2]")
    if not np.isfinite(max_heading_rad) or not 0 < max_heading_rad < np.pi / 2:
        raise ValueError(f"max_heading_rad = {max_heading_rad!r} must be in (0, π/2)")
    plausibility.check_heading_limit_deg(np.degrees(max_heading_rad), "max_heading_rad (in degrees)")
    low, high = frequency_factors
    if not (np.isfinite(low) and np.isfinite(high) and 0 < low <= 1 <= high):
        raise ValueError(f"frequency_factors = {frequency_factors!r}: need 0 < low ≤ 1 ≤ high (multiples of the "
                         f"species' frequency)")
    for fraction in pareto_fractions:
        if not 0 < fraction < 1:
            raise ValueError(f"pareto_fractions = {tuple(pareto_fractions)!r}: each must be in (0, 1), the share of "
                             f"the S_sum range between the front's ends")
