"""The free swimmer's settled speed, found instead of waited for (issue 26, deliverable 3).

A free run from rest reaches its steady speed on the body's surge time scale (≈ 14 s for
the trevally, 45 drive periods to settle to 0.1 %), while the tail reaches its orbit in
one or two periods. ``settle_free_speed`` uses that separation: with the tail on its orbit,
the surge speed at the start of a period, U, maps to the speed one period later, P(U),
and the settled swimmer is the fixed point P(U*) = U*. Near it P is nearly linear with a
slope λ = exp(−T/τ) close to 1, so iterating P (simulating on) converges as λᵏ, but a
secant iteration on the residual g(U) = P(U) − U finds U* in a few periods.

Each trial continues the same simulation: the body's surge velocity is set to the next
guess at a trial boundary (the tail keeps its state, the loads' one-step body history is
restarted at the new speed) and one trial is simulated; as the guesses converge the kicks
vanish, so the last trial is a true periodic orbit of the whole swimmer. A trial is one
period, or half of one where the drive is half-wave antisymmetric (``half_wave_symmetric``:
every species' drive and wave) and a period an even number of steps (``trial_steps``): the
surge-only swimmer is then mirror-symmetric over half a period and its surge speed repeats
every half period on the orbit, so the half period's map has the same fixed point at half
the cost per trial. The first trial starts at the end of the
ramp (``SETTLE_PERIODS``). The settled speed reported is the last trial's mean, the body's
displacement over it divided by its length (the discrete plant's exact step mean), moved
linearly to the secant's U* along the last two trials' means; the residual is the distance
of the last trial to the fixed point the last two trials imply, |g|/|1 − λ̂| with λ̂ the
secant's slope of P.

``simulate.run(path="steady")`` runs the same search (``find_orbit``) in its own diagram,
sets the body to the secant's U*, lets one trial pass untouched (no step the summary's
centred differences read straddles that kick) and summarises the next period on the orbit
as the periodic path summarises its last one.

Only the surge-only swimmer (``swim.lateral_dynamics: false``, the default) is supported:
with sway and yaw the orbit has a heading that drifts, and a kick of the surge speed alone
is not a point of the same orbit.
"""

import time
from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator

from fishdrake.scenario import SimulatedTail, commensurate_scenario, simulator_config
from fishdrake.station import MakeSwimDiagram, desired_trajectory

#: Periods simulated after the ramp before the first trial. The tail's orbit settles in
#: about 1.5 periods (the tethered state repeats to 7e-7 by then), but the first trial need
#: not be on it: the secant's later trials are. Measured against the search converged to
#: 1e-8 (trevally_free; ×1.3 amplitude; 0.5 Hz; m = 0.2335 kg/m; half-period trials,
#: December 2026), none reached the same settled speeds as one (within 0.0053 % against
#: 0.0056 %) in the same number of trials, a period sooner. (It was 2, then 1, with
#: whole-period trials.)
SETTLE_PERIODS = 0
#: The first kicked guess is U* ≈ P(U) + c·(P(U) − U) after the natural trial, c = 1/(1 − λ)
#: for a map of slope λ. Near rest the drag is small and λ is near 1, near U* it is
#: exp(−T_trial/τ); the c that lands on U* measured (c = (U* − P)/(P − U), half-period
#: trials straight after the ramp, December 2026): 8.3 for trevally_free, 5.6 at amplitude
#: ×1.3, 8.3 at 0.5 Hz, 10.2 at m = 0.2335 kg/m. The secant corrects any c. (With
#: whole-period trials it measured 2.3–5.9 and was 4; a half period's λ is the square root of
#: a period's, so its c is about twice as large.)
FIRST_STEP_GAIN = 8.0
#: The default stop: the estimated distance to the fixed point under this fraction of U.
SPEED_TOLERANCE = 1e-4


@dataclass
class SettledSpeed:
    """The free swimmer's periodic steady state found by ``settle_free_speed``."""

    speed_m_s: float  # mean surge speed on the orbit (the last trial's, moved to U*) [m/s]
    boundary_speed_m_s: float  # the surge speed at a trial boundary on the orbit, the secant's U* [m/s]
    residual_m_s: float  # estimated |U − U*| of the last trial, |g|/|1 − λ̂| [m/s]
    residual_percent: float  # the same, % of U*
    converged: bool  # residual within the tolerance
    periods_simulated: float  # drive periods simulated, ramp included
    iterations: int  # trials (one period each, or half of one: ``trial_steps``)
    wall_time_s: float
    time_step_s: float
    history: list = field(default_factory=list)  # (U, P(U)) of every trial [m/s]
    kick_times_s: list = field(default_factory=list)  # when the body's speed was set to a guess [s]


