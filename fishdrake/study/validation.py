"""Validation in the swim diagram: each optimum's lengths and drive run through
``fishdrake.simulate.run`` (the same diagram ``fishdrake simulate`` runs, tethered, the
servos' PID on the MultibodyPlant), compared with the study's prediction (``Validation``),
with the study's model re-evaluated on the joint motion the simulated servos produced; and
in the free swim diagram (the tail on its forebody, ``coupling: free``), its settled speed
(``steady_state.settle_free_speed``) against the study's swimming speed."""

import dataclasses
import math
import time

import numpy as np

from fishdrake.kinematics import fit_first_harmonic, fit_harmonics
from fishdrake.scenario import HydroConfig, Scenario
from fishdrake.study.designs import (MOTION_LAG_TOLERANCE_DEG, MOTION_TOLERANCE,  # noqa: F401  (the result
                                     VALIDATION_TOLERANCE, Validation)  # type and its tolerances: designs)
from fishdrake.study.records import design_key, digest
from fishdrake.study.models import PlanarTail, study_virtual_mass, tail_setup
from fishdrake.study.servo_model import DEFAULT_BODY_GAINS, DEFAULT_TIP_GAINS, default_gains

#: The swim diagram's servo gains for an N-link tail (Dynamixel units), unless a design
#: carries its own (``OptimalDesign.gains``): see ``servo_model.default_gains``.
VALIDATION_BODY_GAINS = DEFAULT_BODY_GAINS
VALIDATION_TIP_GAINS = DEFAULT_TIP_GAINS
#: Simulated time of a validation run [s]: the periodic path repeats the converged period,
#: so this mostly lengthens the swim dynamics' integration (~3 of its time constants).
DEFAULT_VALIDATION_DURATION_S = 60.0
#: A tethered validation run lasts at least this many of its body's surge time constants
#: τ = (m_b − X_am)/(½ρ C_D S_A · U) at the study's rig speed U beyond its ramp: from rest,
#: eq. (22) with a steady force reaches u = U tanh(t/τ), 1 − tanh(4) = 0.07 % short. At 60 s
#: the boxfish's S_sum optima (1.0 mN, U = 4.7 cm/s, τ = 58 s) had reached tanh(1.0) = 77 %
#: of their speed: the −23 % "miss" was the run's length, not the model.
SETTLE_TIME_CONSTANTS = 4.0
#: The drive's ramp at the start of a validation run [s] (the scenario's ``ramp_s``; its
#: default is 1 s). The periodic path checks for the steady state from the ramp's end, so a
#: shorter ramp ends the run sooner, and the converged period does not depend on it: over the
#: 96 optima of ``study links --n-links 2:6``, 0.5 s against 1 s moved the simulated
#: Lighthill and load-cell mean thrusts by < 1e-5 and the steady speed by ≤ 0.06 % (what
#: 60 s of swim integration keeps of how the run started), for 11 % fewer plant steps
#: (142,258 → 126,880 over the 96 runs; 0 s: 116,304, a step in the goal at t = 0).
DEFAULT_VALIDATION_RAMP_S = 0.5
#: The plant step of a validation run [s]; None: the scenario's (the shipped 5 ms, which the
#: servo law's fix converged: trevally N = 2 and 3 front designs at 1.5 Hz and duty 0.99,
#: mean thrust and speed at 5 ms within 0.05 % of 1 ms; before the fix the same design was
#: −42 % at 5 ms).
DEFAULT_VALIDATION_TIME_STEP_S = None
#: A joint the study moves less than this [rad] is idle (it holds its link against the others):
#: its amplitude ratio and lag are not reported (the optimizer's floor is 1e-6 rad).
IDLE_AMPLITUDE_RAD = 1e-4
#: The tracked motion: the simulated joint motion's periodic fit to this many harmonics,
#: evaluated at this many samples of one period.
TRACKED_HARMONICS = 9
TRACKED_SAMPLES = 256
#: The free validation run (``free_validation_scenario``): the design in the free swim
#: diagram (``coupling: free``, surge only, the study's water model and m), its settled speed
#: found by ``steady_state.settle_free_speed`` to this share of the speed. The plant steps
#: per period: 200, as the shipped trevally_free (its mean speed within 0.2 % of the step → 0
#: limit there), not the tethered 400 that guards the load cell's small mean.
FREE_VALIDATION_TOLERANCE = 1e-4
FREE_VALIDATION_STEPS_PER_PERIOD = 200


