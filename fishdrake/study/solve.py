"""The solve strategy: one ``MathematicalProgram`` per objective and bound (``program.solve_once``),
the fine check after each solve with the sampled motor line tightened where it is exceeded
between samples (``StudySetup.solve``), and the order of the solves of one species × N
(``optimize_design``): the S_sum optimum at the species' frequency, the unbounded thrust
optimum, the ε-constraint front from both of its neighbours (warm starts), and the speed
optimum from the front's fastest design.

In two stages: the S_sum optimum and the front are explored on the command's first
harmonic alone (EXPLORATION_RESPONSE_ITERATIONS: one chain evaluation per iterate), then
each is polished on the servos' full response from its point (``_polish``, one Newton step
of ``servo_response`` from the harmonics at its start, POLISH_RESPONSE_ITERATIONS), and the
speed optimum is solved on the full model from the polished front. Every figure and verdict
reported is the full model's fine check."""

import dataclasses
import functools
import inspect
import math
import time
from dataclasses import dataclass

import numpy as np

from fishdrake.kinematics import discretize, fit_first_harmonic, link_error_area_gradients, period_times, \
    planar_chain_points
from fishdrake.linkopt import InfeasibleDesign
from fishdrake.species import get_species
from fishdrake.study.designs import MATCH_S_SUM_M2, DesignResult, OptimalDesign
from fishdrake.study.measures import (LINE_TOLERANCE, check_drive, check_trajectory, chain_s_sum, driven_s_sum, harmonic_trajectory, shape_drive,
                                      wave_trajectory)
from fishdrake.study.models import PlanarTail, ServoLimits, calibration_virtual_masses, study_virtual_mass
from fishdrake.study.servo_model import (RESPONSE_ITERATIONS, default_gains, effort_harmonic_residual, servo_command,
                                        servo_response)
from fishdrake.study.program import DEFAULT_MAJOR_ITERATIONS, solve_once
from fishdrake.study.problem import (CONSTRAINT_TORQUE_FRACTION, DEFAULT_FREQUENCY_FACTORS, DEFAULT_JOINT_RANGE_RAD,
                                     DEFAULT_MIN_JOINT_PITCH_M,
                                     DEFAULT_MAX_HEADING_RAD, LENGTH_UNIT_M, MIN_AMPLITUDE_RAD, DesignProblem,
                                     binding_constraints, check_options, kinematic_optimum,
                                     lower_link_bounds, project_lengths)
from fishdrake.tail_model import TailDesign
from fishdrake.waves import HarmonicDrive

STUDY_LINK_COUNTS = (2, 3, 4, 5, 6)
#: The biomimicry budget the answer is taken at: S_sum ≤ this × the S_sum optimum's at the same
#: N (the issue's example; the thesis is silent). The front gets a point there (``front_bounds``).
DEFAULT_S_SUM_BUDGET_FACTOR = 1.5
#: The budget is at least the S_sum optimum's plus this [m²] (10 mm²): where a chain matches its
#: wave (the boxfish's S_sum optimum, ~0.01 mm²) 1.5 × it would ask the solver for the wave
#: itself, below the smoothed S_sum's own floor (δ × the tail ≈ 2.5 mm², problem.S_SUM_SMOOTHING_M),
#: an infeasible bound. 10 mm² over the 252.5 mm tail is a mean gap of 0.04 mm to the wave.
S_SUM_BUDGET_FLOOR_M2 = 1e-5
#: The sensitivities' steps (``_sensitivities``): the line margin + 5 % of the line, the
#: minimum joint pitch + 5 mm.
#: Random starts besides a front point's two neighbours (``random_starts``): at the budget
#: point (the answer) DEFAULT_BUDGET_RANDOM_STARTS, at every other front point
#: DEFAULT_RANDOM_STARTS, and their seed. Two starts at every point (trevally N = 3) took the
#: solves' CPU time from 7.9 s to 18.3 s and moved no front point (December 2026), as 50
#: starts per problem never beat the S_sum optima and the thrust optima by at most 0.6 % (the
#: issue's measurement): so the other points get none by default.
DEFAULT_BUDGET_RANDOM_STARTS = 2
DEFAULT_RANDOM_STARTS = 0
RANDOM_START_SEED = 28
#: A design seeded from the N − 1 optimum replaces the study's only with more than this much
#: more thrust (relative), so rounding never swaps a design.
SEED_GAIN = 1e-4
SENSITIVITY_MARGIN_STEP = 0.05
SENSITIVITY_PITCH_STEP_M = 0.005
#: The thrust front's ε-constraints: S_sum ≤ S_min + w (S_∞ − S_min) for each fraction w, with
#: S_min the S_sum optimum's and S_∞ that of the thrust optimum without a bound (also on the front).
DEFAULT_PARETO_FRACTIONS = (0.02, 0.05, 0.1, 0.25, 0.5)
#: The fine check's samples per period, × the solver's.
CHECK_OVERSAMPLING = 4
#: Restarts of a solve that ended without a solution status, from its last iterate.
RESTARTS = 1
#: How far past its bound (relative) a solution's heading or command may end: SNOPT's "Major
#: feasibility tolerance" (1e-6) is relative to the size of z (phases up to ~2π), so its
#: solutions can end a few 1e-6 past a bound (butterfish N = 5's front point at S_sum ≤
#: 1004 mm²: a heading 8.7e-6 past 75°, i.e. 0.0007°).
FEASIBILITY_SLACK = 1e-5
#: Re-solves with a tighter sampled line when the fine check finds it exceeded between samples.
LINE_RETRIES = 2
#: The phases' bounds: ± this around the start's [rad]. A motion is 2π-periodic in each
#: phase, so the bounds only keep a solve from winding; at 2π every solve starts (its phases
#: wrapped within π of the start's) at least π from them: a phase at its bound, with its
#: joint idle at A = 1e-6 rad, left SNOPT cycling at a degenerate vertex (boxfish N = 2's
#: front point at S_sum ≤ 2621 mm²: 300 major iterations twice at ±π; 19 iterates from φ = 0).
PHASE_BOUND_RAD = 2 * np.pi
#: The solve strategy's model of the servos' answer to the effort's higher harmonics
#: (``servo_response``'s Newton steps): the strategy (the S_sum optimum, the front from its
#: neighbours, the speed optimum, every retry) runs on the command's first harmonic alone
#: (0 steps: one chain evaluation per iterate instead of RESPONSE_ITERATIONS + 1), and each
#: design it keeps is then polished on the full response from there (``_polish``), so every
#: figure and verdict reported is the full model's. None: the whole strategy on the full model.
EXPLORATION_RESPONSE_ITERATIONS = 0
#: A polish takes this many Newton steps of ``servo_response`` from the servos' harmonics at
#: its start (``DesignProblem.response_start_at``): the step's contraction (~0.25) then acts
#: on the harmonics' change since the start, which a polish keeps small, instead of on the
#: harmonics themselves, so one step (two chain evaluations per iterate instead of four) is
#: as close to the fixed point as the fine check's RESPONSE_ITERATIONS steps from 0. (The
#: speed optimum, which travels far from its start, keeps those.) None: those steps.
POLISH_RESPONSE_ITERATIONS = 1
#: SNOPT's major-iteration limit for the front's solves in the exploration, without a restart:
#: each front point has two starts (and the previous point as a fallback) and its polish, so a
#: start that crawls is cut short instead of run to DEFAULT_MAJOR_ITERATIONS twice (boxfish
#: N = 4: two starts took 870 and 1,368 of the 3,146 evaluations). None: no separate limit.
EXPLORATION_FRONT_ITERATIONS = 100


