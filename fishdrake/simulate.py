"""Running the swim diagram and summarizing a run in the thesis's terms (Table 5.1).

Definitions used in the summary (the thesis does not spell them out):
  * The analysis window is the last ``analysis_periods`` whole drive periods of the run.
  * Mean, max and min thrust: of the rig's load-cell signal ``tail.thrust_measured``
    over the window (what Table 5.1 reports); the Lighthill term's own mean beside it.
  * Steady forward speed: the mean surge speed u over the last drive period, in cm/s
    and in body lengths per second with the fish's body length (twice the tail, §3.1.2).
  * Joint tracking error, in the thesis's percent form (Fig. 3.8), two ways, since the
    thesis does not say which it used: the amplitude error |1 − A_measured/A_commanded|
    ×100 of first-harmonic fits (with the phase lag beside it), and RMS(θ_cmd − θ) over
    the window divided by the commanded amplitude ×100 (which also counts the lag).
"""

import csv
import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator, SimulatorConfig

from fishdrake import ports, servo
from fishdrake.plausibility import RunDiverged, check_run_outcome
from fishdrake.kinematics import fit_first_harmonic
from fishdrake.scenario import SimulatedTail, tethered_twin
from fishdrake.station import (MakeSwimDiagram, command_lead_s, desired_trajectory, servo_gains_from,
                               swim_params_from, swim_runs_in_loop, tail_design_from, thrust_port, virtual_mass_from)
from fishdrake.sensors import describe as describe_sensor
from fishdrake.sensors import sense_load_cell
from fishdrake.swim_dynamics import rig_flow, simulate_swim, steady_speed
from fishdrake.tail_model import linear_momentum, moving_base_momentum
from fishdrake.trajectory_source import ramped_state
from fishdrake.tail_design import BODY_LENGTH_M


def simulator_config(scenario):
    """Fixed-step second-order integration of the continuous swim state (when it runs in
    the loop), one step per plant step; the plant and servo are discrete at that period.
    The rig has no plant step: its control period paces the loop."""
    driver = scenario.driver
    dt = driver.time_step_s if isinstance(driver, SimulatedTail) else driver.control_period_s
    return SimulatorConfig(integration_scheme="runge_kutta2", max_step_size=dt, use_error_control=False,
                           target_realtime_rate=0.0, publish_every_time_step=False)