def validation_gains(num_links):
    """(P, I, D) per joint of an N-link tail in the swim diagram (Dynamixel units)."""
    return default_gains(num_links)


def settle_duration(speed_m_s, scenario, time_constants=SETTLE_TIME_CONSTANTS):
    """``time_constants`` × the surge time constant m/(k U) [s] of ``scenario``'s body at
    ``speed_m_s`` (0 where the speed is not a positive number)."""
    from fishdrake.station import swim_params_from

    if not (np.isfinite(time_constants) and time_constants >= 0):
        raise ValueError(f"settle_time_constants = {time_constants!r} must be a number ≥ 0 (0: no lengthening)")
    if not (np.isfinite(speed_m_s) and speed_m_s > 0):
        return 0.0
    swim = swim_params_from(scenario)
    return float(time_constants) * swim.surge_mass / (swim.drag_factor * float(speed_m_s))


def validation_scenario(species_name, design, hydro=None, virtual_mass_kg_m=None,
                        duration_s=DEFAULT_VALIDATION_DURATION_S, time_step_s=None,
                        ramp_s=DEFAULT_VALIDATION_RAMP_S, settle_time_constants=SETTLE_TIME_CONSTANTS):
    """The tethered Scenario of an optimum, ``duration_s`` long or long enough for its body
    to settle (``settle_duration``): its link lengths and the command it sends the
    servos (``OptimalDesign.sent``, the scenario's ``drive``), the study's hydrodynamics and
    virtual mass (``study_virtual_mass``), the design's gains (else VALIDATION_*_GAINS),
    Lighthill's thrust with the load cell driving the swim dynamics (the schema's default)."""
    from fishdrake.scenario import HarmonicDriveConfig, validate_scenario

    hydro = HydroConfig() if hydro is None else hydro
    n = len(design.lengths_m)
    scenario = Scenario(species=species_name, trajectory="harmonic", duration_s=float(duration_s),
                        ramp_s=float(ramp_s))
    scenario.duration_s = max(scenario.duration_s, float(ramp_s) + settle_duration(
        design.check.tethered_speed_m_s, scenario, settle_time_constants))
    scenario.tail.link_lengths_m = [float(v) for v in design.lengths_m]
    m, _ = study_virtual_mass(species_name, virtual_mass_kg_m, hydro)
    _, tail, m = tail_setup(design.lengths_m, hydro, m, None)
    scenario.tail.fin_width_m = tail.fin_width_m
    scenario.hydro = dataclasses.replace(hydro, virtual_mass_kg_m=m)
    drive = design.sent
    frequencies = np.unique(np.atleast_1d(drive.frequency_hz))
    if frequencies.size != 1:
        raise ValueError(f"validation runs a drive of one frequency; this one has {frequencies.tolist()} Hz")
    scenario.drive = HarmonicDriveConfig(np.rad2deg(drive.amplitudes_rad).tolist(), np.rad2deg(drive.phases_rad).tolist(),
                                         float(frequencies[0]), np.rad2deg(drive.offsets_rad).tolist())
    gains = list(design.gains) if design.gains else validation_gains(n)
    scenario.servo.p_gains, scenario.servo.i_gains, scenario.servo.d_gains = (list(g) for g in zip(*gains))
    step = DEFAULT_VALIDATION_TIME_STEP_S if time_step_s is None else time_step_s
    if step is not None:
        scenario.driver = dataclasses.replace(scenario.driver, time_step_s=float(step))
    return scenario, validate_scenario


