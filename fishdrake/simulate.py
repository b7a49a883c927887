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
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator

from fishdrake import ports, servo
from fishdrake.controllers import ServoPid, servo_torque_from_log
from fishdrake.plausibility import RunDiverged, check_run_outcome
from fishdrake.kinematics import fit_first_harmonic
# The step rule and the simulator configuration live with the driver they read; imported here
# for their callers.
from fishdrake.scenario import SimulatedTail, commensurate_scenario, simulator_config, tethered_twin  # noqa: F401
from fishdrake.station import (MakeSwimDiagram, command_lead_s, desired_trajectory, servo_gains_from,
                               swim_params_from, swim_runs_in_loop, tail_design_from, thrust_port, virtual_mass_from)
from fishdrake.sensors import describe as describe_sensor
from fishdrake.sensors import sense_load_cell
from fishdrake.swim_dynamics import rig_flow, simulate_swim, steady_speed
from fishdrake.tail_model import linear_momentum, moving_base_momentum
from fishdrake.trajectory_source import ramped_state
from fishdrake.tail_design import BODY_LENGTH_M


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
        from fishdrake.atomic_io import open_atomic

        with open_atomic(path, newline="") as f:  # the old file or the new one, whole
            writer = csv.writer(f)
            writer.writerow(header)
            writer.writerows(np.round(table, 9).tolist())


_PER_JOINT = {ports.POSITION_COMMANDED: "goal_rad", ports.POSITION_MEASURED: "position_rad",
              ports.VELOCITY_MEASURED: "velocity_rad_s", ports.CURRENT_MEASURED: "current_a", "sim.pwm": "pwm_units",
              "sim.servo_integral": "error_integral_rad_s", "energy.electrical": "electrical_power_w",
              "energy.copper": "copper_loss_w", "energy.friction": "friction_loss_w", "energy.standby": "standby_power_w",
              "energy.mechanical": "mechanical_power_w", "energy.water": "power_into_water_w"}
_FIXED = {ports.THRUST_MEASURED: ["thrust_measured_n"], "sim.lighthill_thrust": ["lighthill_thrust_n"],
          "sim.tip_state": ["tip_x_m", "tip_y_m", "tip_vx_m_s", "tip_vy_m_s"], "sim.drag_power": ["drag_power_w"],
          "swim_state": ["swim_x_m", "swim_y_m", "heading_psi_rad", "surge_u_m_s", "sway_v_m_s", "yaw_rate_r_rad_s"],
          "energy.base": ["base_power_into_water_w"]}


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
    """A run's figures in the thesis's terms (Table 5.1): the load cell's mean, max and min thrust,
    the Lighthill mean, the steady and eq. (28) speeds, the joints' tracking errors, and the
    notes; SI in the fields, thesis units where the name says so."""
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
    virtual_mass_source: str = ""  # "scenario" (set) or the calibration: "joint fit", "per-species fit", "eq. (21)"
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
    # How the plant ran the servos' PD law (``driver.servo_pd``: "damping" or "sap"; "" when
    # it does not run it) and the largest |τ| the law asked for over any step [N·m] (above
    # the effort limit: the clamp was reached, which "damping" does not model, so ``run``
    # redid the run with "sap").
    servo_pd: str = ""
    servo_torque_peak_nm: float = float("nan")
    servo_pd_reason: str = ""  # why the run fell back to "sap" ("" when it did not)
    # Which speed ``steady_speed_m_s`` is: the period mean at t = duration_s from rest (a
    # free swimmer's settles on a ~14 s time scale). The settled speed, when asked for
    # (``steady_state.settle_free_speed``; ``fishdrake simulate --settled``), beside it.
    speed_basis: str = ""
    settled_speed_m_s: float = float("nan")
    settled_speed_residual_percent: float = float("nan")
    # The run's energy account over the window (``energy.energy_account``): flat, named with
    # units; empty when the plant does not run the Dynamixel law or on the rig.
    energy: dict = field(default_factory=dict)

    @property
    def speed_body_lengths_s(self):
        return self.steady_speed_m_s / BODY_LENGTH_M