def _time_shifted(problem, z, phase_1):
    """z with every phase shifted so that φ₁ = ``phase_1`` (the same motion, later or earlier)."""
    z = np.array(z, dtype=float)
    n = problem.n
    z[2 * n:3 * n] += phase_1 - z[2 * n]
    return z


def _within(design, s_sum_bound):
    """Whether a design meets its S_sum bound and the motor line on the fine check."""
    return bool(design.check.feasible and design.check.s_sum_m2 <= s_sum_bound * (1 + 1e-6))


def _holds_headings_and_command(problem, z, tolerance=None):
    """Whether z keeps every link's heading within its limit and the command within the joint
    range (a solve that ends without a solution status can leave them broken; the fine check
    holds the motor line); default tolerance FEASIBILITY_SLACK."""
    tolerance = FEASIBILITY_SLACK if tolerance is None else tolerance
    value = problem.evaluate(z)
    command = value.get("command")
    return bool(np.max(np.abs(value["heading"])) <= 1 + tolerance
                and (command is None or np.max(command) <= 1 + tolerance))


def _better(a, b, objective):
    """Whether design a beats b: feasible first, then the higher thrust (the speed for "speed")."""
    def key(d):  # a design with no steady swimming speed (nan) is the slowest
        value = d.check.speed_m_s if objective == "speed" else d.check.mean_thrust_n
        return value if np.isfinite(value) else -np.inf

    return (a.check.feasible, key(a)) > (b.check.feasible, key(b))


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


@dataclass
class StudySetup:
    """What every solve of one species × N shares: the wave, the problem, the bounds of z for
    the S_sum problem (frequency fixed) and the free-frequency problems, the scales."""

    wave: object
    problem: DesignProblem
    lower: np.ndarray  # per-link minimum lengths [m]
    limits: ServoLimits
    base: str
    cache: _LoadsCache
    amp_max: float
    lower_z: np.ndarray
    upper_z: np.ndarray
    free_lower: np.ndarray
    free_upper: np.ndarray
    s_ref: float
    max_iterations: int
    thrust_ref: float = 1.0
    speed_ref: float = 1.0  # the speed objective's scale [m/s]
    on_solve: object = None  # called with no arguments after each solve (a progress bar's tick)
    full_problem: DesignProblem = None  # the polish's model when ``problem`` is the exploration's (else None)

    @property
    def n(self):
        return self.problem.n

    @property
    def total(self):
        return self.wave.tail_length_m

    @property
    def fine(self):
        return self.problem.samples * CHECK_OVERSAMPLING

    def bounds_of(self, objective):
        """The decision vector's bounds for ``objective`` (S_sum at the species' frequency, or the
        frequency free)."""
        return (self.lower_z, self.upper_z) if objective == "S_sum" else (self.free_lower, self.free_upper)

    def pack_design(self, design, frequency_hz=None):
        """The decision vector of ``design`` (optionally at another frequency [Hz])."""
        d = design.drive
        return self.problem.pack(design.lengths_m, d.amplitudes_rad, d.phases_rad,
                                 design.frequency_hz if frequency_hz is None else frequency_hz)

    def finish(self, z, objective, bound, status, success, fixed, line_bound=CONSTRAINT_TORQUE_FRACTION):
        """The OptimalDesign at z: lengths projected onto the tail, the fine check, the links
        lying on the wave and the binding constraints."""
        problem, wave = self.problem, self.wave
        lengths, amps, phases, frequency = problem.unpack(z)
        lengths = project_lengths(lengths, self.lower, self.total)
        drive = HarmonicDrive(np.clip(amps, 0.0, self.amp_max), phases, frequency)
        z = problem.pack(lengths, drive.amplitudes_rad, phases, frequency)
        times = problem.times
        shape = shape_drive(drive, wave).positions(times)
        s = driven_s_sum(wave, lengths, shape, times, self.base)
        trajectory = self.response_trajectory(lengths, drive)
        check = check_trajectory(self.cache(lengths), trajectory, self.limits, s)
        command, residual = self.command_of(lengths, drive, trajectory)
        points = planar_chain_points(shape, lengths, (wave.tail_start_m, 0.0))
        areas, _ = link_error_area_gradients(wave, points, np.zeros(points.shape + (0,)), times, 33, "linear")
        on_wave = tuple(int(i) + 1 for i in np.flatnonzero(areas.mean(axis=0) < MATCH_S_SUM_M2))
        lower_z, upper_z = self.bounds_of(objective)
        binding = binding_constraints(problem, z, lower_z, upper_z, bound, fixed=fixed, line_bound=line_bound)
        return OptimalDesign(objective, bound, drive, check, binding, status, success, links_on_wave=on_wave,
                             line_bound=line_bound, command=command, gains=tuple(self.problem.gains or ()),
                             line_margin=self.limits.line_margin,
                             command_residual=residual)

    def response_trajectory(self, lengths, drive):
        """The joint motion over one period (``self.fine`` samples) that the servos produce
        when the command makes ``drive`` its first harmonic (``servo_model.servo_response``);
        ``drive`` itself without a servo model."""
        trajectory = harmonic_trajectory(drive, self.fine)
        if self.problem.gains is None:
            return trajectory
        psi = 2 * np.pi * drive.frequency_hz[0] * trajectory.times
        q, v, vdot, _ = servo_response(np.asarray(lengths, dtype=float), trajectory.q, trajectory.v, trajectory.vdot,
                                       psi, float(drive.frequency_hz[0]), self.cache(lengths).params,
                                       self.problem.gains, self.limits.torque_nm / self.limits.speed_rad_s,
                                       iterations=min(self.problem.response_iterations, 1) * RESPONSE_ITERATIONS)
        return dataclasses.replace(trajectory, q=q, v=v, vdot=vdot)

    def command_of(self, lengths, drive, trajectory):
        """(command, effort residual per joint) that make the servos produce ``drive``
        (``servo_model``); (None, None) without a servo model."""
        if self.problem.gains is None:
            return None, None
        chain = self.cache(lengths).chain_loads(trajectory.q, trajectory.v, trajectory.vdot)
        effort = chain.tau + trajectory.v * (self.limits.torque_nm / self.limits.speed_rad_s)
        psi = 2 * np.pi * drive.frequency_hz[0] * trajectory.times
        return (servo_command(drive, effort, psi, self.problem.gains),
                effort_harmonic_residual(effort, psi))

    def solve(self, objective, z_start, lo, hi, bound, fixed, from_start_harmonics=False, max_iterations=None):
        """solve_once, then the fine check; while the line is exceeded between the K samples,
        tighten the sampled line by the excess and solve again from there (at most
        LINE_RETRIES times). ``from_start_harmonics``: on the full model, the servos' response
        from its harmonics at z_start (POLISH_RESPONSE_ITERATIONS; a solve that stays near its
        start). ``max_iterations``: SNOPT's limit for this solve (default ``self.max_iterations``),
        and a solve that reaches it is not restarted. Returns (design, z, solver name)."""
        n, line_bound = self.n, CONSTRAINT_TORQUE_FRACTION
        limit, restarts = (self.max_iterations, RESTARTS) if max_iterations is None else (max_iterations, 0)
        z_start = np.array(z_start, dtype=float)
        free = slice(2 * n, 3 * n)
        centre = 0.5 * (lo[free] + hi[free])
        wrapped = centre - np.pi + np.mod(z_start[free] - centre + np.pi, 2 * np.pi)  # same motion, within π of the centre
        z_start[free] = np.where(hi[free] > lo[free], wrapped, z_start[free])
        problem = self.problem
        if from_start_harmonics and problem.gains is not None and problem.response_iterations > 0 \
                and POLISH_RESPONSE_ITERATIONS is not None:
            problem = problem.with_response_iterations(POLISH_RESPONSE_ITERATIONS, problem.response_start_at(z_start))
        for attempt in range(LINE_RETRIES + 1):
            z, status, success, name = solve_once(problem, objective, z_start, lo, hi, self.total, bound,
                                                  self.s_ref, self.thrust_ref, limit, line_bound, self.speed_ref)
            for _ in range(restarts if not success else 0):  # SNOPT again from where it stopped
                z, status, success, name = solve_once(problem, objective, z, lo, hi, self.total, bound,
                                                      self.s_ref, self.thrust_ref, limit, line_bound, self.speed_ref)
                if success:
                    break
            design = self.finish(z, objective, bound, status, success, fixed, line_bound)
            peak = float(design.check.peak_motor_duty.max()) / self.limits.usable_line  # of the usable line
            if peak <= 1 + LINE_TOLERANCE or attempt == LINE_RETRIES:
                break
            line_bound *= (1 - 2e-3) / peak
            z_start = z
        if self.on_solve is not None:
            self.on_solve()
        return design, z, name


