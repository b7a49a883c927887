"""Semi-empirical analysis of a rig run, thesis §5.1: from the measured tip motion and
the load cell to thrust and forward speed.

The thesis's method: the tail tip's lateral position is measured (the laser, §4.2),
differentiated in time to the tip velocity ∂h/∂t|_{x=L}, and put into Lighthill's
eq. (20) to give a mean thrust; it is compared with the load cell's mean thrust, and each
mean thrust is turned into a forward speed through the swim dynamics eq. (22)–(28)
("numerically integrated", §5.1). This module does each step as a function:

  * ``tip_velocity``          the derivative, smoothed (see below);
  * ``lighthill_from_tip``    eq. (20)'s mean over whole drive periods (U = 0, tethered);
  * ``measured_mean_thrust``  the load-cell mean over the same window;
  * ``implied_speed``         eq. (28)'s steady speed √(2T/ρC_D S_A) and the speed reached
                              by integrating ``swim_derivatives`` from rest with that thrust;
  * ``analyze_run``           all of it for a run folder written by ``hw/run_tail.py``;
  * ``run_record``            how that run was made and how it ended: whether its servo
                              bus and load cell were emulators, and whether it stopped
                              on a fault, an interruption or behind real time. The printed
                              rows and the plot say so, since an emulated run checks the
                              pipeline, not the physics, and a faulted run's figures cover
                              only the samples before the stop.

Smoothing (the thesis does not say how it differentiated): the series is resampled onto
a uniform grid at its median sample interval (the rig's host-timed samples jitter), then
differentiated with a Savitzky–Golay filter — a local least-squares cubic over a window
of ``window_periods`` = 1/8 of the drive period (at least 5 samples). A cubic over 1/8
period reproduces a sinusoid's derivative to better than 0.1 % in amplitude (the error
is O((ωh)⁴)), so the Lighthill mean (∝ v²) is not biased, while white measurement noise
on the displacement is averaged over the window instead of amplified by 1/Δt as a plain
finite difference would.
"""

import csv
import json
import math
import pathlib
from dataclasses import asdict, dataclass, field

import numpy as np
from scipy.integrate import solve_ivp
from scipy.signal import savgol_filter

from fishdrake.hydrodynamics import lighthill_mean_thrust
from fishdrake.scenarios import lighthill_virtual_mass
from fishdrake.swim_dynamics import SwimParams, steady_speed, swim_derivatives

DEFAULT_WINDOW_PERIODS = 1.0 / 8.0
MIN_WINDOW_SAMPLES = 5


def _series(times, values, name):
    times = np.asarray(times, dtype=float).ravel()
    values = np.asarray(values, dtype=float).ravel()
    if times.size != values.size:
        raise ValueError(f"{name}: {times.size} times but {values.size} values")
    if times.size < MIN_WINDOW_SAMPLES:
        raise ValueError(f"{name}: {times.size} samples; at least {MIN_WINDOW_SAMPLES} are needed")
    if not np.all(np.isfinite(times)):
        raise ValueError(f"{name}: the times contain a non-finite value")
    if np.any(np.diff(times) <= 0):
        k = int(np.flatnonzero(np.diff(times) <= 0)[0])
        raise ValueError(f"{name}: times must increase strictly; sample {k + 1} (t = {times[k + 1]!r} s) "
                         f"does not follow t = {times[k]!r} s")
    return times, values


def resample_uniform(times, values, dt=None):
    """(t, y) on a uniform grid from the first to the last time, at ``dt`` (default: the
    median sample interval), by linear interpolation. Non-finite values are bridged."""
    times, values = _series(times, values, "resample_uniform")
    finite = np.isfinite(values)
    if finite.sum() < 2:
        raise ValueError("resample_uniform: fewer than two finite values")
    dt = float(np.median(np.diff(times))) if dt is None else float(dt)
    if not np.isfinite(dt) or dt <= 0:
        raise ValueError(f"resample_uniform: dt = {dt!r} s must be finite and > 0")
    grid = times[0] + dt * np.arange(int(math.floor((times[-1] - times[0]) / dt + 1e-9)) + 1)
    return grid, np.interp(grid, times[finite], values[finite])