@dataclass
class RunResult:
    """What ``run`` returns: the scenario as run, its logs and its summary."""
    scenario: object
    logs: RunLogs
    summary: RunSummary


PATHS = ("auto", "full", "periodic", "steady")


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
                      excursion, strouhal, virtual_mass_source(scenario),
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
    integral = servo_error_integral(scenario, raw[ports.POSITION_COMMANDED], state[:, :n])
    if integral is not None:
        signals["sim.servo_integral"] = integral[keep]
    from fishdrake.energy import energy_signals_from_raw

    signals.update(energy_signals_from_raw(scenario, raw, layout, base))
    return RunLogs(times, signals)


def servo_error_integral(scenario, goals, q):
    """The servos' ∫e dt [rad·s] (K, N) at each step of an every-step log of the goals and
    joint angles from t = 0 (``ServoPid.integral_from_log``, the loop's own rule), or None
    when the scenario's Dynamixel servos have no I gain (or it runs Drake's "pid")."""
    if scenario.servo.controller != "dynamixel" or not any(scenario.servo.i_gains or ()):
        return None
    from fishdrake.station import servo_pid_from

    controller = servo_pid_from(scenario)
    return controller.integral_from_log(goals, q) if controller.has_integral else None


def resample(logs, times_s):
    """``logs`` on ``times_s`` (linear interpolation; ends held)."""
    return RunLogs(np.asarray(times_s, dtype=float), {
        name: np.stack([np.interp(times_s, logs.time_s, data[:, j]) for j in range(data.shape[1])], axis=1)
        for name, data in logs.signals.items()})


#: Periods the steady path simulates on the orbit after its search, untouched by a kick:
#: the summary's period (``run``).
STEADY_SUMMARY_PERIODS = 1
#: The periodic path checks for periodicity every this many periods (see ``run``).
PERIODIC_CHECK_FRACTION = 0.5
#: The periodic path's default tolerance on the state's relative change over a period: the
#: trevally's state repeats to 7e-7 1.5 periods after the ramp and to round-off (1e-13) one
#: period later; a state within 1e-6 moves the summary's figures by about as much of their
#: swing (tests/test_convergence.py holds them to the full run's).
PERIODIC_TOLERANCE = 1e-6


def periodic_state(swim, context):
    """The blocks of a simulated tail's state that must repeat for its motion to repeat:
    the plant's q and v, the servo's integral ∫e when the loop keeps one, and any
    continuous state (Drake's ``PidController``). The drive's own holds repeat by
    construction after the ramp; the loads' one-step delay holds a plant state."""
    parts = swim.station_parts
    plant = parts.plant
    x = plant.GetPositionsAndVelocities(plant.GetMyContextFromRoot(context))
    half = plant.num_positions()
    blocks = [x[:half], x[half:]]
    controller = parts.controller
    if isinstance(controller, ServoPid) and controller.needs_control_port() and controller.has_integral:
        blocks.append(controller.GetMyContextFromRoot(context).get_discrete_state(0).get_value().copy())
    continuous = context.get_continuous_state_vector().CopyToVector()
    if continuous.size:
        blocks.append(continuous)
    return blocks


def periodic_state_change(checks, lag):
    """The largest change of any ``periodic_state`` block from ``checks[0]`` (a period
    ago) to ``checks[-1]`` (now), relative to that block's largest magnitude over the
    checks: 0 for a motion that repeats exactly."""
    worst = 0.0
    for b in range(len(checks[-1])):
        scale = max(float(np.abs(c[b]).max()) for c in checks if c[b].size)
        change = float(np.abs(checks[-1][b] - checks[-1 - lag][b]).max()) if checks[-1][b].size else 0.0
        worst = max(worst, change / scale if scale > 0 else (np.inf if change > 0 else 0.0))
    return worst