def _start_drive(chain, frequency_hz, limits, amp_max):
    """(A₀, φ₀): the wave's first harmonics, slowed onto the motor line if they are off it."""
    _, amp0, phase0 = fit_first_harmonic(chain.times, chain.theta, frequency_hz)
    speed_share = np.max(amp0) * 2 * np.pi * frequency_hz / limits.speed_rad_s
    amp0 = np.clip(amp0 * (min(1.0, 0.8 / speed_share) if speed_share > 0 else 1.0), MIN_AMPLITUDE_RAD, amp_max)
    return amp0, phase0


def _setup(result, wave, lower, options):
    """The kinematic optimum (stored in ``result``), the StudySetup of the drivable solves and
    their start z0."""
    n, samples, base, limits = result.num_links, options["samples"], result.base, options["limits"]
    f = wave.frequency_hz
    kinematic_lengths, _ = kinematic_optimum(wave, lower, samples, base, result.species)
    cache = _LoadsCache(options["hydro"], result.virtual_mass_kg_m)
    wave_traj, chain = wave_trajectory(wave, kinematic_lengths, samples * CHECK_OVERSAMPLING, base)
    # Both designs are scored with one measure: chain_s_sum at the same K samples and base.
    kinematic_chain = discretize(wave, kinematic_lengths, period_times(wave, samples), base=base)
    kinematic_s_sum = chain_s_sum(wave, kinematic_chain.points, kinematic_chain.times)
    result.kinematic = check_trajectory(cache(kinematic_lengths), wave_traj, limits, kinematic_s_sum)
    amp_max = options["joint_range_rad"]
    amp0, phase0 = _start_drive(chain, f, limits, amp_max)
    gains = options.get("gains")
    gains = (default_gains(n) if gains is None else [tuple(g) for g in gains]) if options["servo_loop"] else None
    if gains is not None and len(gains) != n:
        raise ValueError(f"gains: {len(gains)} (P, I, D) triples for {n} joints; give one per joint")
    problem = DesignProblem(wave, n, cache(kinematic_lengths).params, limits, samples, f, base,
                            options["max_heading_rad"], gains=gains, command_range_rad=amp_max)
    full_problem = None
    if gains is not None and polishes(options):
        problem, full_problem = problem.with_response_iterations(options["exploration_response_iterations"]), problem
    f_low, f_high = options["frequency_factors"]
    result.frequency_bounds_hz = (f_low * f, f_high * f)
    total = wave.tail_length_m
    # The phases within PHASE_BOUND_RAD of the start's; each solve starts them within π of it
    # (``StudySetup.solve``), so no start has a phase on its bound.
    lower_z = np.concatenate([lower / LENGTH_UNIT_M, np.full(n, MIN_AMPLITUDE_RAD), phase0 - PHASE_BOUND_RAD, [1.0]])
    upper_z = np.concatenate([np.full(n, total / LENGTH_UNIT_M), np.full(n, amp_max), phase0 + PHASE_BOUND_RAD, [1.0]])
    free_lower, free_upper = lower_z.copy(), upper_z.copy()
    free_lower[3 * n], free_upper[3 * n] = f_low, f_high
    setup = StudySetup(wave, problem, lower, limits, base, cache, amp_max, lower_z, upper_z, free_lower, free_upper,
                       s_ref=max(kinematic_s_sum, 1e-6),  # 1 mm² floor: the boxfish's chain can match its wave
                       max_iterations=options["max_iterations"], on_solve=options.get("on_solve"),
                       full_problem=full_problem)
    return setup, problem.pack(kinematic_lengths, amp0, phase0, f)


