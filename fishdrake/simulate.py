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

from fishdrake import ports
from fishdrake.kinematics import fit_first_harmonic
from fishdrake.species import get_species
from fishdrake.station import MakeSwimDiagram, desired_trajectory, swim_params_from, virtual_mass_from
from fishdrake.swim_dynamics import steady_speed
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
    params = swim_params_from(scenario)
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


def _with_virtual_mass(scenario, virtual_mass, duration_s=None):
    return dataclasses.replace(
        scenario, hydro=dataclasses.replace(scenario.hydro, virtual_mass_kg_m=float(virtual_mass)),
        duration_s=scenario.duration_s if duration_s is None else duration_s)


def _linearization(summary):
    """(t_L, D) of T_cell ≈ m·t_L + D around the run's m: the Lighthill term is ∝ m, the
    rest (drag, inertia) is taken as it was in that run."""
    t_unit = summary.mean_lighthill_thrust_n / summary.virtual_mass_kg_m
    return t_unit, summary.mean_thrust_n - summary.mean_lighthill_thrust_n


def _measured_thrust(species):
    return get_species(species).reference.mean_thrust_mN * 1e-3


@dataclass
class Calibration:
    per_species: dict  # species → m reproducing its measured mean thrust [kg/m]
    best: float  # the one m with the least squared relative error over all species [kg/m]
    best_results: list  # runs of every species at ``best``
    runs: int  # simulations it took


def calibrate_virtual_mass(scenarios, iterations=4, tolerance=0.005, progress=None):
    """The virtual mass that reproduces the thesis's measured mean thrust, per species,
    and the one value that fits all of them best (least squares in relative error).

    Tethered, the Lighthill term is ∝ m while drag and the links' inertial reactions are
    not — but the thrust loads the servos, so the tail's motion, and with it the rest,
    shifts with m. Each iteration therefore re-linearizes T_cell(m) ≈ m·t_L + D from a
    run at the current m and solves again, until m moves by less than ``tolerance``
    (relative). A species whose drag alone exceeds its measured thrust gets m = 0.
    Runs are shortened to the ramp plus eight drive periods: tethered, the thrust does
    not depend on the swim speed."""
    runs = 0

    def simulate(scenario, m):
        nonlocal runs
        runs += 1
        period = desired_trajectory(scenario).period_s
        result = run(_with_virtual_mass(scenario, m, min(scenario.duration_s, scenario.ramp_s + 8 * period)))
        if progress is not None:
            progress.update(1)
        return result

    per_species = {}
    for scenario in scenarios:
        m = virtual_mass_from(scenario)
        target = _measured_thrust(scenario.species)
        for _ in range(iterations):
            t_unit, rest = _linearization(simulate(scenario, m).summary)
            m_new = max((target - rest) / t_unit, 0.0)
            converged = abs(m_new - m) <= tolerance * max(m, 1e-9)
            m = m_new
            if converged or m == 0.0:
                break
        per_species[scenario.species] = m

    best = float(np.median(list(per_species.values())))
    for _ in range(iterations):
        results = [simulate(scenario, best) for scenario in scenarios]
        num = den = 0.0
        for result in results:
            t_unit, rest = _linearization(result.summary)
            target = _measured_thrust(result.summary.species)
            num += t_unit * (target - rest) / target**2
            den += t_unit**2 / target**2
        m_new = max(num / den, 0.0)
        converged = abs(m_new - best) <= tolerance * max(best, 1e-9)
        best = m_new
        if converged:
            break
    best_results = [simulate(scenario, best) for scenario in scenarios]
    return Calibration(per_species, best, best_results, runs)