def dominant_period(times, values):
    """The period [s] of the strongest Fourier component (mean removed) of a series."""
    t, y = resample_uniform(times, values)
    spectrum = np.abs(np.fft.rfft(y - y.mean()))
    freqs = np.fft.rfftfreq(y.size, t[1] - t[0])
    if spectrum.size < 2 or spectrum[1:].max() == 0:
        raise ValueError("dominant_period: the series does not oscillate")
    k = 1 + int(np.argmax(spectrum[1:]))
    # The FFT bin is 1/record long; refine within the neighbouring bins by the frequency whose
    # least-squares sinusoid (with offset) leaves the smallest residual.
    from scipy.optimize import minimize_scalar

    def residual(f):
        w = 2 * np.pi * f * t
        basis = np.stack([np.ones_like(w), np.sin(w), np.cos(w)], axis=1)
        coeffs, *_ = np.linalg.lstsq(basis, y, rcond=None)
        return float(np.sum((basis @ coeffs - y) ** 2))

    low = freqs[k - 1] if k > 1 else 0.5 * freqs[1]
    high = freqs[min(k + 1, freqs.size - 1)]
    best = minimize_scalar(residual, bounds=(low, high), method="bounded", options={"xatol": 1e-9})
    return 1.0 / best.x


def tip_velocity(times, displacement_m, period_s=None, window_periods=DEFAULT_WINDOW_PERIODS,
                 polyorder=3):
    """The tip's lateral velocity [m/s] from its measured displacement [m].

    Returns (t, y, v) on the uniform grid (see the module docstring for the smoothing):
    a Savitzky–Golay derivative of order ``polyorder`` over ``window_periods`` of the
    drive period ``period_s`` (default: the series' dominant period)."""
    t, y = resample_uniform(times, displacement_m)
    if period_s is None:
        period_s = dominant_period(t, y)
    if not np.isfinite(period_s) or period_s <= 0:
        raise ValueError(f"period_s = {period_s!r} s must be finite and > 0")
    if not np.isfinite(window_periods) or window_periods <= 0:
        raise ValueError(f"window_periods = {window_periods!r} must be finite and > 0")
    dt = t[1] - t[0]
    window = max(int(round(window_periods * period_s / dt)), MIN_WINDOW_SAMPLES)
    window += 1 - window % 2  # odd
    if window > y.size:
        raise ValueError(f"the smoothing window ({window} samples, {window_periods} of a {period_s:.3g} s "
                         f"period) is longer than the series ({y.size} samples)")
    if polyorder >= window:
        raise ValueError(f"polyorder = {polyorder} must be below the window's {window} samples")
    v = savgol_filter(y, window, polyorder, deriv=1, delta=dt, mode="interp")
    return t, y, v


def whole_periods(times, period_s, start_s=None):
    """Boolean mask of the samples in the largest whole number of periods from ``start_s``
    (default the first sample) and the number of periods; at least one is required."""
    times = np.asarray(times, dtype=float)
    start = times[0] if start_s is None else float(start_s)
    count = int(math.floor((times[-1] - start) / period_s + 1e-9))
    if count < 1:
        raise ValueError(f"the series from t = {start:.3g} s to {times[-1]:.3g} s holds no whole "
                         f"{period_s:.3g} s period")
    return (times >= start - 1e-12) & (times < start + count * period_s - 1e-12), count