def _s_sum_optimum(setup, result, z0, optimize_drive):
    """The S_sum optimum at the species' frequency (or the start itself without a solve)."""
    frequency_index = 3 * setup.n
    if not optimize_drive:
        result.solver, result.solver_status = "none (harmonic fit only)", ""
        result.s_sum_design = setup.finish(z0, "S_sum", math.inf, "", True, (frequency_index,))
    else:
        solved, _, name = setup.solve("S_sum", z0, setup.lower_z, setup.upper_z, math.inf, (frequency_index,))
        status, success = solved.solver_status, solved.solver_success
        result.solver, result.solver_status, result.solver_success = name, status, success
        # Keep the better of the solution and the start, both judged on the fine check, so a
        # stalled solve never reports worse (the start is drivable when it is on the line).
        candidates = [solved, setup.finish(z0, "S_sum", math.inf, status, success, (frequency_index,))]
        result.s_sum_design = min(candidates, key=lambda d: (not d.check.feasible, d.check.s_sum_m2))
    result.drivable, result.drive = result.s_sum_design.check, result.s_sum_design.drive


def _phase_held_bounds(setup, z_base):
    """The free-frequency bounds with φ₁ held at z_base's (time shifts leave the thrust unchanged)."""
    n = setup.n
    lo, hi = setup.free_lower.copy(), setup.free_upper.copy()
    lo[2 * n] = hi[2 * n] = z_base[2 * n]
    return lo, hi


def random_starts(setup, count, rng):
    """``count`` random points of the free-frequency problem: lengths uniform on the simplex
    Σ L = L_tail above their minimums, amplitudes uniform in [0, the joint range], phases
    uniform in (−π, π] about the bounds' centre, the frequency uniform within its bounds."""
    n, lo, hi = setup.n, setup.free_lower, setup.free_upper
    spare = setup.total - setup.lower.sum()
    starts = []
    for _ in range(int(count)):
        lengths = setup.lower + rng.dirichlet(np.ones(n)) * spare
        amps = rng.uniform(MIN_AMPLITUDE_RAD, setup.amp_max, n)
        centre = 0.5 * (lo[2 * n:3 * n] + hi[2 * n:3 * n])
        phases = centre + rng.uniform(-np.pi, np.pi, n)
        frequency = rng.uniform(lo[3 * n], hi[3 * n]) * setup.problem.f_ref
        starts.append(setup.problem.pack(lengths, amps, phases, frequency))
    return starts


def _front_point(setup, bound, z_start, z_free, previous, extra_starts=()):
    """Max thrust within S_sum ≤ bound. SNOPT is local: the bound is solved from the previous
    point of the front and from the unbounded optimum (the front's two neighbours), and from
    each of ``extra_starts`` (random points, ``random_starts``), and the previous point itself
    (it meets this looser bound) is the fallback; the most thrust within the bound wins.
    Returns (design, z)."""
    cap = None  # exploring (polished later): at most EXPLORATION_FRONT_ITERATIONS
    if setup.full_problem is not None and EXPLORATION_FRONT_ITERATIONS is not None:
        cap = min(EXPLORATION_FRONT_ITERATIONS, setup.max_iterations)
    design, z_next, _ = setup.solve("thrust", z_start, setup.free_lower, setup.free_upper, bound, (),
                                    max_iterations=cap)
    options = [(design, z_next)]
    for z_random in extra_starts:  # from random points too, slowed onto the motor line
        options.append(setup.solve("thrust", _slowed_onto_line(setup, z_random, setup.free_lower), setup.free_lower,
                                   setup.free_upper, bound, (), max_iterations=cap)[:2])
    if np.array_equal(z_start, z_free):  # one start: the same solve twice would give the same point
        if setup.on_solve is not None:
            setup.on_solve()  # the bar counts the solve it did not need
    else:
        retry, z_retry, _ = setup.solve("thrust", z_free, setup.free_lower, setup.free_upper, bound, (),
                                        max_iterations=cap)
        options.append((retry, z_retry))
    z_prev = setup.pack_design(previous)
    if not any(d.solver_success for d, _ in options):
        # Both starts break the bound and SNOPT can end in a local minimum of the violation (the
        # boxfish: from its unbounded optimum into ±120° headings). The previous point meets
        # this looser bound and every other constraint: solve from it too (not on the bar's count).
        tick, setup.on_solve = setup.on_solve, None
        try:
            options.append(setup.solve("thrust", z_prev, setup.free_lower, setup.free_upper, bound, (),
                                       max_iterations=cap)[:2])
        finally:
            setup.on_solve = tick
    options.append((setup.finish(z_prev, "thrust", bound, design.solver_status, False, ()), z_prev))
    return max(options, key=lambda o: (_within(o[0], bound) and _holds_headings_and_command(setup.problem, o[1]),
                                       o[0].check.mean_thrust_n * (1 + 1e-6 * o[0].solver_success)))


def front_bounds(s_min, s_unbounded, fractions, budget_factor):
    """The front's S_sum bounds ε [m²], ascending: s_min + w (s_unbounded − s_min) for each
    fraction w, and the biomimicry budget max(``budget_factor`` × s_min, s_min +
    S_SUM_BUDGET_FLOOR_M2) where it lies below the unbounded optimum's S_sum (else that
    optimum is within the budget). Returns (bounds, the budget's bound or None)."""
    span = s_unbounded - s_min
    bounds = [s_min + w * span for w in sorted(fractions)]
    budget = None
    target = None if budget_factor is None else max(s_min * budget_factor, s_min + S_SUM_BUDGET_FLOOR_M2)
    if target is not None and target < s_unbounded * (1 - 1e-6):
        budget = target
        if not any(abs(b - budget) <= 1e-6 * budget for b in bounds):
            bounds = sorted(bounds + [budget])
    return bounds, budget