def periodic_extension(logs, period_s, end_s, times_s, drifting=None):
    """Every signal of ``logs`` on ``times_s``: the logged samples up to ``end_s``, then
    the last period [end_s − T, end_s] repeated. The repeats fall between the logged
    samples, so each is read off a cubic spline through that period (and a few samples
    before it): a linear one would bias window means by where the repeats start.
    ``drifting``: {signal: columns} that advance by the same amount every period (a free
    swimmer's x on its orbit): each repeat adds that period's change once more."""
    from scipy.interpolate import CubicSpline

    t = logs.time_s
    times_s = np.asarray(times_s, dtype=float)
    later = times_s > end_s
    phase_t = end_s - period_s + np.mod(times_s[later] - end_s, period_s)
    recent = t >= end_s - period_s - 4 * np.median(np.diff(t))
    # Every signal's columns side by side: one spline for all (each column its own, as apart).
    names = list(logs.signals)
    widths = [logs.signals[name].shape[1] for name in names]
    table = np.concatenate([logs.signals[name] for name in names], axis=1)
    out = np.empty((times_s.size, table.shape[1]))
    for j in range(table.shape[1]):
        out[~later, j] = np.interp(times_s[~later], t, table[:, j])
    out[later] = CubicSpline(t[recent], table[recent], axis=0)(phase_t)
    bounds = np.cumsum([0] + widths)
    repeats = np.rint((times_s[later] - phase_t) / period_s)
    for name, columns in (drifting or {}).items():
        if name not in logs.signals:
            continue
        for c in np.atleast_1d(columns):
            column = bounds[names.index(name)] + int(c)
            change = np.interp(end_s, t, table[:, column]) - np.interp(end_s - period_s, t, table[:, column])
            out[later, column] += repeats * change
    return RunLogs(times_s, {name: out[:, bounds[i]:bounds[i + 1]].copy() for i, name in enumerate(names)})


def _log_grid(scenario):
    """The sample times of a run's logs: every ``log_period_s`` from 0 to ``duration_s``."""
    count = int(np.floor(scenario.duration_s / scenario.log_period_s + 1e-9)) + 1
    return np.arange(count) * scenario.log_period_s