def lighthill_from_tip(times, displacement_m, virtual_mass_kg_m, period_s=None, start_s=None,
                       window_periods=DEFAULT_WINDOW_PERIODS):
    """Semi-empirical Lighthill mean thrust [N] (eq. 20 with U = 0, the tethered rig) from a
    measured tip displacement series; the mean is over whole periods from ``start_s``.

    Returns a dict: thrust_n, periods, period_s, tip_amplitude_m (half peak-to-peak),
    tip_velocity_rms_m_s, and the series t, y, v used."""
    t, y, v = tip_velocity(times, displacement_m, period_s, window_periods)
    period = dominant_period(t, y) if period_s is None else float(period_s)
    mask, count = whole_periods(t, period, start_s)
    return {"thrust_n": lighthill_mean_thrust(v[mask], virtual_mass_kg_m), "periods": count,
            "period_s": period, "tip_amplitude_m": float((y[mask].max() - y[mask].min()) / 2),
            "tip_velocity_rms_m_s": float(np.sqrt(np.mean(v[mask] ** 2))), "t": t, "y": y, "v": v,
            "window": mask}


def measured_mean_thrust(times, thrust_n, period_s, start_s=None):
    """Mean of the load-cell thrust [N] over whole periods from ``start_s``; NaN samples
    (an uncalibrated or missing reading) are left out. Returns (mean, max, min, periods)."""
    times, thrust = _series(times, thrust_n, "measured_mean_thrust")
    mask, count = whole_periods(times, period_s, start_s)
    values = thrust[mask & np.isfinite(thrust)]
    if values.size == 0:
        return math.nan, math.nan, math.nan, count
    return float(values.mean()), float(values.max()), float(values.min()), count


@dataclass
class ImpliedSpeed:
    """A thrust's implied speed: eq. (28)'s steady balance, and the swim dynamics integrated from
    rest (the speed reached and when it reached 95 % of steady)."""
    thrust_n: float
    steady_m_s: float  # eq. (28) balance
    integrated_m_s: float  # swim_derivatives integrated from rest to ``integrated_to_s``
    integrated_to_s: float
    time_to_95_percent_s: float  # when the integrated surge speed first reached 95 % of steady
    t: np.ndarray = field(default=None, repr=False)
    u: np.ndarray = field(default=None, repr=False)


def implied_speed(thrust_n, params=None, time_constants=5.0, samples=400):
    """The forward speed a constant thrust implies (the thesis's §5.1 step): the steady
    balance of eq. (28) and the surge speed reached by integrating eq. (22)–(28) from rest.

    With no lateral force the motion is pure surge, u̇ = (T − k u|u|)/(m_b − X_am), whose
    solution is U·tanh(t/τ) with τ = (m_b − X_am)/(k U); it is integrated numerically over
    ``time_constants``·τ (default 5: within 0.01 % of U) as the thesis did."""
    params = SwimParams() if params is None else params
    thrust = float(thrust_n)
    if not np.isfinite(thrust):
        return ImpliedSpeed(thrust, math.nan, math.nan, math.nan, math.nan)
    steady = float(steady_speed(thrust, params))
    if steady == 0.0:
        return ImpliedSpeed(thrust, 0.0, 0.0, 0.0, 0.0, np.zeros(1), np.zeros(1))
    tau = params.surge_mass / (params.drag_factor * abs(steady))
    end = time_constants * tau
    t_eval = np.linspace(0.0, end, samples)
    solution = solve_ivp(lambda t, s: swim_derivatives(s, thrust, 0.0, 0.0, params), (0.0, end), np.zeros(6),
                         t_eval=t_eval, rtol=1e-9, atol=1e-12, method="RK45")
    u = solution.y[3]
    reached = np.flatnonzero(np.abs(u) >= 0.95 * abs(steady))
    t95 = float(t_eval[reached[0]]) if reached.size else math.nan
    return ImpliedSpeed(thrust, steady, float(u[-1]), end, t95, t_eval, u)


# ----------------------------------------------------------------------------- run folders


# How run_tail.py ends a run (summary.json "status"); anything but "completed" is labelled.
RUN_ENDINGS = {
    "completed": "completed in real time",
    "degraded": "DEGRADED: finished, but fell behind real time",
    "late": "STOPPED LATE: fell behind real time",
    "interrupted": "INTERRUPTED",
    "fault": "FAULT",
    "refused": "REFUSED before any motion",
    "in_progress": "IN PROGRESS: the run is still writing",
}