def check_settle_scenario(scenario):
    """Refuses a scenario ``settle_free_speed`` cannot settle, naming why."""
    if scenario.coupling != "free" or not isinstance(scenario.driver, SimulatedTail):
        raise ValueError("settle_free_speed needs a simulated free swimmer (coupling: free, driver: "
                         f"!SimulatedTail); this scenario is {scenario.coupling} with a "
                         f"{type(scenario.driver).__name__} driver")
    if scenario.swim.lateral_dynamics:
        raise ValueError("settle_free_speed supports the surge-only swimmer (swim.lateral_dynamics: false); with "
                         "sway and yaw free, run from rest (simulate.run) for as long as the speed needs")
    frequencies = np.unique(np.atleast_1d(getattr(desired_trajectory(scenario), "frequency_hz", 0.0)))
    if frequencies.size != 1 or not frequencies[0] > 0:
        raise ValueError("settle_free_speed needs a drive of one frequency (a periodic orbit)")


def check_settle_arguments(tolerance=SPEED_TOLERANCE, max_iterations=20, settle_periods=SETTLE_PERIODS):
    """Refuses a tolerance, trial count or settling span the search cannot use, naming it."""
    if isinstance(tolerance, bool) or not isinstance(tolerance, (int, float, np.integer, np.floating)) or \
            not (np.isfinite(tolerance) and tolerance > 0):
        raise ValueError(f"tolerance = {tolerance!r} must be a fraction of the speed > 0")
    if int(max_iterations) != max_iterations or max_iterations < 2:
        raise ValueError(f"max_iterations = {max_iterations!r} must be a whole number ≥ 2")
    if int(settle_periods) != settle_periods or settle_periods < 0:
        raise ValueError(f"settle_periods = {settle_periods!r} must be a whole number ≥ 0")


def half_wave_symmetric(scenario, samples=64, trajectory=None):
    """Whether the scenario's drive is half-wave antisymmetric, θ(t + T/2) = −θ(t) (to 1e-9
    of its amplitude; every species' harmonic drive and discretized wave is, a drive with an
    offset or a second harmonic is not). The surge-only swimmer is then mirror-symmetric
    over half a period (y → −y moves the tail to its mirror image and leaves the surge force
    as it was), so its orbit repeats its surge speed every half period and the half period's
    speed map has the period map's fixed point. ``trajectory``: the scenario's
    ``desired_trajectory``, if the caller has it."""
    trajectory = desired_trajectory(scenario) if trajectory is None else trajectory
    period = trajectory.period_s
    t = (np.arange(samples) + 0.37) * (period / samples)
    theta, mirrored = (np.asarray(trajectory.positions(t)) for t in (t, t + period / 2))
    return bool(np.max(np.abs(theta + mirrored)) <= 1e-9 * max(np.max(np.abs(theta)), 1e-12))


def trial_steps(scenario, trajectory=None):
    """Plant steps per trial of the search: half a period where the drive is half-wave
    antisymmetric (``half_wave_symmetric``) and a period is an even number of steps (the
    boxfish's 0.55 Hz runs 273), else a period. ``scenario`` as run (commensurate);
    ``trajectory`` its ``desired_trajectory``, if the caller has it."""
    trajectory = desired_trajectory(scenario) if trajectory is None else trajectory
    per_period = int(round(trajectory.period_s / scenario.driver.time_step_s))
    return (per_period // 2 if per_period % 2 == 0 and half_wave_symmetric(scenario, trajectory=trajectory)
            else per_period)


def search_end_s(scenario, max_iterations=20, settle_periods=SETTLE_PERIODS, extra_periods=0):
    """The latest time [s] the search (``find_orbit``) can reach: what the diagram's drive
    must cover (``MakeSwimDiagram(end_s=…)``). ``scenario`` with its commensurate step."""
    trajectory = desired_trajectory(scenario)
    h = scenario.driver.time_step_s
    per_period = int(round(trajectory.period_s / h))
    first = int(np.ceil(scenario.ramp_s / h - 1e-9)) + settle_periods * per_period
    return (first + (max_iterations + 1) * trial_steps(scenario, trajectory) + (1 + extra_periods) * per_period) * h


def settle_free_speed(scenario, tolerance=SPEED_TOLERANCE, max_iterations=20, settle_periods=SETTLE_PERIODS):
    """The free swimmer's settled speed (``SettledSpeed``; see the module docstring):
    the ramp and ``settle_periods`` periods from rest, then one trial per secant step
    until the estimated distance to the fixed point is under ``tolerance`` of the speed,
    at most ``max_iterations`` trials (``converged`` says whether it got there).
    ``simulate.run(path="steady")`` runs the same search and summarises the orbit."""
    check_settle_arguments(tolerance, max_iterations, settle_periods)
    scenario = commensurate_scenario(scenario)
    check_settle_scenario(scenario)
    start = time.perf_counter()
    swim = MakeSwimDiagram(scenario, end_s=search_end_s(scenario, max_iterations, settle_periods), logs=False)
    try:
        simulator = Simulator(swim.diagram)
        swim.set_initial_state(simulator.get_mutable_context())
        ApplySimulatorConfig(simulator_config(scenario), simulator)
        simulator.Initialize()
        settled = find_orbit(swim, simulator, tolerance, max_iterations, settle_periods)
    finally:
        swim.close()
    settled.wall_time_s = time.perf_counter() - start
    return settled