def choose_path(scenario, path="auto"):
    """"periodic" for a simulated tethered tail with a drive of one period, else "full";
    "steady" only where asked, for a simulated surge-only free swimmer with a drive of one
    period (``steady_state.check_settle_scenario``)."""
    if path not in PATHS:
        raise ValueError(f"path = {path!r} is not allowed; choose one of {', '.join(PATHS)}")
    if path == "steady":
        from fishdrake.steady_state import check_settle_scenario

        try:
            check_settle_scenario(scenario)
        except ValueError as error:
            raise ValueError(f"run(path='steady'): {error}") from None
        return path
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
        periodic_tolerance=PERIODIC_TOLERANCE, min_periods=1, window_periods=ANALYSIS_PERIODS,
        max_joint_speed_rad_s=None):
    """Builds and simulates the swim diagram of ``scenario``; returns a RunResult.

    The servos' PD law runs as the scenario's ``driver.servo_pd`` says ("damping" by
    default: exact below the effort clamp). Every step's |τ| of the law is checked from
    the every-step log (``servo_torque_peak``); a "damping" run whose servo reached the
    clamp is redone with "sap" (the solver's clamped PD), and the summary says which ran
    (``servo_pd``, ``servo_torque_peak_nm``, ``servo_pd_reason``).

    Checked first as ``fishdrake simulate`` checks a run (``check_run_arguments``): a run
    shorter than the ramp plus ``window_periods`` whole periods is refused (0: any length).
    A run that diverges (a non-finite signal, or an absurd load: ``plausibility.check_run_outcome``)
    raises ``plausibility.RunDiverged`` instead of returning a summary.

    ``path``: "full" simulates the whole ``duration_s``; "periodic" (what "auto" picks
    for a simulated tethered tail) simulates the ramp and then the tail until its state
    repeats over one period: every block of ``periodic_state`` (the plant's q and v, the
    servo's integral) differs from its value one period (a whole number of steps) earlier
    by less than ``periodic_tolerance`` of the block's largest magnitude
    (``periodic_state_change``), checked every half period (``PERIODIC_CHECK_FRACTION``),
    at least ``min_periods`` periods after the ramp. A step that is not a whole fraction of
    the period (``driver.commensurate_step: false``) never repeats: such a run is simulated
    in full and says so. Tethered, nothing feeds back into the tail, so
    the rest of the run repeats that period exactly: the logs are extended periodically
    and the swim dynamics integrated over the whole duration from them. The summary says
    which path ran (``path``, ``tail_simulated_s``). "auto" runs free coupling in full.
    "steady" (asked for, a simulated surge-only free swimmer: ``steady_state``) finds the
    swimmer's periodic orbit instead of waiting for it: the ramp, ``steady_state.SETTLE_PERIODS``
    periods, the secant trials of ``steady_state.find_orbit`` (the body's speed set to each
    guess at a period boundary) and ``STEADY_SUMMARY_PERIODS`` untouched period on the
    orbit, which is repeated to ``duration_s`` (the body's x advancing by its displacement
    each period) as the periodic path repeats its last period; where ``duration_s`` would
    put the summary's window over the search's trials, the run reports to the end of a
    window on the orbit instead (a note says so). The summary's speed is then
    the settled one (``speed_basis``; ``settled_speed_m_s`` and its residual beside it)."""
    check_run_arguments(scenario, realtime_rate, chunk_s, path, periodic_tolerance, min_periods, window_periods,
                        max_joint_speed_rad_s)
    options = dict(meshcat=meshcat, progress=progress, realtime_rate=realtime_rate, chunk_s=chunk_s, path=path,
                   periodic_tolerance=periodic_tolerance, min_periods=min_periods)
    result = _run(scenario, **options)
    summary = result.summary
    limit = tail_design_from(scenario).effort_limit_nm
    if summary.servo_pd == "damping" and not summary.servo_torque_peak_nm <= limit:
        peak, first_wall = summary.servo_torque_peak_nm, summary.wall_time_s
        sap = dataclasses.replace(scenario, driver=dataclasses.replace(scenario.driver, servo_pd="sap"))
        result = _run(sap, **options)
        result.summary.wall_time_s += first_wall
        result.summary.servo_pd_reason = (
            f"the servo law asked for {peak:.3f} N·m, beyond the {limit:g} N·m effort clamp, so the run was redone "
            "with driver.servo_pd: sap (the solver's clamped PD) in place of the damping formulation, exact only "
            "below the clamp")
    return result


def servo_torque_peak(swim, context):
    """The largest |τ| [N·m] the servos' law (PD and I, before the clamp) asked for over
    any step of a simulated run so far (``controllers.servo_torque_from_log`` on the
    every-step log), or NaN when the plant does not run the law or the log is not kept."""
    parts, scenario = swim.station_parts, swim.scenario
    if not parts.servo_pd or swim.raw_layout is None:
        return float("nan")
    n = len(scenario.tail.link_lengths_m)
    goals = swim.loggers[ports.POSITION_COMMANDED].FindLog(context).data().T
    state = swim.loggers["sim.state"].FindLog(context).data().T
    count = min(len(goals), len(state))
    if count < 2:
        return float("nan")
    goals, q, v = goals[:count], state[:count, :n], state[:count, n:]
    controller, driver = parts.controller, scenario.driver
    integral = controller.integral_torque_from_log(goals, q) if controller.needs_control_port() else None
    torque = servo_torque_from_log(goals, q, v, controller.plant_pd_gains(), driver.time_step_s, driver.servo_scheme,
                                   driver.goal_rate, integral)
    return float(np.abs(torque).max())