def _pseudo_terminal(port):
    return bool(port) and str(port).startswith(("/dev/pts/", "/dev/ttys"))


def run_record(folder, metadata=None):
    """How a run_tail.py run was made and ended, from its metadata.json and summary.json.

    Returns a dict: ``emulated`` (bool: the servo bus was an emulator), ``emulation``
    (text: which devices, and how that is known), ``status``, ``message``, ``exit_code``
    (None when unknown) and ``ended_normally`` (status "completed"). Emulation comes from
    metadata's ``emulated`` record (written by run_tail.py), else its ``dry_run`` flag,
    else a servo port that is a pseudo-terminal. A folder without summary.json has status
    "unknown": the run was killed or crashed before writing it."""
    folder = pathlib.Path(folder)
    if metadata is None:
        metadata = json.loads((folder / "metadata.json").read_text())
    record = metadata.get("emulated")
    if isinstance(record, dict):
        emulated = bool(record.get("servo_bus"))
        devices = [name for key, name in (("servo_bus", "servo bus"), ("load_cell", "load cell"))
                   if record.get(key)]
        emulation = (f"EMULATED {' and '.join(devices)}; known because "
                     f"{record.get('how', 'metadata.json says so')}"
                     if devices else f"real hardware: {record.get('how', 'serial devices')}")
        emulated = emulated or bool(devices)
    elif metadata.get("dry_run"):
        emulated, emulation = True, "EMULATED servo bus and load cell; known because it was a dry run (metadata.json dry_run: true)"
    elif _pseudo_terminal(metadata.get("rig", {}).get("port")):
        emulated = True
        emulation = f"EMULATED servo bus; known because its port {metadata['rig']['port']} is a pseudo-terminal"
    else:
        emulated, emulation = False, "real hardware: no emulator recorded in metadata.json"
    summary_path = folder / "summary.json"
    if summary_path.exists():
        summary = json.loads(summary_path.read_text())
        status, message = summary.get("status", "unknown"), summary.get("message", "")
        exit_code = summary.get("exit_code")
    else:
        from fishdrake.report import folder_lock_holder

        status, exit_code = "unknown", None
        message = "no summary.json: the run was killed or crashed before writing it"
        holder = folder_lock_holder(folder)
        if holder is not None:
            status = "in_progress"
            message = (f"no summary.json yet: the run is still in progress ({holder}); "
                       "these figures are from the samples written so far")
    return {"emulated": emulated, "emulation": emulation, "status": status, "message": message,
            "exit_code": exit_code, "ended_normally": status == "completed"}


def run_ending_text(record):
    """One line: how the run ended (upper case when it did not complete normally)."""
    text = RUN_ENDINGS.get(record["status"], f"UNKNOWN ENDING ({record['status']})")
    if record["exit_code"] is not None and not record["ended_normally"]:
        text += f", exit status {record['exit_code']}"
    if record["message"] and not record["ended_normally"]:
        text += f": {record['message']}"
    return text