def free_validation_scenario(tethered, steps_per_period=FREE_VALIDATION_STEPS_PER_PERIOD, initial_speed_m_s=0.0):
    """The free swimmer of a tethered validation scenario (``validation_scenario``): the same
    tail, command, gains and water, ``coupling: free`` with sway and yaw off (the study's
    surge-only swimmer), the plant step T/``steps_per_period``, the body started at
    ``initial_speed_m_s`` (``validate_design``: the study's speed, so that the settling's
    secant starts near its fixed point; the fixed point it converges to does not depend on it)."""
    from fishdrake.scenario import SimulatedTail

    start = float(initial_speed_m_s) if np.isfinite(initial_speed_m_s) else 0.0
    scenario = dataclasses.replace(tethered, coupling="free",
                                   swim=dataclasses.replace(tethered.swim, lateral_dynamics=False,
                                                            initial_speed_m_s=start))
    period = 1.0 / float(np.atleast_1d(tethered.drive.frequency_hz)[0])
    driver = tethered.driver if isinstance(tethered.driver, SimulatedTail) else SimulatedTail()
    scenario.driver = dataclasses.replace(driver, time_step_s=period / int(steps_per_period),
                                          min_steps_per_period=int(steps_per_period))
    return scenario


def validate_free(scenario, tolerance=FREE_VALIDATION_TOLERANCE):
    """(settled speed [m/s], converged, wall time [s]) of the free swimmer ``scenario``."""
    from fishdrake.steady_state import settle_free_speed

    settled = settle_free_speed(scenario, tolerance=tolerance)
    return settled.speed_m_s, settled.converged, settled.wall_time_s


def validate_design(species_name, design, hydro=None, virtual_mass_kg_m=None,
                    duration_s=DEFAULT_VALIDATION_DURATION_S, time_step_s=None, ramp_s=DEFAULT_VALIDATION_RAMP_S,
                    free=True, settle_time_constants=SETTLE_TIME_CONSTANTS):
    """Runs ``design`` (an OptimalDesign) in the swim diagram, tethered and (``free``) free
    swimming, and compares (``Validation``); the tethered run lasts ``duration_s`` or
    ``settle_time_constants`` of its body's surge time constants (``validation_scenario``)."""
    from fishdrake import ports
    from fishdrake.simulate import run

    scenario, validate_scenario = validation_scenario(species_name, design, hydro, virtual_mass_kg_m, duration_s,
                                                      time_step_s, ramp_s, settle_time_constants)
    validate_scenario(scenario)
    free_run = (math.nan, False, math.nan)
    if free:
        free_scenario = free_validation_scenario(scenario, initial_speed_m_s=design.check.speed_m_s)
        validate_scenario(free_scenario)
        free_run = validate_free(free_scenario)
    start = time.perf_counter()
    result = run(scenario)
    summary, logs = result.summary, result.logs
    t = logs.time_s
    window = t >= summary.window_s[0] - 1e-9
    q = logs[ports.POSITION_MEASURED][window]
    offsets, amps, phases = fit_first_harmonic(t[window], q, design.frequency_hz)
    first = offsets + amps * np.sin(2 * np.pi * design.frequency_hz * t[window][:, None] + phases)
    distortion = np.sqrt(np.mean((q - first) ** 2, axis=0)) / np.maximum(amps / np.sqrt(2), 1e-12)
    predicted = design.drive  # the motion the study predicts the servos produce
    moving = predicted.amplitudes_rad > IDLE_AMPLITUDE_RAD
    lag = np.rad2deg(np.angle(np.exp(1j * (predicted.phases_rad - phases))))
    loads = PlanarTail(design.lengths_m, hydro, scenario.hydro.virtual_mass_kg_m)
    # The thrust and the drag depend on the motion's q and v alone (v̇ only enters the torques).
    # The logged rate of a discrete plant is its step's mean, half a step behind q; the loads
    # in the diagram take it to q's instant, and so must the study's (the panels' mean drag
    # along x is a small difference that half a step moves by ~15 mN on the thrust front):
    # q and its rate from the motion's periodic fit, at one period of uniform samples.
    period = 1.0 / design.frequency_hz
    at = t[window][0] + np.arange(TRACKED_SAMPLES) * period / TRACKED_SAMPLES
    q_fit, v_fit = fit_harmonics(t[window], q, design.frequency_hz, TRACKED_HARMONICS, at)
    chain = loads.chain_loads(q_fit, v_fit, np.zeros_like(q_fit))
    tracked_thrust = float(np.mean(chain.thrust))
    return Validation(summary.mean_lighthill_thrust_n, summary.mean_thrust_n, summary.steady_speed_m_s,
                      design.check.mean_thrust_n, design.check.net_thrust_n, design.check.tethered_speed_m_s,
                      tracked_thrust, float(tracked_thrust - np.mean(chain.drag_x)),
                      np.where(moving, amps / np.where(moving, predicted.amplitudes_rad, 1.0), np.nan),
                      np.where(moving, lag, np.nan),
                      np.where(moving, distortion, np.nan), time.perf_counter() - start,
                      free_run[0], design.check.speed_m_s, free_run[1], free_run[2])