def _run(scenario, meshcat=None, progress=False, realtime_rate=0.0, chunk_s=1.0, path="auto",
         periodic_tolerance=PERIODIC_TOLERANCE, min_periods=1):
    scenario, path = _run_path(scenario, path, live=meshcat is not None or bool(realtime_rate))
    period = desired_trajectory(scenario).period_s
    if path == "steady":
        from fishdrake.steady_state import search_end_s

        end_s = max(search_end_s(scenario, extra_periods=STEADY_SUMMARY_PERIODS), scenario.duration_s + period)
        swim = MakeSwimDiagram(scenario, meshcat=meshcat, end_s=end_s)
    else:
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
        advance = _Advance(simulator, swim, bar, scenario.duration_s)
        if path == "full":
            ran = _simulate_full(scenario, swim, advance, chunk_s)
        elif path == "steady":
            ran = _simulate_steady(scenario, swim, simulator, advance, period)
        else:
            ran = _simulate_periodic(scenario, swim, advance, period, periodic_tolerance, min_periods)
        scenario, logs = ran.scenario, ran.logs
        if swim.swim is None:
            logs.signals["swim_state"] = simulate_swim(
                swim_params_from(scenario), logs.time_s, logs[thrust_port(scenario)][:, 0],
                [0, 0, 0, scenario.swim.initial_speed_m_s, 0, 0], logs.time_s)
        logs.signals.update(derived_signals(scenario, logs))
        wall = time.perf_counter() - start
        if bar is not None:
            bar.update(round(scenario.duration_s - bar.n, 3))
            bar.close()
        torque_peak = servo_torque_peak(swim, simulator.get_context())
    finally:
        if bar is not None:
            bar.close()  # also on Ctrl-C: the bar's line is cleared before anything else prints
        swim.close()
    summary = _run_summary(scenario, ran, swim, wall, path, period, torque_peak)
    try:
        check_run_outcome(summary, logs)
    except RunDiverged as error:
        error.logs = logs  # what was computed, for the run folder
        raise
    return RunResult(scenario, logs, summary)


def _run_path(scenario, path, live):
    """(the scenario at its commensurate step, the path that runs it): a live view (meshcat
    or a real-time rate) runs the full path instead of the periodic one, and is refused on
    the steady path, which sets the body's speed between its trials."""
    scenario = commensurate_scenario(scenario)
    path = choose_path(scenario, path)
    if live and path == "periodic":
        path = "full"  # a live view wants every second of the motion
    if live and path == "steady":
        raise ValueError("run(path='steady') sets the body's speed between its trials: a live view (meshcat, "
                         "realtime_rate) needs path='full'")
    return scenario, path


class _Advance:
    """Advances the run's simulator to a time, keeping the logs on Ctrl-C, and moves the
    progress bar (if any) along."""

    def __init__(self, simulator, swim, bar, duration_s):
        self.simulator, self.swim, self.bar, self.duration_s = simulator, swim, bar, duration_s

    def __call__(self, t, show=True):
        _advance_keeping_logs_on_interrupt(self.simulator, self.swim, t)
        if show and self.bar is not None:
            self.bar.update(round(min(t, self.duration_s) - self.bar.n, 3))


@dataclass
class _Simulated:
    """What one of ``run``'s paths simulated: the logs on the scenario's grid, the every-step
    log where the window means read it (``fine``), where the simulated part ended
    (``tail_end``), the scenario as run (the steady path may lengthen it), notes, whether a
    periodic or steady run settled ("yes"/"no"/""), and the steady search (``steady``)."""

    scenario: object
    logs: object
    fine: object = None
    tail_end: float = 0.0
    notes: list = field(default_factory=list)
    settled_text: str = ""
    steady: object = None