@dataclass
class RunAnalysis:
    """The semi-empirical analysis of one rig run (thesis §5.1): the tip's motion and its source,
    the Lighthill and measured thrusts with their implied speeds, the virtual mass used and the
    run's provenance."""
    folder: str
    species: str
    tip_source: str  # "laser CSV <path>" or "measured joint angles through the planar chain"
    period_s: float
    start_s: float
    periods: int
    virtual_mass_kg_m: float
    tip_amplitude_m: float
    tip_velocity_rms_m_s: float
    lighthill_mean_thrust_n: float
    measured_mean_thrust_n: float
    measured_max_thrust_n: float
    measured_min_thrust_n: float
    lighthill_speed: ImpliedSpeed
    measured_speed: ImpliedSpeed
    series: dict = field(default_factory=dict, repr=False)
    emulated: bool = False  # the servo bus (and load cell) were emulators: see run_record
    emulation: str = ""
    run_status: str = "unknown"  # summary.json "status" of run_tail.py
    run_message: str = ""
    run_exit_code: int | None = None
    virtual_mass_source: str = ""  # scenarios.lighthill_virtual_mass: given, the species' fitted value, or eq. (21)

    @property
    def record(self):
        return {"emulated": self.emulated, "emulation": self.emulation, "status": self.run_status,
                "message": self.run_message, "exit_code": self.run_exit_code,
                "ended_normally": self.run_status == "completed"}

    @property
    def labels(self):
        """The warnings a reader must see with the figures: emulated, not completed."""
        out = []
        if self.emulated:
            out.append(f"{self.emulation}. A check of the pipeline, not a measurement.")
        if self.run_status != "completed":
            out.append(f"run ended: {run_ending_text(self.record)}")
        return out

    def as_dict(self):
        """The analysis as JSON-able data for ``analysis.json`` (the time series left out)."""
        out = {k: v for k, v in asdict(self).items() if k not in ("series", "lighthill_speed", "measured_speed")}
        for name in ("lighthill_speed", "measured_speed"):
            s = getattr(self, name)
            out[name] = {"thrust_n": s.thrust_n, "steady_m_s": s.steady_m_s, "integrated_m_s": s.integrated_m_s,
                         "integrated_to_s": s.integrated_to_s, "time_to_95_percent_s": s.time_to_95_percent_s}
        return out


def read_samples_csv(path):
    """The columns of a run's samples.csv as float arrays, keyed by header."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if len(rows) < 2:
        raise ValueError(f"{path}: no samples")
    header = rows[0]
    body = [r for r in rows[1:] if len(r) == len(header)]  # a row cut by a crash is left out
    numeric = [k for k, name in enumerate(header) if name != "flags"]  # flags: the rig's fault marks (text)
    data = np.array([[float(r[k]) if r[k] not in ("", "nan") else math.nan for k in numeric] for r in body],
                    dtype=float).reshape(len(body), len(numeric))
    return {header[k]: data[:, j] for j, k in enumerate(numeric)}


#: A laser record's dominant period may differ from the run's drive period by this
#: fraction (the oscilloscope's clock and the rig's differ by far less).
LASER_PERIOD_TOLERANCE = 0.05


def check_laser_period(where, times, displacement_m, period_s, tolerance=LASER_PERIOD_TOLERANCE):
    """Refuses a laser record that is not this run's tip motion: the tip moves at the
    drive's period, so the record's dominant period (``dominant_period``) must be the
    drive's within ``tolerance``. A CSV of another kind (a run's samples.csv, another
    run's record) fails here instead of giving a Lighthill thrust of something else."""
    try:
        found = dominant_period(times, displacement_m)
    except ValueError:
        raise ValueError(f"--laser {where}: its (time, voltage) rows do not oscillate; give the laser's record "
                         "of this run's tip") from None
    if not abs(found - period_s) <= tolerance * period_s:
        raise ValueError(f"--laser {where}: its signal repeats every {found:.4g} s, not at the run's drive period "
                         f"{period_s:.4g} s (±{tolerance:.0%}); is it the laser's (time, voltage) export of this run?")


