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
import time
from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator, SimulatorConfig

from fishdrake import ports
from fishdrake.kinematics import fit_first_harmonic
from fishdrake.species import get_species
from fishdrake.station import MakeSwimDiagram, desired_trajectory, virtual_mass_from
from fishdrake.swim_dynamics import SwimParams, steady_speed
from fishdrake.tail_design import BODY_LENGTH_M


def simulator_config(scenario):
    """Fixed-step second-order integration of the continuous swim state, one step per
    plant step; the plant and servo are discrete at the same period."""
    dt = scenario.driver.time_step_s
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
        """One row per sample; columns named ``signal[i]``."""
        header, columns = ["time_s"], [self.time_s[:, None]]
        for name, data in self.signals.items():
            header += [f"{name}[{i}]" for i in range(data.shape[1])]
            columns.append(data)
        table = np.concatenate(columns, axis=1)
        with open(path, "w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(header)
            writer.writerows(np.round(table, 9).tolist())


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

    @property
    def speed_body_lengths_s(self):
        return self.steady_speed_m_s / BODY_LENGTH_M


@dataclass
class RunResult:
    scenario: object
    logs: RunLogs
    summary: RunSummary


def _window(time_s, period_s, periods, duration_s):
    start = max(duration_s - periods * period_s, 0.0)
    return time_s >= start - 1e-9, (start, duration_s)


def summarize(scenario, logs, wall_time_s=float("nan"), analysis_periods=5):
    trajectory = desired_trajectory(scenario)
    period = trajectory.period_s
    t = logs.time_s
    mask, window = _window(t, period, analysis_periods, scenario.duration_s)
    thrust = logs[ports.THRUST_MEASURED][mask, 0]
    lighthill = logs["sim.lighthill_thrust"][mask, 0] if "sim.lighthill_thrust" in logs.signals else np.full(1, np.nan)
    last_period = t >= scenario.duration_s - period - 1e-9
    speed = float(np.mean(logs["swim_state"][last_period, 3]))
    commanded = logs[ports.POSITION_COMMANDED][mask]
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
    s = scenario.swim
    params = SwimParams(body_mass_kg=s.body_mass_kg, drag_coefficient=s.drag_coefficient,
                        reference_area_m2=s.reference_area_m2, water_density_kg_m3=scenario.hydro.water_density_kg_m3)
    return RunSummary(scenario.species, scenario.duration_s, window, float(thrust.mean()), float(thrust.max()),
                      float(thrust.min()), float(lighthill.mean()), speed,
                      float(steady_speed(thrust.mean(), params)), percent, rms, amp_error, lag,
                      virtual_mass_from(scenario),
                      wall_time_s, scenario.hydro.thrust_form, scenario.coupling)


def run(scenario, meshcat=None, progress=False, realtime_rate=0.0, chunk_s=1.0):
    """Builds and simulates the swim diagram of ``scenario``; returns a RunResult."""
    swim = MakeSwimDiagram(scenario, meshcat=meshcat)
    simulator = Simulator(swim.diagram)
    ApplySimulatorConfig(simulator_config(scenario), simulator)
    simulator.set_target_realtime_rate(realtime_rate)
    simulator.Initialize()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=round(scenario.duration_s, 3), unit="sim s", leave=False,
                   desc=f"simulating {scenario.species}")
    start = time.perf_counter()
    t = 0.0
    while t < scenario.duration_s - 1e-12:
        t = min(t + chunk_s, scenario.duration_s)
        simulator.AdvanceTo(t)
        if bar is not None:
            bar.update(round(t - bar.n, 3))
    wall = time.perf_counter() - start
    if bar is not None:
        bar.close()
    context = simulator.get_context()
    signals, time_s = {}, None
    for name, logger in swim.loggers.items():
        log = logger.FindLog(context)
        signals[name] = log.data().T.copy()
        time_s = log.sample_times().copy()
    logs = RunLogs(time_s, signals)
    return RunResult(scenario, logs, summarize(scenario, logs, wall))


def calibrate_virtual_mass(results):
    """Per species, the virtual mass that reproduces the thesis's measured mean thrust,
    and the one value that fits all of them best (least squares in relative error).

    Tethered, the Lighthill term is proportional to m (the tail's motion is imposed by
    the servos), while drag and inertia are not: T_cell(m) = m·t_L + D with
    t_L = T_L/m and D = T_cell − T_L taken from each run. Returns
    ({species: m}, m_best) [kg/m]; a species whose drag alone exceeds its measured
    thrust gets m = 0."""
    per_species, num, den = {}, 0.0, 0.0
    for result in results:
        s = result.summary
        measured = get_species(s.species).reference.mean_thrust_mN * 1e-3
        t_unit = s.mean_lighthill_thrust_n / s.virtual_mass_kg_m
        rest = s.mean_thrust_n - s.mean_lighthill_thrust_n
        per_species[s.species] = max((measured - rest) / t_unit, 0.0)
        num += t_unit * (measured - rest) / measured**2
        den += t_unit**2 / measured**2
    return per_species, max(num / den, 0.0)