def _simulate_full(scenario, swim, advance, chunk_s):
    """The whole duration, in chunks of ``chunk_s``."""
    t = 0.0
    # A step beyond the end: the derived load cell needs the sample after the last.
    end = scenario.duration_s + (scenario.driver.time_step_s if swim.raw_layout is not None else 0.0)
    while t < end - 1e-12:
        t = min(t + chunk_s, end)
        advance(t)
    logs = _collect(swim, advance.simulator.get_context())
    fine = None
    if swim.raw_layout is not None:
        fine, logs = logs, resample(logs, _log_grid(scenario))
    return _Simulated(scenario, logs, fine, scenario.duration_s)


def _simulate_steady(scenario, swim, simulator, advance, period):
    """The secant search on the surge speed, then one untouched period on the orbit: the
    summary's, repeated to the end (x advancing by the orbit's displacement)."""
    from fishdrake.steady_state import find_orbit

    steady = find_orbit(swim, simulator, extra_periods=STEADY_SUMMARY_PERIODS,
                        advance=lambda t: advance(t, show=False))
    logs = _collect(swim, simulator.get_context())
    tail_end = float(logs.time_s[-1])
    fine = logs
    notes = []
    # The summary's window must lie on the orbit: at least its last simulated period
    # and the repeats after it, never the search's kicked trials.
    needed = tail_end + (ANALYSIS_PERIODS - STEADY_SUMMARY_PERIODS) * period
    if needed > scenario.duration_s + 1e-9:
        notes.append(f"the steady path simulated {tail_end:.2f} s to find the orbit; its {ANALYSIS_PERIODS}-"
                     f"period window on the orbit ends at {needed:.2f} s, beyond duration_s = "
                     f"{scenario.duration_s:g} s: the run reports to {needed:.2f} s")
        scenario = dataclasses.replace(scenario, duration_s=needed)
    logs = periodic_extension(logs, period, tail_end, _log_grid(scenario), drifting={"swim_state": [0]})
    notes.append(f"steady path: the body's speed was set to the secant's guesses at "
                 f"{', '.join(f'{t:.2f}' for t in steady.kick_times_s)} s ({steady.iterations} trials); "
                 f"the orbit's period from {tail_end - period:.2f} s repeated to the end")
    return _Simulated(scenario, logs, fine, tail_end, notes, "yes" if steady.converged else "no", steady)


def _simulate_periodic(scenario, swim, advance, period, periodic_tolerance, min_periods):
    """Until the plant state repeats over one period (checked every half period, on whole
    plant steps: the state now against the state one period earlier; no log is read until
    the motion repeats), then that period repeated to the end; in full if it never does."""
    h = scenario.driver.time_step_s
    per_period = max(int(round(period / h)), 1)
    per_check = max(int(round(per_period * PERIODIC_CHECK_FRACTION)), 1)
    lag = int(round(per_period / per_check))
    last_step = int(np.floor(scenario.duration_s / h + 1e-9))
    k = min(int(np.ceil(scenario.ramp_s / h - 1e-9)), last_step)
    context = advance.simulator.get_context()
    advance(k * h, show=False)
    checks = [periodic_state(swim, context)]
    settled = False
    while k < last_step:
        k = min(k + per_check, last_step)
        advance(k * h)
        checks.append(periodic_state(swim, context))
        if len(checks) > lag and k * h - scenario.ramp_s >= min_periods * period - 1e-9 and \
                periodic_state_change(checks[-1 - lag:], lag) < periodic_tolerance:
            settled = True
            break
    logs = _collect(swim, context)
    tail_end = float(logs.time_s[-1])  # the last logged sample: the period to repeat ends there
    fine = logs if swim.raw_layout is not None else None
    grid = _log_grid(scenario)
    notes = []
    if settled:
        logs = periodic_extension(logs, period, tail_end, grid)
    else:  # ran to the end: nothing to repeat
        logs = resample(logs, grid) if swim.raw_layout is not None else logs
        tail_end = scenario.duration_s
        periods_run = (scenario.duration_s - scenario.ramp_s) / period
        notes.append(f"no periodic steady state within tolerance {periodic_tolerance:g} after "
                     f"{periods_run:.0f} periods; ran in full")
    return _Simulated(scenario, logs, fine, tail_end, notes, "yes" if settled else "no")