def _thrust_front(setup, result, fractions, budget_factor=None, starts=0, budget_starts=0):
    """The unbounded thrust optimum and the ε-constraint front between it and the S_sum
    optimum (stored in ``result.front``, ε ascending, the unbounded end last), with a point
    at the biomimicry budget ``budget_factor`` × the S_sum optimum's S_sum (``front_bounds``;
    stored as ``result.s_sum_budget_m2``)."""
    n = setup.n
    base_design = result.s_sum_design
    s_min = base_design.check.s_sum_m2
    z_base = setup.pack_design(base_design, result.frequency_hz)
    setup.thrust_ref = max(base_design.check.mean_thrust_n, 1e-3)  # the costs' scale: of order one
    setup.speed_ref = max(base_design.check.speed_m_s, 1e-3)
    lo, hi = _phase_held_bounds(setup, z_base)
    unbounded, z_free, _ = setup.solve("thrust", z_base, lo, hi, math.inf, (2 * n,))
    if not fractions:
        return unbounded, z_base
    bounds, budget = front_bounds(s_min, unbounded.check.s_sum_m2, fractions, budget_factor)
    result.s_sum_budget_m2 = math.inf if budget is None else budget
    if budget is None and budget_factor is not None and setup.on_solve is not None:
        for _ in range(2 + budget_starts + (setup.full_problem is not None)):  # the bar counted the budget point's
            setup.on_solve()
    # From the S_sum optimum, unless a link of it lies exactly on the wave: |h − g| ≡ 0 there
    # is a kink where SNOPT cannot move (the boxfish), so start from the unbounded optimum.
    z_start, previous = (z_free if base_design.links_on_wave else z_base), base_design
    rng = np.random.default_rng([RANDOM_START_SEED, n, sum(map(ord, result.species))])  # the same starts every run
    for bound in bounds:
        count = budget_starts if budget is not None and bound == budget else starts
        design, z_start = _front_point(setup, bound, z_start, z_free, previous, random_starts(setup, count, rng))
        previous = design
        result.front.append(design)
    # The unbounded optimum is also sought from the loosest bounded one, and the better kept,
    # so the front's end is at least as good as any point on it.
    again, _, _ = setup.solve("thrust", _time_shifted(setup.problem, z_start, z_base[2 * n]), lo, hi, math.inf,
                              (2 * n,))
    if _better(again, unbounded, "thrust"):
        unbounded = again
    result.front.append(unbounded)
    return unbounded, z_base


def _speed_optimum(setup, result, unbounded, z_base):
    """Max speed (the free swimmer's, ``measures.swimming_speed``) from the fastest design so far."""
    n = setup.n
    best = max([unbounded, *result.front], key=lambda d: d.check.speed_m_s if np.isfinite(d.check.speed_m_s) else -np.inf)
    lo, hi = _phase_held_bounds(setup, z_base)
    z_v = _time_shifted(setup.problem, setup.pack_design(best), z_base[2 * n])
    result.speed_design, _, _ = setup.solve("speed", z_v, lo, hi, math.inf, (2 * n,))
    if _better(best, result.speed_design, "speed") and best.check.feasible:
        result.speed_design = dataclasses.replace(best, objective="speed", s_sum_bound_m2=math.inf)


def _thrust_from_speed_optimum(setup, result, z_base):
    """SNOPT is local: when the speed optimum has more Lighthill thrust than the unbounded thrust
    optimum (the trevally, N = 4 and 5: a thrust optimum with joint 1 idle), the thrust is
    sought again from the speed optimum and the better kept as the front's end (a solve the
    progress bar does not count, as it is not always needed)."""
    n, unbounded = setup.n, result.front[-1]
    if not result.speed_design.check.mean_thrust_n > unbounded.check.mean_thrust_n:
        return
    lo, hi = _phase_held_bounds(setup, z_base)
    tick, setup.on_solve = setup.on_solve, None
    try:
        again, _, _ = setup.solve("thrust", _time_shifted(setup.problem, setup.pack_design(result.speed_design),
                                                          z_base[2 * n]), lo, hi, math.inf, (2 * n,))
    finally:
        setup.on_solve = tick
    if _better(again, unbounded, "thrust"):
        result.front[-1] = again


def _polish_bounds(setup, design, z):
    """(lower, upper, fixed) of the problem ``design`` was solved in: the S_sum problem at the
    species' frequency, the front's free-frequency problem, or (no S_sum bound) that with φ₁
    held at z's."""
    n = setup.n
    if design.objective == "S_sum":
        return setup.lower_z, setup.upper_z, (3 * n,)
    if np.isfinite(design.s_sum_bound_m2):
        return setup.free_lower, setup.free_upper, ()
    return (*_phase_held_bounds(setup, z), (2 * n,))


def _objective_key(setup, design, z):
    """Sorts designs of one problem: within their bound with every constraint held first,
    then a solution status, then the objective."""
    ok = _within(design, design.s_sum_bound_m2) and _holds_headings_and_command(setup.problem, z)
    if design.objective == "S_sum":
        value = -design.check.s_sum_m2
    else:
        value = design.check.speed_m_s if design.objective == "speed" else design.check.mean_thrust_n
    return ok, design.solver_success, value


def _slowed_onto_line(setup, z, lo):
    """z with its frequency lowered (within ``lo``) until the sampled motor line holds on the
    full model: the servos' higher harmonics push a design the exploration left on the line
    beyond it, and S_sum, the headings and the S_sum bound do not depend on f, so the polish
    starts feasible. (A start just off the line, with an idle joint at A ≈ 0 where the phase
    is degenerate, left SNOPT cycling: boxfish N = 3's S_sum ≤ 899 mm², 300 major iterations.)"""
    f = 3 * setup.n
    peak = float(np.max(np.abs(setup.problem.evaluate(z)["line"])))
    if peak <= CONSTRAINT_TORQUE_FRACTION:
        return z
    slowed = np.array(z, dtype=float)
    slowed[f] = max(lo[f], z[f] * (CONSTRAINT_TORQUE_FRACTION / peak) * (1 - 1e-3))  # the line is ≥ linear in f
    return slowed