def _validation_task(task):
    species_name, design, options, as_record = task
    validation = validate_design(species_name, design, **options)
    if as_record:
        from fishdrake.study.records import to_record

        return to_record(validation)
    return validation


def validation_key(species, design, options):
    """The store key of one validation run: ``design_key`` and a hash of what the run
    simulates, the scenario ``validation_scenario`` builds from ``options`` (the lengths,
    the command and the gains sent, the water, the plant step, the duration and ramp, the
    servo law's settings) and the defaults of ``simulate.run`` it runs with."""
    import inspect

    from fishdrake.executor import installed_version
    from fishdrake.simulate import run

    options = dict(options)
    free = options.pop("free", True)
    scenario, _ = validation_scenario(species, design, **options)
    run_defaults = {k: repr(p.default) for k, p in inspect.signature(run).parameters.items()
                    if p.default is not inspect.Parameter.empty}
    text = dict(scenario=repr(scenario), run=run_defaults, version=repr(installed_version()))
    if free:  # the free run's swimmer and its stop
        text["free"] = repr((free_validation_scenario(scenario, initial_speed_m_s=design.check.speed_m_s),
                             FREE_VALIDATION_TOLERANCE))
    return f"{design_key(species, design)}:{digest(text)[:16]}"


def validate_study(results, progress=None, executor=None, hydro=None, virtual_mass_kg_m=None,
                   duration_s=DEFAULT_VALIDATION_DURATION_S, time_step_s=None, store=None,
                   ramp_s=DEFAULT_VALIDATION_RAMP_S, free=True, settle_time_constants=SETTLE_TIME_CONSTANTS):
    """Runs every optimum of ``results`` (``DesignResult.designs``) in the swim diagram on
    ``executor``, tethered and (``free``) free swimming, and stores each ``Validation`` in its design; ``progress`` is updated once
    per run. ``store`` (a path or ``ResultStore``): each finished run is written there at
    once, and runs it already holds (same species, design and simulated scenario,
    ``validation_key``) are read back, not run again. Returns the number of runs."""
    from fishdrake.executor import Executor
    from fishdrake.study.records import from_record

    options = dict(hydro=hydro, virtual_mass_kg_m=virtual_mass_kg_m, duration_s=duration_s, time_step_s=time_step_s,
                   ramp_s=ramp_s, free=free, settle_time_constants=settle_time_constants)
    targets = [(r, d) for r in results if r.fits for d in r.designs]
    tasks = [(r.species, d, options, store is not None) for r, d in targets]
    executor = Executor(workers=0) if executor is None else executor
    keys = [validation_key(r.species, d, options) for r, d in targets]  # what each run simulates
    if len(set(keys)) != len(keys):  # the same optimum twice in one row (e.g. the speed optimum kept the front's)
        keys = [f"{key}:{i}" for i, key in enumerate(keys)]
    if store is not None and progress is not None:  # runs finished before (a resumed study)
        from fishdrake.executor import ResultStore

        stored = (store if isinstance(store, ResultStore) else ResultStore(store)).records()[0]
        progress.update(sum(key in stored for key in keys))
    outcomes = executor.map(_validation_task, tasks, keys, store=store,
                            on_result=None if progress is None else lambda i, outcome: progress.update(1))
    for (r, d), outcome in zip(targets, outcomes):
        if not outcome.ok:
            raise RuntimeError(f"link study validation: {r.species}, N = {r.num_links}, '{d.label}' failed: "
                               f"{outcome.error}")
        d.validation = from_record(outcome.result) if store is not None else outcome.result
    return len(targets)