def analyze_run(folder, laser_csv=None, laser_map=None, virtual_mass_kg_m=None, params=None,
                window_periods=DEFAULT_WINDOW_PERIODS, start_s=None):
    """Semi-empirical analysis of a run folder of ``hw/run_tail.py`` (metadata.json,
    samples.csv). The tip displacement comes from ``laser_csv`` (the laser's export, read
    with ``fishdrake.hardware.laser``) when given, else from the measured joint angles
    through the planar chain of the rig's link lengths (what run_tail.py's own summary
    uses). The load-cell log is samples.csv's ``thrust_n``. The window is the whole drive
    periods after the start-up ramp (or from ``start_s``). ``virtual_mass_kg_m`` defaults to the
    species' shipped (fitted) value, as ``fishdrake simulate`` uses it, else eq. (21) with the
    rig's fin width (``scenarios.lighthill_virtual_mass``)."""
    from fishdrake.kinematics import planar_chain_points

    folder = pathlib.Path(folder)
    meta_path, samples_path = folder / "metadata.json", folder / "samples.csv"
    for path in (meta_path, samples_path):
        if not path.exists():
            raise ValueError(f"{folder} is not a run folder of hw/run_tail.py: {path.name} is missing")
    metadata = json.loads(meta_path.read_text())
    record = run_record(folder, metadata)
    if record["status"] == "refused":
        raise ValueError(f"{folder}: the run was refused before any motion ({record['message']}); "
                         "there is nothing to analyze")
    columns = read_samples_csv(samples_path)
    rig = metadata["rig"]
    frequencies = np.atleast_1d(metadata["drive"]["frequency_hz"])
    period = 1.0 / float(np.min(frequencies))
    ramp = float(metadata.get("ramp_s", 0.0))
    t = columns["t_s"]
    if laser_csv is not None:
        from fishdrake.hardware.laser import LaserMap, load_tip_displacement_csv

        laser_path = pathlib.Path(laser_csv)
        if not laser_path.is_file():
            raise ValueError(f"--laser {laser_csv}: {'is a folder, not' if laser_path.is_dir() else 'there is no'} "
                             "file; give the laser's CSV export (time [s], voltage [V] per row)")
        try:
            lt, ly = load_tip_displacement_csv(laser_csv, laser_map or LaserMap())
        except (OSError, UnicodeDecodeError) as error:
            raise ValueError(f"--laser {laser_csv}: cannot be read as a CSV ({error})") from None
        check_laser_period(laser_csv, lt, ly, period)
        source = f"laser CSV {laser_csv}"
        # The oscilloscope's clock is its own (it starts at its trigger): the window starts at
        # its first sample unless ``start_s`` says otherwise.
        tip_t, tip_y = lt, ly
        start = lt[0] if start_s is None else float(start_s)
    else:
        names = [j["name"] for j in rig["joints"]]
        measured = np.stack([columns[f"measured_{n}_rad"] for n in names], axis=1)
        tip_t = t
        tip_y = planar_chain_points(measured, rig["link_lengths_m"])[:, -1, 1]
        source = "measured joint angles through the planar chain (eq. 10)"
        start = ramp if start_s is None else float(start_s)
    m, m_source = lighthill_virtual_mass(metadata.get("species", ""), rig["fin_width_m"], virtual_mass_kg_m)
    lighthill = lighthill_from_tip(tip_t, tip_y, m, period, start, window_periods)
    mean, high, low, _ = measured_mean_thrust(t, columns["thrust_n"], period, ramp if start_s is None else start_s)
    params = SwimParams() if params is None else params
    return RunAnalysis(str(folder), metadata.get("species", ""), source, period, start, lighthill["periods"], m,
                       lighthill["tip_amplitude_m"], lighthill["tip_velocity_rms_m_s"], lighthill["thrust_n"],
                       mean, high, low, implied_speed(lighthill["thrust_n"], params), implied_speed(mean, params),
                       series={"tip_t": lighthill["t"], "tip_y": lighthill["y"], "tip_v": lighthill["v"],
                               "window": lighthill["window"], "t": t, "thrust_n": columns["thrust_n"]},
                       emulated=record["emulated"], emulation=record["emulation"], run_status=record["status"],
                       run_message=record["message"], run_exit_code=record["exit_code"],
                       virtual_mass_source=m_source)