def _polish(setup, design):
    """``design`` (solved on the exploration's model) solved again on the servos' full
    response from its point (``_slowed_onto_line``); where that ends without a solution
    status, once more from its last iterate on the fine check's model (the Newton steps from
    0; boxfish N = 2's S_sum ≤ 5242 mm² ended with SNOPT info 41 on the one step from the
    start), and the best of those and the point itself, on the full model's fine check."""
    z = setup.pack_design(design)
    lo, hi, fixed = _polish_bounds(setup, design, z)
    bound = design.s_sum_bound_m2
    polished, z_polished, _ = setup.solve(design.objective, _slowed_onto_line(setup, z, lo), lo, hi, bound, fixed,
                                          from_start_harmonics=True)
    candidates = [(polished, z_polished)]
    if not polished.solver_success:  # once more on the fine check's model, from where it stopped (not on the bar)
        tick, setup.on_solve = setup.on_solve, None
        try:
            candidates.append(setup.solve(design.objective, z_polished, lo, hi, bound, fixed)[:2])
        finally:
            setup.on_solve = tick
    start = setup.finish(z, design.objective, bound, f"{polished.solver_status} in the polish (its start kept)", False,
                         fixed)
    candidates.append((start, setup.problem.pack(start.lengths_m, start.drive.amplitudes_rad, start.drive.phases_rad,
                                                 start.frequency_hz)))
    return max(candidates, key=lambda o: _objective_key(setup, *o))[0]


def _polish_result(setup, result, unbounded):
    """The S_sum optimum, the front and the unbounded thrust optimum (when not on the front)
    polished on the full model (``_polish``), when the strategy ran on the exploration's
    (``EXPLORATION_RESPONSE_ITERATIONS``); from here on ``setup`` solves on the full model.
    Returns the unbounded thrust optimum (polished)."""
    if setup.full_problem is None:
        return unbounded
    setup.problem, setup.full_problem = setup.full_problem, None
    result.s_sum_design = _polish(setup, result.s_sum_design)
    result.drivable, result.drive = result.s_sum_design.check, result.s_sum_design.drive
    result.solver_status, result.solver_success = result.s_sum_design.solver_status, result.s_sum_design.solver_success
    on_front = bool(result.front) and result.front[-1] is unbounded
    result.front = [_polish(setup, d) for d in result.front]
    if on_front:
        return result.front[-1]
    return None if unbounded is None else _polish(setup, unbounded)


def _sensitivities(setup, result, min_pitch_m):
    """The budget point (``DesignResult.budget_design``) solved again from its own point with
    the motor-line margin raised by SENSITIVITY_MARGIN_STEP and, apart, the minimum joint pitch
    raised by SENSITIVITY_PITCH_STEP_M (``result.sensitivity``: the two designs, each with
    its ``perturbation``; None where the longer pitch leaves no room for N links). Two solves
    on the full model, warm started (not on the progress bar's count)."""
    base = result.budget_design
    if base is None:
        return
    bound, n, total = result.s_sum_budget_m2, setup.n, setup.total
    z = setup.pack_design(base)
    tick, setup.on_solve = setup.on_solve, None
    try:
        margin = min(setup.limits.line_margin + SENSITIVITY_MARGIN_STEP, 0.95)
        limits = dataclasses.replace(setup.limits, line_margin=margin)
        harder = dataclasses.replace(setup, problem=setup.problem.with_limits(limits), limits=limits, on_solve=None)
        design, _, _ = harder.solve("thrust", _slowed_onto_line(harder, z, harder.free_lower), harder.free_lower,
                                    harder.free_upper, bound, (), from_start_harmonics=True)
        found = [dataclasses.replace(design, perturbation=f"line margin {margin * 100:g} %")]
        pitch = min_pitch_m + SENSITIVITY_PITCH_STEP_M
        lower = lower_link_bounds(n, pitch)
        if lower.sum() > total * (1 + 1e-12):
            found.append(None)
        else:
            lower_z, free_lower = setup.lower_z.copy(), setup.free_lower.copy()
            lower_z[:n] = free_lower[:n] = lower / LENGTH_UNIT_M
            longer = dataclasses.replace(setup, lower=lower, lower_z=lower_z, free_lower=free_lower, on_solve=None)
            start = np.array(z, dtype=float)
            start[:n] = project_lengths(start[:n] * LENGTH_UNIT_M, lower, total) / LENGTH_UNIT_M
            design, _, _ = longer.solve("thrust", _slowed_onto_line(longer, start, free_lower), free_lower,
                                        longer.free_upper, bound, (), from_start_harmonics=True)
            found.append(dataclasses.replace(design, perturbation=f"minimum pitch {pitch * 1e3:g} mm"))
    finally:
        setup.on_solve = tick
    result.sensitivity = found


def _calibration_bands(setup, result, hydro):
    """Every design's Lighthill mean thrust and speed under each calibration of the band
    (``models.calibration_virtual_masses``), the motion held at the study's (the servos'
    response under the central m: eq. 20's thrust is linear in m at fixed motion; the speed
    moves with it through the load cell's force); the species' fitted drive's tip RMS velocity,
    which says where a design's thrust extrapolates its species' fit."""
    labels, masses = calibration_virtual_masses(hydro)
    result.band_labels, result.band_virtual_masses_kg_m = labels, masses
    species = get_species(result.species)
    fitted = check_drive(TailDesign().link_lengths_m, species.drive, setup.limits, hydro=hydro,
                         virtual_mass_kg_m=result.virtual_mass_kg_m)
    result.fitted_tip_rms_m_s = fitted.tip_rms_m_s
    designs = [d for d in [*result.designs, *result.sensitivity] if d is not None]
    for d in designs:
        trajectory = setup.response_trajectory(d.lengths_m, d.drive)
        checks = [check_trajectory(PlanarTail(d.lengths_m, hydro, m), trajectory, setup.limits, d.check.s_sum_m2)
                  for m in masses]
        d.band_thrust_n = np.array([c.mean_thrust_n for c in checks])
        d.band_speed_m_s = np.array([c.speed_m_s for c in checks])


def _species_wave(species, frequency_hz):
    wave = species.wave
    if frequency_hz is not None:
        if not np.isfinite(frequency_hz) or frequency_hz <= 0:
            raise ValueError(f"frequency_hz = {frequency_hz!r} must be a finite number > 0 Hz")
        wave = dataclasses.replace(wave, frequency_hz=float(frequency_hz))
    return wave