def _run_summary(scenario, ran, swim, wall, path, period, torque_peak):
    """The run's ``RunSummary``: the Table 5.1 figures, the every-step window means and energy
    where the every-step log is kept, the step, the servo-PD formulation, and which speed it
    reports (``speed_basis``), with the path's notes."""
    logs, steady = ran.logs, ran.steady
    summary = summarize(scenario, logs, wall, path=path, tail_simulated_s=ran.tail_end)
    if ran.fine is not None:
        repeated = ran.settled_text == "yes" or path == "steady"  # the last simulated period stands for the window
        _means_from_every_step(summary, scenario, ran.fine, period, repeated, ran.tail_end)
        summary.energy = energy_from_every_step(summary, scenario, ran.fine, period, repeated, ran.tail_end)
    if isinstance(scenario.driver, SimulatedTail):
        summary.time_step_s = scenario.driver.time_step_s
    summary.periodic_settled = ran.settled_text
    summary.servo_pd, summary.servo_torque_peak_nm = swim.station_parts.servo_pd or "", torque_peak
    summary.speed_basis = (f"the period mean at t = {scenario.duration_s:g} s from rest, not the settled speed"
                           if scenario.coupling == "free" else
                           f"the swim dynamics at t = {scenario.duration_s:g} s from rest, fed the load cell")
    notes = list(ran.notes)
    if steady is not None:
        summary.speed_basis = ("the settled speed: the period mean on the swimmer's periodic orbit, found by the "
                               "steady path (steady_state.find_orbit)")
        summary.settled_speed_m_s, summary.settled_speed_residual_percent = steady.speed_m_s, steady.residual_percent
        if not steady.converged:
            notes.append(f"the steady path did not converge in {steady.iterations} trials: the estimated distance to "
                         f"the orbit is {steady.residual_percent:.3g} % of the speed")
    summary.notes.extend(notes + thrust_form_notes(scenario, logs))
    return summary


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


def energy_from_every_step(summary, scenario, fine, period, repeated, tail_end):
    """The summary's energy account (``energy.energy_account``) over its window of the
    every-step log (``repeated``: the periodic path's last simulated period)."""
    from fishdrake.energy import energy_account

    start, end = (tail_end - period, tail_end) if repeated else summary.window_s
    return energy_account(scenario, fine, start, end, summary.mean_thrust_n, summary.steady_speed_m_s)


def derived_signals(scenario, logs):
    """What a report shows that the loop need not compute: the servos' PWM and motor
    current [A] by the Dynamixel law (``fishdrake.servo``) from the logged goal and
    measured state, the goal's rate from the drive, and the I term from the logged ∫e
    (``sim.servo_integral``, kept from the every-step log by ``signals_from_raw``). Empty for the rig (it measures them)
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
    # The I term from the every-step log's ∫e (``sim.servo_integral``), absent without one.
    integral = logs["sim.servo_integral"] if "sim.servo_integral" in logs.signals else np.zeros_like(error)
    pwm = servo.pid_pwm(error, goal_rate - omega, integral, servo_gains_from(scenario), params)
    current = servo.motor_current(servo.motor_torque(pwm, omega, params), params, omega)
    return {"sim.pwm": pwm, ports.CURRENT_MEASURED: current}


def virtual_mass_source(scenario):
    """Where a run's m comes from: "scenario" (set), or its calibration ("joint fit",
    "per-species fit", "eq. (21)")."""
    if scenario.hydro.virtual_mass_kg_m is not None:
        return "scenario"
    return {"joint": "joint fit", "per_species": "per-species fit", "eq21": "eq. (21)"}[scenario.hydro.calibration]


def tethered_mean_thrust(scenario, window_periods=ANALYSIS_PERIODS):
    """The scenario's mean load-cell thrust on the rig (``scenario.tethered_twin``) [N]."""
    return run(tethered_twin(scenario), window_periods=window_periods).summary.mean_thrust_n