def analysis_rows(result):
    """(quantity, value) rows in the thesis's units."""
    ls, ms = result.lighthill_speed, result.measured_speed
    return [
        ("run made on", result.emulation + (". A check of the pipeline, not a measurement."
                                            if result.emulated else "")),
        ("run ended", run_ending_text(result.record)),
        ("tip motion from", result.tip_source),
        ("drive period (s)", f"{result.period_s:.3f}"),
        ("window", f"{result.periods} whole periods from t = {result.start_s:.2f} s"),
        ("virtual mass m (kg/m)", f"{result.virtual_mass_kg_m:.4g}, from {result.virtual_mass_source}"
         if result.virtual_mass_source else f"{result.virtual_mass_kg_m:.4g}"),
        ("tip amplitude (mm, half peak-to-peak)", f"{result.tip_amplitude_m * 1e3:.1f}"),
        ("tip velocity RMS (mm/s)", f"{result.tip_velocity_rms_m_s * 1e3:.1f}"),
        ("Lighthill mean thrust (mN), eq. (20)", f"{result.lighthill_mean_thrust_n * 1e3:.2f}"),
        ("measured mean thrust (mN), load cell", f"{result.measured_mean_thrust_n * 1e3:.2f}"),
        ("measured max / min thrust (mN)",
         f"{result.measured_max_thrust_n * 1e3:.2f} / {result.measured_min_thrust_n * 1e3:.2f}"),
        ("speed from Lighthill: steady / integrated (cm/s)",
         f"{ls.steady_m_s * 100:.2f} / {ls.integrated_m_s * 100:.2f} (95 % after {ls.time_to_95_percent_s:.1f} s)"),
        ("speed from load cell: steady / integrated (cm/s)",
         f"{ms.steady_m_s * 100:.2f} / {ms.integrated_m_s * 100:.2f} (95 % after {ms.time_to_95_percent_s:.1f} s)"),
    ]


def plot_analysis(result, path, dpi=110):
    """Writes ``analysis_figure(result)`` to ``path``; returns the path."""
    analysis_figure(result).savefig(path, dpi=dpi)
    return path


def analysis_figure(result):
    """Tip displacement and velocity, and the measured thrust with both means. An emulated
    or not-completed run says so in the title and in red above the panels."""
    from fishdrake.plotting import _new_figure

    s = result.series
    figure = _new_figure(10, 6)
    axes = figure.subplots(2, 1, sharex=True)
    ax = axes[0]
    lines = ax.plot(s["tip_t"], s["tip_y"] * 1e3, label="tip displacement (mm, left)")
    ax.set_ylabel("tip displacement (mm)")
    speed_axis = ax.twinx()  # one unit per axis: displacement left, velocity right
    lines += speed_axis.plot(s["tip_t"], s["tip_v"] * 100, color="tab:orange", lw=0.8,
                             label="tip velocity (cm/s, right)")
    speed_axis.set_ylabel("tip velocity (cm/s)")
    lines.append(ax.axvspan(result.start_s, result.start_s + result.periods * result.period_s, color="0.92",
                            zorder=-1, label="analysis window"))
    prefix = "".join(f"[{word}] " for word, on in (("EMULATED", result.emulated),
                                                     (result.run_status.upper(), result.run_status != "completed"))
                     if on)
    ax.set(title=f"{prefix}{result.species}: semi-empirical analysis (thesis §5.1)")
    if result.labels:  # said on the figure itself, so a copied plot keeps it
        import textwrap

        figure.suptitle("\n".join(textwrap.fill(line, 110) for line in result.labels), color="tab:red",
                        fontsize=8, ha="left", x=0.01)
    ax.legend(lines, [line.get_label() for line in lines], fontsize=8, loc="upper left",
              bbox_to_anchor=(1.08, 1.0))
    ax = axes[1]
    if np.isfinite(result.measured_mean_thrust_n):
        ax.plot(s["t"], s["thrust_n"] * 1e3, lw=0.8, label="load cell")
        ax.axhline(result.measured_mean_thrust_n * 1e3, color="k", ls="--",
                   label=f"measured mean {result.measured_mean_thrust_n * 1e3:.2f} mN")
    else:  # no load cell, or one not calibrated: say so rather than plot NaN
        ax.plot([], [], " ", label="load cell: no thrust logged (none, or not calibrated)")
    ax.axhline(result.lighthill_mean_thrust_n * 1e3, color="tab:red", ls=":",
               label=f"Lighthill from the tip {result.lighthill_mean_thrust_n * 1e3:.2f} mN")
    ax.set(xlabel="time (s)", ylabel="thrust (mN)")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.08, 1.0))
    return figure