def _one_blas_thread(function):
    """Runs ``function`` with every BLAS and OpenMP pool of the process held to one thread
    (threadpoolctl), as on a Dask worker (which starts with OMP_NUM_THREADS=1 and the like).
    The thrust front's points are local optima that the solver's rounding picks between, and
    a multi-threaded BLAS rounds differently: in this process with numpy's two OpenBLAS
    threads, butterfish N = 5's front moved by up to 24 % in mean thrust against the same
    solve on a worker, and by 0.0 with one thread (December 2026). So a design is the same
    whether it is solved here (the Python API, notebook 7) or by ``study links --workers N``.
    The limit is process-wide while the call runs."""

    @functools.wraps(function)
    def one_thread(*args, **kwargs):
        from threadpoolctl import threadpool_limits

        with threadpool_limits(limits=1):
            return function(*args, **kwargs)

    return one_thread


@_one_blas_thread
def optimize_design(species, num_links, limits=ServoLimits(), frequency_hz=None, samples=32, base="pinned",
                    hydro=None, virtual_mass_kg_m=None, min_link_length_m=DEFAULT_MIN_JOINT_PITCH_M,
                    joint_range_rad=DEFAULT_JOINT_RANGE_RAD, optimize_drive=True,
                    max_iterations=DEFAULT_MAJOR_ITERATIONS, pareto_fractions=DEFAULT_PARETO_FRACTIONS,
                    frequency_factors=DEFAULT_FREQUENCY_FACTORS, speed_design=True,
                    max_heading_rad=DEFAULT_MAX_HEADING_RAD, servo_loop=True, gains=None, on_solve=None,
                    exploration_response_iterations=EXPLORATION_RESPONSE_ITERATIONS,
                    s_sum_budget_factor=DEFAULT_S_SUM_BUDGET_FACTOR, sensitivity=True,
                    random_starts_per_point=DEFAULT_RANDOM_STARTS, budget_random_starts=DEFAULT_BUDGET_RANDOM_STARTS):
    """The study's optima for one species and N (see the package docstring): the
    wave-following chain, the S_sum optimum under the servos at the species' frequency,
    the thrust front (max thrust with S_sum ≤ ε, ε spread by ``pareto_fractions`` between
    that optimum's S_sum and the unbounded thrust optimum's) and the speed optimum, these
    with the frequency free in ``frequency_factors`` × the species' frequency; every link
    within ±``max_heading_rad`` of the body axis. ``pareto_fractions=()`` and
    ``speed_design=False`` leave out the drive-and-thrust half. ``servo_loop``: the joint
    motion is the servos' response to a command (``servo_model``, with ``gains`` (P, I, D)
    per joint, default ``servo_model.default_gains``), the command within the joint range;
    False: the motion is the command (no servo model). ``exploration_response_iterations``:
    the strategy's model of the servos' higher harmonics before each kept design is polished
    on the full one (EXPLORATION_RESPONSE_ITERATIONS; None: no separate exploration).
    ``on_solve``: called after each solve (progress). ``min_link_length_m``: the minimum joint
    pitch (DEFAULT_MIN_JOINT_PITCH_M, ≥ the servo's case). ``limits.line_margin``: the share of
    the motor line every design leaves unused. ``s_sum_budget_factor``: the front gets a point
    at S_sum ≤ this × the S_sum optimum's (the budget the answer is taken at; None: none).
    ``random_starts_per_point``, ``budget_random_starts``: each front point, and the budget point,
    is also solved from this many random points (``random_starts``, seeded by species and N),
    the best kept.
    ``sensitivity``: that point solved again with the margin and the pitch raised
    (``_sensitivities``). Every design carries its calibration band (``_calibration_bands``)."""
    species = get_species(species) if isinstance(species, str) else species
    check_options(num_links, samples, joint_range_rad, frequency_factors, pareto_fractions, max_heading_rad)
    for name, value in (("random_starts_per_point", random_starts_per_point),
                        ("budget_random_starts", budget_random_starts)):
        if int(value) != value or value < 0:
            raise ValueError(f"{name} = {value!r} must be an integer ≥ 0")
    if s_sum_budget_factor is not None and not (np.isfinite(s_sum_budget_factor) and s_sum_budget_factor > 1):
        raise ValueError(f"s_sum_budget_factor = {s_sum_budget_factor!r}: the S_sum budget is a multiple > 1 of the "
                         f"S_sum optimum's S_sum (default {DEFAULT_S_SUM_BUDGET_FACTOR:g}), or None for none")
    n, samples = int(num_links), int(samples)
    wave = _species_wave(species, frequency_hz)
    result = DesignResult(species.name, n, wave.frequency_hz, base=base)
    result.virtual_mass_kg_m, result.virtual_mass_source = study_virtual_mass(species.name, virtual_mass_kg_m, hydro)
    start = time.perf_counter()
    lower = result.lower_bounds_m = lower_link_bounds(n, min_link_length_m)
    result.min_pitch_m, result.line_margin = float(min_link_length_m), limits.line_margin
    result.s_sum_budget_factor = math.nan if s_sum_budget_factor is None else float(s_sum_budget_factor)
    options = dict(samples=samples, limits=limits, hydro=hydro, joint_range_rad=joint_range_rad,
                   max_heading_rad=max_heading_rad, frequency_factors=frequency_factors,
                   max_iterations=max_iterations, on_solve=on_solve, servo_loop=servo_loop, gains=gains,
                   exploration_response_iterations=exploration_response_iterations)
    try:
        setup, z0 = _setup(result, wave, lower, options)
    except InfeasibleDesign as error:
        result.infeasible_reason = str(error)
        return result
    _s_sum_optimum(setup, result, z0, optimize_drive)
    unbounded = None
    if optimize_drive and (pareto_fractions or speed_design):
        unbounded, z_base = _thrust_front(setup, result, pareto_fractions, s_sum_budget_factor, random_starts_per_point,
                                          budget_random_starts)
    if optimize_drive:  # the speed optimum (the free swimmer's) on the full model
        unbounded = _polish_result(setup, result, unbounded)
    if unbounded is not None and speed_design:
        _speed_optimum(setup, result, unbounded, z_base)
        if result.front and result.front[-1] is unbounded:
            _thrust_from_speed_optimum(setup, result, z_base)
    if sensitivity and optimize_drive:
        _sensitivities(setup, result, float(min_link_length_m))
    _calibration_bands(setup, result, hydro)
    result.wall_time_s = time.perf_counter() - start
    return result


#: ``optimize_design``'s parameters, read by ``solve_settings`` (the store's key).
DESIGN_SIGNATURE = inspect.signature(optimize_design)