@dataclass
class RunLogs:
    """Time series of a run, each (samples, width), sampled at the scenario's log period."""

    time_s: np.ndarray
    signals: dict = field(default_factory=dict)

    def __getitem__(self, name):
        return self.signals[name]

    def write_csv(self, path):
        """One row per sample; each column named for its quantity with its SI unit
        (``column_names``): e.g. ``time_s``, ``joint1_position_rad``, ``thrust_measured_n``,
        ``panel4_fin_drag_fx_n``, ``surge_u_m_s``."""
        header, columns = ["time_s"], [self.time_s[:, None]]
        for name, data in self.signals.items():
            header += column_names(name, data.shape[1])
            columns.append(data)
        table = np.concatenate(columns, axis=1)
        with open(path, "w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(header)
            writer.writerows(np.round(table, 9).tolist())


_PER_JOINT = {ports.POSITION_COMMANDED: "goal_rad", ports.POSITION_MEASURED: "position_rad",
              ports.VELOCITY_MEASURED: "velocity_rad_s", ports.CURRENT_MEASURED: "current_a", "sim.pwm": "pwm_units"}
_FIXED = {ports.THRUST_MEASURED: ["thrust_measured_n"], "sim.lighthill_thrust": ["lighthill_thrust_n"],
          "sim.tip_state": ["tip_x_m", "tip_y_m", "tip_vx_m_s", "tip_vy_m_s"], "sim.drag_power": ["drag_power_w"],
          "swim_state": ["swim_x_m", "swim_y_m", "heading_psi_rad", "surge_u_m_s", "sway_v_m_s", "yaw_rate_r_rad_s"]}


def column_names(signal, width):
    """The CSV columns of a logged signal, named with units. Joint signals are per joint
    (joint1…); ``sim.drag`` is (f_x, f_y, τ_z) per panel in W — one panel per link shell,
    then the fin; PWM is in the servo's units (885 = 100 % duty)."""
    if signal in _PER_JOINT:
        return [f"joint{i + 1}_{_PER_JOINT[signal]}" for i in range(width)]
    if signal in _FIXED and len(_FIXED[signal]) == width:
        return list(_FIXED[signal])
    if signal == "sim.drag":
        panels = width // 3
        names = [f"panel{k + 1}_link{k + 1}" for k in range(panels - 1)] + [f"panel{panels}_fin"]
        return [f"{p}_drag_{c}" for p in names for c in ("fx_n", "fy_n", "tz_nm")]
    return [f"{signal}[{i}]" for i in range(width)]


@dataclass
class RunSummary:
    species: str
    duration_s: float
    window_s: tuple
    mean_thrust_n: float
    max_thrust_n: float
    min_thrust_n: float
    mean_lighthill_thrust_n: float
    steady_speed_m_s: float
    speed_from_mean_thrust_m_s: float
    tracking_error_percent: np.ndarray  # RMS form
    tracking_rms_rad: np.ndarray
    amplitude_error_percent: np.ndarray
    phase_lag_deg: np.ndarray
    virtual_mass_kg_m: float
    wall_time_s: float
    thrust_form: str
    coupling: str
    path: str = "full"  # "full": the tail simulated for duration_s; "periodic": until periodic, then repeated
    tail_simulated_s: float = float("nan")  # how much of the run the tail was simulated for [s]
    window_periods: int = 0  # whole drive periods after the ramp in the analysis window
    sensor: str = ""  # the load-cell chain the sensed figures went through (fishdrake.sensors)
    sensed_mean_thrust_n: float = float("nan")
    sensed_max_thrust_n: float = float("nan")
    sensed_min_thrust_n: float = float("nan")
    speed_oscillation_m_s: float = float("nan")  # peak-to-peak surge speed over the last period
    tip_excursion_m: float = float("nan")  # peak-to-peak lateral tip motion A_pp over the window
    strouhal_number: float = float("nan")  # St = f·A_pp/U with U the steady speed
    virtual_mass_source: str = ""  # "scenario" (fitted or set) or "eq. (21)" (first principles)
    # Mean surge speed over the last period minus that over the window's first period: a
    # free run that has not settled says so (the body's time constant is ~10 s).
    speed_drift_m_s: float = float("nan")
    dh_dt_reading: str = "material"
    time_step_s: float = float("nan")  # the plant step that ran [s] (``commensurate_scenario``)
    # Periodic path: whether the motion settled to a periodic steady state within the
    # tolerance ("" for the full path); a motion that did not was simulated in full.
    periodic_settled: str = ""
    notes: list = field(default_factory=list)  # what a reader must know about these figures
    # Change of the mean surge speed from the period before the last to the last [% of the
    # last]: how far the steady speed still is from settled (NaN: fewer than two periods).
    speed_change_percent: float = float("nan")

    @property
    def speed_body_lengths_s(self):
        return self.steady_speed_m_s / BODY_LENGTH_M


@dataclass
class RunResult:
    scenario: object
    logs: RunLogs
    summary: RunSummary


PATHS = ("auto", "full", "periodic")


def window_mean(t, y, start_s, end_s):
    """Time mean of samples y(t) over [start_s, end_s] (trapezoid, ends interpolated), so a
    window of whole periods gives the period mean whatever the sampling phase."""
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    inside = (t > start_s) & (t < end_s)
    tt = np.concatenate([[start_s], t[inside], [end_s]])
    ends = np.array([np.interp(start_s, t, y), np.interp(end_s, t, y)]) if y.ndim == 1 else \
        np.array([[np.interp(x, t, y[:, j]) for j in range(y.shape[1])] for x in (start_s, end_s)])
    yy = np.concatenate([ends[:1], y[inside], ends[1:]])
    return np.trapezoid(yy, tt, axis=0) / (end_s - start_s)


def window_peak(t, y, start_s, end_s, sign=1.0):
    """The largest (sign +1) or smallest (sign −1) value of samples y(t) in the window,
    refined by the parabola through the extreme sample and its neighbours, so it does not
    depend on where the samples fall on the peak."""
    t = np.asarray(t, dtype=float)
    values = sign * np.asarray(y, dtype=float)
    index = np.flatnonzero((t >= start_s - 1e-12) & (t <= end_s + 1e-12))
    k = index[np.argmax(values[index])]
    if 0 < k < len(values) - 1:
        a, b, c = values[k - 1], values[k], values[k + 1]
        curvature = a - 2 * b + c
        if curvature < 0:
            return sign * (b - 0.125 * (c - a) ** 2 / curvature)
    return sign * values[k]


def reference_positions(scenario, times_s):
    """The drive the servos track, θ_d(t) [rad] at ``times_s`` (faded in, clamped at the
    joint limits as the station clamps its command) — not the lead-shifted goal."""
    trajectory = desired_trajectory(scenario)
    n = trajectory.num_joints
    theta = ramped_state(trajectory, scenario.ramp_s, np.asarray(times_s, dtype=float))[:, :n]
    limit = tail_design_from(scenario).joint_limit_rad
    return np.clip(theta, -limit, limit)


ANALYSIS_PERIODS = 5  # whole drive periods a summary averages over


def minimum_duration_s(scenario, analysis_periods=ANALYSIS_PERIODS):
    """The shortest run whose analysis window holds ``analysis_periods`` whole periods
    after the ramp [s]."""
    return scenario.ramp_s + analysis_periods * desired_trajectory(scenario).period_s


def check_window(scenario, analysis_periods=ANALYSIS_PERIODS):
    """Refuses a run too short for an honest summary, naming the minimum duration."""
    needed = minimum_duration_s(scenario, analysis_periods)
    if scenario.duration_s < needed - 1e-9:
        period = desired_trajectory(scenario).period_s
        raise ValueError(f"duration_s = {scenario.duration_s:g} s is too short for a summary: it needs the "
                         f"{scenario.ramp_s:g} s ramp plus {analysis_periods} whole periods of "
                         f"{period:.4g} s, at least {needed:.2f} s")
    return scenario


def summarize(scenario, logs, wall_time_s=float("nan"), analysis_periods=ANALYSIS_PERIODS, path="full",
              tail_simulated_s=float("nan")):
    """The run's Table 5.1 figures over the last ``analysis_periods`` whole periods after
    the ramp (fewer when the run is shorter: ``window_periods`` says how many; a run with
    none after the ramp falls back to the span after it, and ``check_window`` refuses such
    runs where a summary is the product)."""
    trajectory = desired_trajectory(scenario)
    period = trajectory.period_s
    t = logs.time_s
    end = scenario.duration_s
    whole = int(np.floor((end - scenario.ramp_s) / period + 1e-9))
    periods = max(min(analysis_periods, whole), 0)
    start = end - periods * period if periods else min(scenario.ramp_s, 0.5 * end)
    window = (start, end)
    thrust = logs[ports.THRUST_MEASURED][:, 0]
    lighthill = (window_mean(t, logs["sim.lighthill_thrust"][:, 0], start, end)
                 if "sim.lighthill_thrust" in logs.signals else float("nan"))
    speed = float(window_mean(t, logs["swim_state"][:, 3], max(end - period, 0.0), end))
    before = float(window_mean(t, logs["swim_state"][:, 3], end - 2 * period, end - period)) \
        if end - 2 * period >= t[0] else float("nan")
    speed_change = 100.0 * (speed - before) / abs(speed) if speed != 0 else float("nan")
    mask = t >= start - 1e-9
    commanded = reference_positions(scenario, t[mask])
    measured = logs[ports.POSITION_MEASURED][mask]
    rms = np.sqrt(np.mean((commanded - measured) ** 2, axis=0))
    amplitude = 0.5 * (commanded.max(axis=0) - commanded.min(axis=0))
    _, a_cmd, ph_cmd = fit_first_harmonic(t[mask], commanded, 1.0 / period)
    _, a_meas, ph_meas = fit_first_harmonic(t[mask], measured, 1.0 / period)
    moving = amplitude > 1e-6
    with np.errstate(divide="ignore", invalid="ignore"):
        percent = np.where(moving, 100.0 * rms / amplitude, np.nan)
        amp_error = np.where(moving, 100.0 * np.abs(1.0 - a_meas / a_cmd), np.nan)
    lag = np.where(moving, np.rad2deg((ph_cmd - ph_meas + np.pi) % (2 * np.pi) - np.pi), np.nan)
    params = swim_params_from(scenario)
    mean_thrust = float(window_mean(t, thrust, start, end))
    # The rig's sensed figures over every whole period after the ramp: its 10 samples/s
    # alias the load's 2f swing, so a 5-period window of samples is a poor mean.
    sensed_t, sensed = sense_load_cell(t, thrust, scenario.load_cell)
    inside = sensed_t >= end - max(whole, 1) * period - 1e-9
    sensed_figures = (float(sensed[inside].mean()), float(sensed[inside].max()), float(sensed[inside].min())) \
        if inside.any() else (float("nan"),) * 3
    last = t >= end - period - 1e-9
    oscillation = float(np.ptp(logs["swim_state"][last, 3]))
    excursion = float(np.ptp(logs["sim.tip_state"][mask, 1])) if "sim.tip_state" in logs.signals else float("nan")
    strouhal = 1.0 / period * excursion / speed if speed > 0 else float("nan")
    drift = speed - float(window_mean(t, logs["swim_state"][:, 3], start, start + period)) if periods else float("nan")
    return RunSummary(scenario.species, scenario.duration_s, window, mean_thrust,
                      float(window_peak(t, thrust, start, end, 1.0)), float(window_peak(t, thrust, start, end, -1.0)),
                      float(lighthill), speed, float(steady_speed(mean_thrust, params)), percent, rms, amp_error, lag,
                      virtual_mass_from(scenario), wall_time_s, scenario.hydro.thrust_form, scenario.coupling, path,
                      tail_simulated_s, periods, describe_sensor(scenario.load_cell), *sensed_figures, oscillation,
                      excursion, strouhal, "eq. (21)" if scenario.hydro.virtual_mass_kg_m is None else "scenario",
                      drift, scenario.hydro.dh_dt_reading, speed_change_percent=speed_change)


def _collect(swim, context, names=None):
    signals, time_s = {}, None
    raw = swim.raw_layout is not None
    for name, logger in swim.loggers.items():
        if names is not None and not raw and name not in names:
            continue
        log = logger.FindLog(context)
        signals[name] = log.data().T.copy()
        time_s = log.sample_times().copy()
    logs = RunLogs(time_s, signals)
    return signals_from_raw(swim.scenario, logs, swim.raw_layout) if raw else logs


def rig_reaction_from_state(design, time_s, q, v, applied_force_x, base_velocity=None, base_rate=None):
    """The load cell's reading [N] from a discrete plant's state logged at every step:
    the weld's reaction R = dP/dt − F with P the tail's linear momentum in the rig's axes
    (``tail_model.linear_momentum``) and F the applied loads' resultant. The plant moves q
    with the step's new v, so P is formed at each step's middle, P[k+½] = P(½(q[k] +
    q[k+1]), v[k+1]), and differenced across t_k: second order in the step, where the
    plant's own weld reaction is first order (+4 % on the trevally's peaks at 5 ms).

    A free swimmer's rig moves: ``base_velocity`` (K, 2) is joint 1's velocity in rig axes
    and ``base_rate`` (K,) the rig's turn rate, each at the step's middle as v is (the
    plant's v[k+1] with the positions at ½(q[k] + q[k+1])). P is then
    ``tail_model.moving_base_momentum`` and the rate of the world's P in the turning rig's
    axes is dP/dt + r ẑ × P. Returns the times it holds for (all but the first and last
    sample) and R_x."""
    h = np.diff(time_s)
    q_mid, span = 0.5 * (q[1:] + q[:-1]), 0.5 * (h[1:] + h[:-1])
    if base_velocity is None:
        rate = np.diff(linear_momentum(design, q_mid, v[1:])[:, 0]) / span
    else:
        momentum = moving_base_momentum(design, q_mid, v[1:], base_velocity[1:], base_rate[1:])
        turning = 0.25 * (base_rate[1:-1] + base_rate[2:]) * (momentum[1:, 1] + momentum[:-1, 1])  # −(r ẑ × P)_x
        rate = np.diff(momentum[:, 0]) / span - turning
    return time_s[1:-1], rate - applied_force_x[1:-1]


def _swimmer_base_motion(state, scenario):
    """(joint 1's velocity in rig axes (K−1, 2), the rig's turn rate (K−1,)) at the steps'
    middles from the free swimmer's logged base-joint state (K, 2·nb): positions averaged
    over each step, the step's new velocity (as the plant moves them)."""
    nb = state.shape[1] // 2
    q_mid, v = 0.5 * (state[1:, :nb] + state[:-1, :nb]), state[1:, nb:]
    params = swim_params_from(scenario)
    if nb == 1:
        return np.stack([-v[:, 0], np.zeros(len(v))], axis=1), np.zeros(len(v))
    psi, xd, yd, r = q_mid[:, 2], v[:, 0], v[:, 1], v[:, 2]
    u, sway = np.cos(psi) * xd + np.sin(psi) * yd, np.cos(psi) * yd - np.sin(psi) * xd
    return -np.stack(rig_flow((None, None, psi, u, sway, r), params), axis=1), r  # the rig is turned by π


def signals_from_raw(scenario, raw, layout):
    """The standard signals (station and ``sim.*`` names) from the every-step raw log of a
    simulated run: joint angles and rates from the plant state, the load cell by
    ``rig_reaction_from_state`` (on the free swimmer's moving base when the base joint's
    state ``sim.swimmer_state`` is logged, with ``swim_state`` from the loads), the
    hydrodynamic terms from the loads vector."""
    n = len(scenario.tail.link_lengths_m)
    state, loads = raw["sim.state"], raw["sim.hydrodynamics"]
    base = {}
    if "sim.swimmer_state" in raw.signals:
        velocity, rate = _swimmer_base_motion(raw["sim.swimmer_state"], scenario)
        # Padded at the front: the reaction reads the middles of steps 1…K−1 only.
        base = dict(base_velocity=np.vstack([velocity[:1], velocity]), base_rate=np.concatenate([rate[:1], rate]))
    times, thrust = rig_reaction_from_state(tail_design_from(scenario), raw.time_s, state[:, :n], state[:, n:],
                                            loads[:, layout["net_force"]][:, 0], **base)
    keep = slice(1, -1)
    signals = {ports.POSITION_COMMANDED: raw[ports.POSITION_COMMANDED][keep],
               ports.POSITION_MEASURED: state[keep, :n], ports.VELOCITY_MEASURED: state[keep, n:],
               ports.THRUST_MEASURED: thrust[:, None]}
    parts = (("sim.lighthill_thrust", "thrust"), ("sim.tip_state", "tip_state"), ("sim.drag", "drag"),
             ("sim.drag_power", "power"))
    for name, part in parts + ((("swim_state", "swim_state"),) if base else ()):
        signals[name] = loads[keep, layout[part]]
    return RunLogs(times, signals)


def resample(logs, times_s):
    """``logs`` on ``times_s`` (linear interpolation; ends held)."""
    return RunLogs(np.asarray(times_s, dtype=float), {
        name: np.stack([np.interp(times_s, logs.time_s, data[:, j]) for j in range(data.shape[1])], axis=1)
        for name, data in logs.signals.items()})


PERIOD_SIGNALS = (ports.THRUST_MEASURED, "sim.lighthill_thrust", ports.POSITION_MEASURED)
#: The periodic path checks for periodicity every this many periods (see ``run``).
PERIODIC_CHECK_FRACTION = 0.5


def _period_figures(logs, period, end_s):
    """Figures of the period ending at ``end_s`` that a summary reports, with the scale
    each one's change is judged against: the load cell's mean (its own size, at least
    0.1 % of its swing) and peaks (the swing), the Lighthill mean (its size), and the
    joints' mean and RMS angle (the largest RMS)."""
    t, a = logs.time_s, end_s - period
    thrust = logs[ports.THRUST_MEASURED][:, 0]
    mean, peak, trough = window_mean(t, thrust, a, end_s), window_peak(t, thrust, a, end_s, 1.0), \
        window_peak(t, thrust, a, end_s, -1.0)
    swing = max(peak - trough, 1e-12)
    figures, scale = [mean, peak, trough], [max(abs(mean), 1e-3 * swing), swing, swing]
    if "sim.lighthill_thrust" in logs.signals:
        lighthill = window_mean(t, logs["sim.lighthill_thrust"][:, 0], a, end_s)
        figures.append(lighthill)
        scale.append(max(abs(lighthill), 1e-3 * swing))
    q = logs[ports.POSITION_MEASURED]
    rms = np.sqrt(window_mean(t, q**2, a, end_s))
    figures += list(window_mean(t, q, a, end_s)) + list(rms)
    scale += [max(float(rms.max()), 1e-9)] * 2 * q.shape[1]
    return np.array(figures), np.array(scale)


def periodic_extension(logs, period_s, end_s, times_s):
    """Every signal of ``logs`` on ``times_s``: the logged samples up to ``end_s``, then
    the last period [end_s − T, end_s] repeated. The repeats fall between the logged
    samples, so each is read off a cubic spline through that period (and a few samples
    before it): a linear one would bias window means by where the repeats start."""
    from scipy.interpolate import CubicSpline

    t = logs.time_s
    times_s = np.asarray(times_s, dtype=float)
    later = times_s > end_s
    phase_t = end_s - period_s + np.mod(times_s[later] - end_s, period_s)
    recent = t >= end_s - period_s - 4 * np.median(np.diff(t))
    signals = {}
    for name, data in logs.signals.items():
        out = np.empty((times_s.size, data.shape[1]))
        for j in range(data.shape[1]):
            out[~later, j] = np.interp(times_s[~later], t, data[:, j])
        out[later] = CubicSpline(t[recent], data[recent], axis=0)(phase_t)
        signals[name] = out
    return RunLogs(times_s, signals)


def _log_grid(scenario):
    """The sample times of a run's logs: every ``log_period_s`` from 0 to ``duration_s``."""
    count = int(np.floor(scenario.duration_s / scenario.log_period_s + 1e-9)) + 1
    return np.arange(count) * scenario.log_period_s


def commensurate_scenario(scenario):
    """``scenario`` with its plant step shortened to T/M for a single-period drive of
    period T, M = max(⌈T/h⌉, ``min_steps_per_period``) (``SimulatedTail.commensurate_step``),
    else ``scenario`` itself. The summary reports the step that ran (``RunSummary.time_step_s``)."""
    driver = scenario.driver
    if not isinstance(driver, SimulatedTail) or not driver.commensurate_step:
        return scenario
    frequencies = np.unique(np.atleast_1d(getattr(desired_trajectory(scenario), "frequency_hz", 0.0)))
    if frequencies.size != 1 or not frequencies[0] > 0:
        return scenario
    period = 1.0 / float(frequencies[0])
    steps = max(int(np.ceil(period / driver.time_step_s - 1e-9)), int(driver.min_steps_per_period))
    step = period / steps
    if abs(step - driver.time_step_s) <= 1e-12 * driver.time_step_s:
        return scenario
    return dataclasses.replace(scenario, driver=dataclasses.replace(driver, time_step_s=step))


def choose_path(scenario, path="auto"):
    """"periodic" for a simulated tethered tail with a drive of one period, else "full"."""
    if path not in PATHS:
        raise ValueError(f"path = {path!r} is not allowed; choose one of {', '.join(PATHS)}")
    periodic_ok = (not swim_runs_in_loop(scenario)) and np.size(np.unique(
        np.atleast_1d(getattr(desired_trajectory(scenario), "frequency_hz", 0.0)))) == 1
    if path == "periodic" and not periodic_ok:
        raise ValueError("the periodic path needs a simulated, tethered tail with a single-frequency drive; "
                         f"this scenario is {scenario.coupling} with a {type(scenario.driver).__name__} driver")
    if path == "auto":
        return "periodic" if periodic_ok else "full"
    return path


class RunInterrupted(KeyboardInterrupt):
    """Ctrl-C inside ``run``: ``logs`` (a RunLogs, or None if nothing could be read back)
    hold every sample logged up to ``time_s`` of the scenario's ``duration_s``, as the
    loggers recorded them (no swim integration, no derived signals, no summary)."""

    def __init__(self, logs, time_s, duration_s, signal_name="SIGINT"):
        super().__init__(f"interrupted at t = {time_s:g} s of {duration_s:g} s")
        self.logs, self.time_s, self.duration_s = logs, time_s, duration_s
        self.signal_name = signal_name  # the stop signal (SIGINT, SIGTERM, SIGHUP: cli.main)


def _advance_keeping_logs_on_interrupt(simulator, swim, t):
    """``simulator.AdvanceTo(t)``; on Ctrl-C, ``RunInterrupted`` with the logs up to where
    the simulator stopped, so an interrupted run loses nothing it computed."""
    try:
        simulator.AdvanceTo(t)
    except RuntimeError as error:
        if "NaN" not in str(error):
            raise
        raise RunDiverged(f"the run diverged at t = {simulator.get_context().get_time():.3f} s ({error}); nothing "
                          "is summarised (a virtual mass, gain or step outside the model's range)") from None
    except KeyboardInterrupt as stop:
        context = simulator.get_context()
        signals = {name: logger.FindLog(context) for name, logger in swim.loggers.items()}
        # Stopped inside a step, some loggers may hold one sample more than others.
        count = min(log.num_samples() for log in signals.values())
        logs = RunLogs(next(iter(signals.values())).sample_times()[:count].copy(),
                       {name: log.data()[:, :count].T.copy() for name, log in signals.items()})
        try:
            if swim.raw_layout is not None:
                logs = signals_from_raw(swim.scenario, logs, swim.raw_layout)
        except Exception:  # too few samples to derive from (interrupted in the first steps)
            logs = None
        raise RunInterrupted(logs, context.get_time(), swim.scenario.duration_s,
                             getattr(stop, "name", "SIGINT")) from None


def check_run_arguments(scenario, realtime_rate=0.0, chunk_s=1.0, path="auto", periodic_tolerance=1e-4,
                        min_periods=2, window_periods=ANALYSIS_PERIODS, max_joint_speed_rad_s=None):
    """The checks ``fishdrake simulate`` makes, for any caller of ``run``: each argument's
    type and range (TypeError or ValueError naming the argument), the scenario's fields and
    their plausibility (``scenario.validate_scenario``), a window of ``window_periods`` whole
    periods after the ramp (``check_window``; 0 allows any duration, even one inside the
    ramp, and the summary's ``window_periods`` then says how many it averaged) and what the servos and the memory
    hold (``scenario.check_run_limits``, with ``max_joint_speed_rad_s`` in place of the
    XM430's no-load speed when given: ``inf`` runs a drive the servos saturate on). Returns
    the scenario."""
    from fishdrake.scenario import Scenario, check_run_limits, validate_scenario

    if not isinstance(scenario, Scenario):
        raise TypeError(f"run(scenario=...): a fishdrake.scenario.Scenario is expected (e.g. "
                        f"load_scenario(scenario_name='trevally')), not {type(scenario).__name__} {scenario!r:.60}")
    for name, value, low in (("realtime_rate", realtime_rate, 0.0), ("chunk_s", chunk_s, None),
                             ("periodic_tolerance", periodic_tolerance, 0.0)):
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise TypeError(f"run({name}=...): a number is expected, not {type(value).__name__} {value!r:.60}")
        if not np.isfinite(value) or (value < low if low is not None else value <= 0):
            raise ValueError(f"run({name}={value!r}): must be a finite number {'≥ 0' if low is not None else '> 0'}")
    for name, value in (("min_periods", min_periods), ("window_periods", window_periods)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
            raise ValueError(f"run({name}={value!r}): must be a whole number of periods ≥ 0")
    if not isinstance(path, str) or path not in PATHS:
        raise ValueError(f"run(path={path!r}): choose one of {', '.join(PATHS)}")
    validate_scenario(scenario)
    if window_periods:  # 0: any length, even inside the ramp (Drake's 0.0625 s smoke runs)
        check_window(scenario, int(window_periods))
    return check_run_limits(scenario, max_joint_speed_rad_s)


def run(scenario, meshcat=None, progress=False, realtime_rate=0.0, chunk_s=1.0, path="auto",
        periodic_tolerance=1e-4, min_periods=2, window_periods=ANALYSIS_PERIODS, max_joint_speed_rad_s=None):
    """Builds and simulates the swim diagram of ``scenario``; returns a RunResult.

    Checked first as ``fishdrake simulate`` checks a run (``check_run_arguments``): a run
    shorter than the ramp plus ``window_periods`` whole periods is refused (0: any length).
    A run that diverges (a non-finite signal, or an absurd load: ``plausibility.check_run_outcome``)
    raises ``plausibility.RunDiverged`` instead of returning a summary.

    ``path``: "full" simulates the whole ``duration_s``; "periodic" (what "auto" picks
    for a simulated tethered tail) simulates the ramp and then the tail until every
    reported figure of the last period (load-cell mean, max and min, the Lighthill mean,
    the joints' mean and RMS angle) differs from the same figure one period earlier by less
    than ``periodic_tolerance`` of its scale (the thrust's swing, the joints' RMS), checked
    every half period (``PERIODIC_CHECK_FRACTION``), at least ``min_periods`` periods after
    the ramp. Tethered, nothing feeds back into the tail, so
    the rest of the run repeats that period exactly: the logs are extended periodically
    and the swim dynamics integrated over the whole duration from them. The summary says
    which path ran (``path``, ``tail_simulated_s``). Free coupling always runs in full."""
    check_run_arguments(scenario, realtime_rate, chunk_s, path, periodic_tolerance, min_periods, window_periods,
                        max_joint_speed_rad_s)
    scenario = commensurate_scenario(scenario)
    path = choose_path(scenario, path)
    if (meshcat is not None or realtime_rate) and path == "periodic":
        path = "full"  # a live view wants every second of the motion
    period = desired_trajectory(scenario).period_s
    swim = MakeSwimDiagram(scenario, meshcat=meshcat)
    bar = None
    try:
        simulator = Simulator(swim.diagram)
        swim.set_initial_state(simulator.get_mutable_context())
        ApplySimulatorConfig(simulator_config(scenario), simulator)
        simulator.set_target_realtime_rate(realtime_rate)
        simulator.Initialize()
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=round(scenario.duration_s, 3), unit="sim s", leave=False,
                       desc=f"simulating {scenario.species} ({path})")
        start = time.perf_counter()
        context = simulator.get_context()
        grid = _log_grid(scenario)
        notes = []
        settled_text = ""
        fine = None  # the every-step log of a tethered run, for the window means
        if path == "full":
            t = 0.0
            # A step beyond the end: the derived load cell needs the sample after the last.
            end = scenario.duration_s + (scenario.driver.time_step_s if swim.raw_layout is not None else 0.0)
            while t < end - 1e-12:
                t = min(t + chunk_s, end)
                _advance_keeping_logs_on_interrupt(simulator, swim, t)
                if bar is not None:
                    bar.update(round(min(t, scenario.duration_s) - bar.n, 3))
            logs = _collect(swim, context)
            if swim.raw_layout is not None:
                fine = logs
                logs = resample(logs, grid)
            tail_end = scenario.duration_s
        else:
            # Checked every half period: the window [t − T, t] against the one a whole
            # period earlier, so a transient left by the ramp is judged over a full period
            # but the run can stop half a period sooner than on a whole-period cadence.
            step = period * PERIODIC_CHECK_FRACTION
            t = min(scenario.ramp_s + period, scenario.duration_s)
            _advance_keeping_logs_on_interrupt(simulator, swim, t)
            checks = []  # (t, figures of [t − T, t])
            lag = int(round(1.0 / PERIODIC_CHECK_FRACTION))
            settled = False
            while True:
                recent = _collect(swim, context, PERIOD_SIGNALS)
                figures, scale = _period_figures(recent, period, recent.time_s[-1])
                checks.append(figures)
                if len(checks) > lag and t - scenario.ramp_s >= min_periods * period - 1e-9 and \
                        np.all(np.abs(figures - checks[-1 - lag]) <= periodic_tolerance * scale):
                    settled = True
                    break
                if t >= scenario.duration_s - 1e-12:
                    break
                t = min(t + step, scenario.duration_s)
                _advance_keeping_logs_on_interrupt(simulator, swim, t)
                if bar is not None:
                    bar.update(round(t - bar.n, 3))
            logs = _collect(swim, context)
            tail_end = float(logs.time_s[-1])  # the last logged sample: the period to repeat ends there
            fine = logs if swim.raw_layout is not None else None
            if settled:
                logs = periodic_extension(logs, period, tail_end, grid)
            else:  # ran to the end: nothing to repeat
                logs = resample(logs, grid) if swim.raw_layout is not None else logs
                tail_end = scenario.duration_s
                periods_run = (scenario.duration_s - scenario.ramp_s) / period
                notes.append(f"no periodic steady state within tolerance {periodic_tolerance:g} after "
                             f"{periods_run:.0f} periods; ran in full")
        if swim.swim is None:
            logs.signals["swim_state"] = simulate_swim(
                swim_params_from(scenario), logs.time_s, logs[thrust_port(scenario)][:, 0],
                [0, 0, 0, scenario.swim.initial_speed_m_s, 0, 0], logs.time_s)
        logs.signals.update(derived_signals(scenario, logs))
        wall = time.perf_counter() - start
        if bar is not None:
            bar.update(round(scenario.duration_s - bar.n, 3))
            bar.close()
        if path == "periodic":
            settled_text = "yes" if settled else "no"
    finally:
        if bar is not None:
            bar.close()  # also on Ctrl-C: the bar's line is cleared before anything else prints
        swim.close()
    summary = summarize(scenario, logs, wall, path=path, tail_simulated_s=tail_end)
    if fine is not None:
        _means_from_every_step(summary, scenario, fine, period, settled_text == "yes", tail_end)
    if isinstance(scenario.driver, SimulatedTail):
        summary.time_step_s = scenario.driver.time_step_s
    summary.periodic_settled = settled_text
    summary.notes.extend(notes + thrust_form_notes(scenario, logs))
    try:
        check_run_outcome(summary, logs)
    except RunDiverged as error:
        error.logs = logs  # what was computed, for the run folder
        raise
    return RunResult(scenario, logs, summary)


#: The trailing-edge angle [deg] past which a run is flagged as outside the slope terms'
#: range: tan²γ > 32 there, and both eq. (20)'s U²(∂h/∂x)² (∂h/∂x = tan γ) and the Eulerian
#: reading of ∂h/∂t (ẏ − tan γ·ẋ) grow without bound toward 90°.
SLOPE_FORM_LIMIT_DEG = 80.0


def thrust_form_notes(scenario, logs):
    """Notes for a run whose trailing edge turned past ``SLOPE_FORM_LIMIT_DEG`` where the
    chosen thrust model reads the slope tan γ: the thesis form in a flow (free coupling;
    tethered U = 0 and the term vanishes) or the Eulerian reading of ∂h/∂t."""
    if ports.POSITION_MEASURED not in logs.signals:
        return []
    gamma = float(np.degrees(np.abs(np.sum(logs[ports.POSITION_MEASURED], axis=1)).max()))
    hydro = scenario.hydro
    slope_read = (hydro.thrust_form == "thesis" and scenario.coupling == "free") or hydro.dh_dt_reading == "eulerian"
    if gamma <= SLOPE_FORM_LIMIT_DEG or not slope_read or not hydro.enable_thrust:
        return []
    which = "eq. (20)'s slope term U²(∂h/∂x)², ∂h/∂x = tan γ," if hydro.dh_dt_reading != "eulerian" else \
        "the Eulerian ∂h/∂t, ẏ − tan γ·ẋ,"
    return [f"the trailing edge turned to γ = {gamma:.0f}°: {which} grows without bound toward 90° (the model is "
            f"outside its range past {SLOPE_FORM_LIMIT_DEG:g}°); hydro.thrust_form: large_amplitude with "
            "dh_dt_reading: material holds at any angle"]


def _means_from_every_step(summary, scenario, fine, period, repeated, tail_end):
    """The summary's mean load cell and Lighthill mean from the every-step log rather than
    the log grid: the load cell swings by up to 10⁴ times its mean (the links' inertia at
    high frequency, the clamp's kinks), and a grid that is not commensurate with the
    period aliases that swing into the mean. With the step commensurate
    (``commensurate_scenario``) the window holds whole periods of steps. ``repeated``: the
    periodic path's last simulated period stands for the whole window."""
    start, end = (tail_end - period, tail_end) if repeated else summary.window_s
    thrust = window_mean(fine.time_s, fine[ports.THRUST_MEASURED][:, 0], start, end)
    summary.mean_thrust_n = float(thrust)
    summary.speed_from_mean_thrust_m_s = float(steady_speed(thrust, swim_params_from(scenario)))
    if "sim.lighthill_thrust" in fine.signals:
        summary.mean_lighthill_thrust_n = float(window_mean(fine.time_s, fine["sim.lighthill_thrust"][:, 0], start, end))


def derived_signals(scenario, logs):
    """What a report shows that the loop need not compute: the servos' PWM and motor
    current [A] by the Dynamixel law (``fishdrake.servo``) from the logged goal and
    measured state, the goal's rate from the drive. Empty for the rig (it measures them)
    or the "pid" controller."""
    if not isinstance(scenario.driver, SimulatedTail) or scenario.servo.controller != "dynamixel":
        return {}
    trajectory = desired_trajectory(scenario)
    n = trajectory.num_joints
    lead = command_lead_s(scenario)  # the goal rate the servo sees is formed at the goal's own instant
    goal_rate = np.stack([ramped_state(trajectory, scenario.ramp_s, logs.time_s + lead[j])[:, n + j]
                          for j in range(n)], axis=1)
    error = logs[ports.POSITION_COMMANDED] - logs[ports.POSITION_MEASURED]
    omega = logs[ports.VELOCITY_MEASURED]
    params = servo.ServoParams(derivative_time_unit_s=scenario.servo.derivative_time_unit_s)
    pwm = servo.pid_pwm(error, goal_rate - omega, np.zeros_like(error), servo_gains_from(scenario), params)
    current = servo.motor_current(servo.motor_torque(pwm, omega, params), params)
    return {"sim.pwm": pwm, ports.CURRENT_MEASURED: current}


#: The model choices the thesis leaves open that move a free swimmer's speed most: the
#: reactive thrust's form (small-amplitude eq. 20 or Lighthill's large-amplitude 1971 form)
#: × the reading of ∂h/∂t (``hydrodynamics.DH_DT_READINGS``). ``free_model_range`` adds the
#: scenario's own pair with sway and yaw switched (eq. 23–24, which the thesis sets aside:
#: free, the tail's recoil swings the body and takes part of the thrust).
FREE_MODEL_CHOICES = (("thesis", "material"), ("thesis", "eulerian"), ("large_amplitude", "material"),
                      ("large_amplitude", "eulerian"))


@dataclass
class FreeModelRow:
    """One model choice's free run, its virtual mass refitted to Table 5.1's tethered mean."""

    thrust_form: str
    dh_dt_reading: str
    lateral_dynamics: bool  # sway and yaw free (eq. 23–24) or surge only
    virtual_mass_kg_m: float
    fitted_here: bool  # refitted for this row (False: the scenario's own m, for its own choice)
    tethered_mean_thrust_n: float  # the fit's target: the species' measured mean
    thesis_method_speed_m_s: float  # eq. (28) from that tethered mean (the thesis's §5.1 method)
    speed_m_s: float
    speed_oscillation_m_s: float
    strouhal_number: float
    speed_drift_m_s: float


def with_model(scenario, thrust_form, dh_dt_reading, virtual_mass_kg_m=None, lateral_dynamics=None):
    """``scenario`` with the reactive thrust's form and ∂h/∂t reading (and m, and whether
    sway and yaw are free) replaced."""
    hydro = dataclasses.replace(scenario.hydro, thrust_form=thrust_form, dh_dt_reading=dh_dt_reading)
    if virtual_mass_kg_m is not None:
        hydro = dataclasses.replace(hydro, virtual_mass_kg_m=float(virtual_mass_kg_m))
    swim = scenario.swim if lateral_dynamics is None else \
        dataclasses.replace(scenario.swim, lateral_dynamics=bool(lateral_dynamics))
    return dataclasses.replace(scenario, hydro=hydro, swim=swim)


def tethered_mean_thrust(scenario, window_periods=ANALYSIS_PERIODS):
    """The scenario's mean load-cell thrust on the rig (``scenario.tethered_twin``) [N]."""
    return run(tethered_twin(scenario), window_periods=window_periods).summary.mean_thrust_n


def free_model_range(scenario, choices=FREE_MODEL_CHOICES, progress=False, switch_lateral=True,
                     window_periods=ANALYSIS_PERIODS):
    """The free run of ``scenario`` under each (thrust form, ∂h/∂t reading) of ``choices``
    (sway and yaw as the scenario has them) and, with ``switch_lateral``, under its own pair
    with sway and yaw switched; each with the virtual mass refitted
    (``calibration.fit_virtual_mass``, tethered) so that its tethered mean thrust is Table
    5.1's: the tethered datum fixes the thrust at U = 0, not its slope in U, so the spread of
    these speeds is what the thesis leaves open. The scenario's own form and reading keep
    its m (fitted once and shipped); sway and yaw do not touch the tethered fit. Returns
    FreeModelRow's. ``window_periods``: as ``run``'s (each free run's window)."""
    from fishdrake.calibration import fit_virtual_mass

    params = swim_params_from(scenario)
    own = (scenario.hydro.thrust_form, scenario.hydro.dh_dt_reading)
    lateral = scenario.swim.lateral_dynamics
    choices = [(form, reading, lateral) for form, reading in choices]
    if switch_lateral:
        choices.append((*own, not lateral))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(choices), unit="model", leave=False, desc="free swimming under each model choice")
    rows, fits = [], {}
    for form, reading, lateral in choices:
        if (form, reading) not in fits:
            model = with_model(scenario, form, reading)
            if (form, reading) == own and scenario.hydro.virtual_mass_kg_m is not None:
                fits[form, reading] = virtual_mass_from(scenario), False, tethered_mean_thrust(scenario, window_periods)
            else:
                fit = fit_virtual_mass(tethered_twin(model))
                fits[form, reading] = fit["m_kg_m"], True, fit["mean_thrust_n"]
        m, fitted, thrust = fits[form, reading]
        free = run(with_model(scenario, form, reading, m, lateral), window_periods=window_periods).summary
        rows.append(FreeModelRow(form, reading, bool(lateral), m, fitted, thrust, float(steady_speed(thrust, params)),
                                 free.steady_speed_m_s, free.speed_oscillation_m_s, free.strouhal_number,
                                 free.speed_drift_m_s))
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    return rows