def find_orbit(swim, simulator, tolerance=SPEED_TOLERANCE, max_iterations=20, settle_periods=SETTLE_PERIODS,
               extra_periods=0, advance=None, first_step_gain=None):
    """The secant search of ``settle_free_speed`` on a built free swim diagram ``swim``
    (``MakeSwimDiagram`` of a commensurate scenario, its drive to at least ``search_end_s``)
    whose ``simulator`` is initialized at t = 0; leaves the simulator at the end of the
    last trial, or, with ``extra_periods``, after one more trial from the secant's U* (the
    body set to it, a kick under the tolerance) and ``extra_periods`` whole periods
    simulated with no kick. A trial is half a period where the drive is half-wave
    symmetric (``trial_steps``).
    ``advance(t)``: how to advance the simulator (default ``simulator.AdvanceTo``).
    ``first_step_gain``: c of the first guess (default ``FIRST_STEP_GAIN``).
    Returns ``SettledSpeed`` (``wall_time_s`` of the search alone)."""
    start = time.perf_counter()
    first_step_gain = FIRST_STEP_GAIN if first_step_gain is None else float(first_step_gain)
    scenario = swim.scenario
    advance = simulator.AdvanceTo if advance is None else advance
    trajectory = desired_trajectory(scenario)
    period = trajectory.period_s
    h = scenario.driver.time_step_s
    per_period = int(round(period / h))
    per_trial = trial_steps(scenario, trajectory)  # half a period where the drive is half-wave symmetric
    first = int(np.ceil(scenario.ramp_s / h - 1e-9)) + settle_periods * per_period
    parts = swim.station_parts
    plant, swimmer = parts.plant, parts.swimmer
    root = simulator.get_mutable_context()
    plant_context = plant.GetMyMutableContextFromRoot(root)

    def body():
        state = plant.GetPositionsAndVelocities(plant_context, swimmer)
        return float(state[0]), float(state[1])  # x of G along W's x, its rate (the surge speed)

    def trial(k, speed=None, steps=per_trial):
        if speed is not None:  # the kick: the tail keeps its state, the body takes the guess
            plant.SetVelocities(plant_context, swimmer, [speed])
            parts.hydrodynamics.start_body_history(root, plant.GetPositionsAndVelocities(plant_context, swimmer))
        x0, u0 = body()
        advance((k + steps) * h)
        x1, u1 = body()
        return u0, u1, (x1 - x0) / (steps * h)

    k = first
    advance(k * h)
    history, means, kicks = [], [], []
    u, p, mean = trial(k)  # the natural trial: no kick
    k += per_trial
    history.append((u, p))
    means.append(mean)
    # The first guess: U* ≈ P(U) + c·g, the secant corrects it (see FIRST_STEP_GAIN).
    guess = p + first_step_gain * (p - u)
    residual, converged = np.inf, False
    for _ in range(max_iterations - 1):
        kicks.append(k * h)
        u, p, mean = trial(k, guess)
        k += per_trial
        history.append((u, p))
        means.append(mean)
        (u_a, p_a), (u_b, p_b) = history[-2], history[-1]
        g_a, g_b = p_a - u_a, p_b - u_b
        slope = (g_b - g_a) / (u_b - u_a) if u_b != u_a else -1.0  # λ̂ − 1
        if not slope < 0:  # P must contract toward the fixed point; fall back to a plain step
            slope = -0.1
        residual = abs(g_b / slope)
        guess = u_b - g_b / slope  # the secant's U*: its error is about the product of the last two trials'
        if residual <= tolerance * max(abs(u_b), 1e-6):
            converged = True
            break
    # The last trial's mean moved to the secant's U* along the last two trials' means: the
    # trial itself ran at the distance ``residual`` from the orbit, the correction is second order.
    mean = _mean_at(guess, history[-2:], means[-2:]) if len(history) > 1 else mean
    if extra_periods:  # the body set to the secant's U* (a kick under the tolerance), then a
        kicks.append(k * h)  # trial untouched so that no step a summary differentiates straddles the kick
        trial(k, guess)
        k += per_trial
    for _ in range(int(extra_periods)):  # on the orbit, untouched: the period a summary reads
        _, _, mean = trial(k, steps=per_period)
        k += per_period
    return SettledSpeed(mean, guess, float(residual), float(100 * residual / abs(guess)) if guess else float("nan"),
                        converged, k * h / period, len(history), time.perf_counter() - start, h, history, kicks)


def _mean_at(speed, trials, means):
    """The trial mean speed at boundary speed ``speed``, linear through the last two trials'
    (U, P(U)) ``trials`` and their ``means``."""
    (u_a, _), (u_b, _) = trials
    return means[1] if u_b == u_a else means[1] + (means[1] - means[0]) / (u_b - u_a) * (speed - u_b)