def polishes(options):
    """Whether a study with these ``optimize_design`` options polishes its designs on the
    full servo response (``_polish``): a servo model and an exploration with fewer steps."""
    explore = options.get("exploration_response_iterations", EXPLORATION_RESPONSE_ITERATIONS)
    return bool(options.get("servo_loop", True)) and explore is not None and explore < RESPONSE_ITERATIONS


def solve_count(pareto_fractions=DEFAULT_PARETO_FRACTIONS, speed_design=True, optimize_drive=True, polished=True,
                budget=True, starts=DEFAULT_RANDOM_STARTS, budget_starts=DEFAULT_BUDGET_RANDOM_STARTS):
    """How many ``StudySetup.solve`` calls one design makes (for a progress bar in solves);
    ``polished``: with one polish per kept design (``polishes``); ``budget``: with the front's
    point at the S_sum budget (``front_bounds``)."""
    if not optimize_drive:
        return 0
    count = kept = 1
    if pareto_fractions or speed_design:
        points = len(pareto_fractions) + (1 if budget and pareto_fractions else 0)
        with_budget = budget and pareto_fractions
        count += 1 + ((2 + starts) * points + 1 + (budget_starts - starts if with_budget else 0)
                      if pareto_fractions else 0) + (1 if speed_design else 0)
        kept += points + 1  # the front and its unbounded end (the speed optimum is solved after)
    return count + (kept if polished else 0)


def embed_with_idle_joint(design, lower, total):
    """The (N − 1)-link ``design`` as a point of the N-link problem with per-link minimums
    ``lower`` (N,): its longest link that can be cut into two within them is cut at the
    shorter piece's minimum, and the joint between the pieces is idle (A = MIN_AMPLITUDE_RAD):
    the same chain, the same motion. Returns (lengths (N,), amplitudes, phases, the joint
    made idle, 1-based), or None when no link is long enough to cut."""
    lengths = np.asarray(design.lengths_m, dtype=float)
    amps, phases = np.asarray(design.drive.amplitudes_rad), np.asarray(design.drive.phases_rad)
    n = lengths.size + 1
    best = None
    for j in range(n - 1):  # cut link j into the new links j and j + 1
        need = lower[j] + lower[j + 1]
        if lengths[j] >= need * (1 + 1e-12) and (best is None or lengths[j] - need > best[1]):
            best = (j, lengths[j] - need)
    if best is None:
        return None
    j = best[0]
    first = lower[j]
    cut = np.concatenate([lengths[:j], [first, lengths[j] - first], lengths[j + 1:]])
    cut = project_lengths(cut, lower, total)
    new_amps = np.concatenate([amps[:j + 1], [MIN_AMPLITUDE_RAD], amps[j + 1:]])
    new_phases = np.concatenate([phases[:j + 1], [phases[j + 1] if j + 1 < n - 1 else phases[j]], phases[j + 1:]])
    return cut, new_amps, new_phases, j + 2


@_one_blas_thread
def reseed_design(species, num_links, result, previous, **options):
    """``result`` (the N-link study of ``optimize_design(species, num_links, **options)``)
    with its budget point and its unbounded thrust optimum solved again from the (N − 1)-link
    ``previous`` optimum's (``embed_with_idle_joint``) on the full model, each kept where it
    has more thrust within its bound (SNOPT is local: butterfly N = 5's speed optimum was 26 %
    below the N = 4 design embedded). What was replaced is listed in ``result.seeded``; the
    sensitivities and the bands of a replaced budget point are computed again."""
    options = {k: v for k, v in options.items() if k != "on_solve"}
    if not (result.fits and previous is not None and previous.fits and result.front and previous.front):
        return result
    bound_options = DESIGN_SIGNATURE.bind(species, num_links, **options)
    bound_options.apply_defaults()
    o = bound_options.arguments
    species_obj = get_species(species) if isinstance(species, str) else species
    wave = _species_wave(species_obj, o["frequency_hz"])
    scratch = DesignResult(result.species, result.num_links, result.frequency_hz, base=o["base"])
    scratch.virtual_mass_kg_m = result.virtual_mass_kg_m
    lower = lower_link_bounds(result.num_links, o["min_link_length_m"])
    setup_options = dict(samples=o["samples"], limits=o["limits"], hydro=o["hydro"],
                         joint_range_rad=o["joint_range_rad"], max_heading_rad=o["max_heading_rad"],
                         frequency_factors=o["frequency_factors"], max_iterations=o["max_iterations"], on_solve=None,
                         servo_loop=o["servo_loop"], gains=o["gains"],
                         exploration_response_iterations=o["exploration_response_iterations"])
    setup, _ = _setup(scratch, wave, lower, setup_options)
    if setup.full_problem is not None:  # the full model, as the polish
        setup.problem, setup.full_problem = setup.full_problem, None
    setup.thrust_ref = max(result.s_sum_design.check.mean_thrust_n, 1e-3)
    setup.speed_ref = max(result.s_sum_design.check.speed_m_s, 1e-3)
    replaced = []
    targets = [("the budget point", result.budget_design, previous.budget_design),
               ("the unbounded thrust optimum", result.front[-1], previous.front[-1])]
    for name, current, source in targets:
        if current is None or source is None or (name != "the budget point" and current is result.budget_design):
            continue
        embedded = embed_with_idle_joint(source, lower, setup.total)
        if embedded is None:
            continue
        cut, amps, phases, idle = embedded
        z = setup.problem.pack(cut, np.clip(amps, MIN_AMPLITUDE_RAD, setup.amp_max), phases,
                               float(np.clip(source.frequency_hz, *result.frequency_bounds_hz)))
        bound = current.s_sum_bound_m2
        design, z_end, _ = setup.solve("thrust", _slowed_onto_line(setup, z, setup.free_lower), setup.free_lower,
                                       setup.free_upper, bound, (), from_start_harmonics=True)
        ok = _within(design, bound) and _holds_headings_and_command(setup.problem, z_end) and design.verdict == "ok"
        if ok and design.check.mean_thrust_n > current.check.mean_thrust_n * (1 + SEED_GAIN):
            index = next(i for i, d in enumerate(result.front) if d is current)
            result.front[index] = design
            replaced.append(f"{name} from N = {result.num_links - 1}'s with joint {idle} idle: "
                            f"{(design.check.mean_thrust_n / current.check.mean_thrust_n - 1) * 100:+.1f} % thrust")
    result.seeded = replaced
    if replaced:
        if o["sensitivity"]:
            _sensitivities(setup, result, float(o["min_link_length_m"]))
        _calibration_bands(setup, result, o["hydro"])
    return result
