"""A rig run: drive the rig's tail with a species' motion in real time and log every sample.

The logic of ``hw/run_tail.py``, which parses the arguments and calls ``main``::

    python hw/run_tail.py --species trevally --rig hw/rig.yaml              # the rig
    python hw/run_tail.py --species boxfish --duration 5 --dry-run          # no hardware
    python hw/run_tail.py --species trevally --port /dev/pts/3 --load-cell-port /dev/pts/4
                                         # the emulators `fishdrake emulate-bus --load-cell` started

The diagram is WaveTrajectorySource(species drive) → HardwareTailInterface, run at
real-time rate 1. Before any motion the rig configuration is validated and the drive
(with its start-up ramp) is checked against the joint limits and the servo speed.

Before a run folder is made (and before a dry run's emulators start), everything that
can be checked is: the arguments (``--duration`` at most ``MAX_DURATION_S``; ``--port
''`` and ``--dry-run`` with ``--port`` are refused), the ports must exist and be free (a
missing servo port or load-cell port is refused naming which of the two it is; a port
another process holds is refused naming that process: ``portlock``), and the output
folder must be writable with room for the whole log (``check_output``). Each refusal is
one line, exit 2. ``--load-cell-port`` overrides the rig file's load-cell device;
``--no-load-cell`` runs without one (thrust logged as NaN). A load cell must send a
reading within ``FIRST_READING_S`` of its port opening, before torque goes on.

Each run writes a folder ``<out>/<UTC time>_<species>[_dry]/``:
  metadata.json  written first: arguments, rig, drive, versions, CSV columns, and
                 ``emulated``: whether the servo bus and the load cell were emulators
                 (a dry run's own, or a pseudo-terminal such as ``fishdrake emulate-bus``
                 opens; a real U2D2 or Arduino is a USB serial device);
  samples.csv    one row per control period, written as it is measured (one write
                 per row; a write that fails is cut back to the last whole row), so
                 Ctrl-C or a fault loses nothing already measured (nothing is kept in
                 memory: the summary is computed from this file afterwards). Besides
                 the joints' columns: ``cell_age_s``, the load-cell reading's age, and
                 ``flags``, the faults seen in that cycle (``;``-separated: ``limp:<joint>``,
                 ``hwerror:<joint>``, ``watchdog:<joint>``, ``comm``, ``port``, and the load
                 cell's ``cell_stall``, ``cell_disconnected``, ``cell_saturated``,
                 ``cell_jump``, ``cell_bad_line``, ``cell_lost``, ``cell_downgrade``; and,
                 added when the run ends, ``suspect`` on the rows between the last
                 read-back that found a faulty servo holding and the row that found it);
  summary.json   at the end (also printed): how the run ended (``status``, ``message``,
                 ``exit_code``; a port that exists but cannot be opened is "refused"
                 here, with nothing moved), ``emulated`` as above, whether torque-off was
                 acknowledged, ``faults`` (the fault that ended the run: kind, joint, when,
                 and for a limp servo since when it may have been limp; rows per flag),
                 ``load_cell`` (its health counts), ``bus`` (retries, give-up bound), the
                 achieved control rate, the count of overrun periods and lateness behind
                 real time,
                 measured mean thrust, the semi-empirical Lighthill thrust (thesis
                 eq. 20–21, §5.1) from the measured tip motion, and the joint tracking
                 errors.

Stopping: SIGINT (Ctrl-C), SIGTERM and SIGHUP all stop the run the same way: torque off
(each servo's write acknowledged, or named as not), ports closed, samples.csv complete
up to the stop, summary.json written. Further signals during that shutdown are ignored.

Real time: every control update measures how far it runs behind the drive's clock. Past
the rig's ``realtime_tolerance_s`` the run stops (``realtime_action: stop``, status
"late") or finishes marked "degraded" (``flag``). The summary gives the achieved rate
and the overrun periods: updates that began more than ``OVERRUN_FRACTION`` of a period
later than one period after the previous one.

Disk faults: an output folder that is read-only, not permitted, not a folder, or too
small for the whole log is refused before anything starts. A write that fails
mid-run (ENOSPC, EIO, a file size limit) ends the run as a "fault": torque off, the
rows already written intact, and summary.json written where it can be — in the run
folder, else in the temporary folder, as stdout then says — and always printed.

The Lighthill estimate uses the tip's lateral position computed from the measured joint
angles through the planar chain (the thesis used the laser for the same quantity;
``fishdrake.hardware.laser`` imports that CSV), differentiated in time, over the whole
drive periods after the ramp.

``--dry-run`` starts the servo-bus and load-cell emulators itself and points the rig at
them. The emulated load cell reads the instantaneous reactive thrust (m/2)·v_tip² of
the emulated servos' tip motion, plus noise — a stand-in so the pipeline can be tested,
not a prediction. ``--inject KIND[:ARG]@T`` (dry run only) injects a fault at T seconds:
drop (2 replies lost), corrupt (1 bad CRC), late (the next reply 0.6 s late, past
the reply timeout), silent:ID, hwerror:ID (overload), vanish, reboot:ID (a brown-out:
RAM to defaults, torque off), limp:ID (Torque Enable := 0), and for the load cell
cellstall[:SECONDS] (default 8 s), celldisconnect, celljoin (two lines joined by lost
bytes), cellsaturate (one saturation code), celldowngrade (the old line format from
then on). A dry run waits up to 0.5 s for a reply,
sets the bus watchdog to 2 s, tolerates 5 s of lateness behind real time
(``DRY_RUN_REALTIME_TOLERANCE_S``) and calls the load cell stalled after 5 s without a
reading (``DRY_RUN_CELL_STALL_S``), the rig file's values if longer: the emulated servos
and load cell are threads of this process that share the host's CPU, and a shared host
stops a thread for a second now and then.

A dry run's bus runs at ``--dry-run-baud`` (default ``DRY_RUN_BAUD``, 1 Mbaud, the
fastest XM430 rate the emulator and the SDK share well; 0 keeps the rig file's): at the
shipped 57600 baud one cycle is 19 ms of the 25 ms period on the wire, and the emulated
servos, a thread of this process, fell to 36–38 Hz of 40 on a 2-core host with two busy
processes beside it. The dry run tests the pipeline at the rig's control period;
bench/bus.py measures the wire timing at the rig's baud. The choice is printed.

Exit status: 0 completed in real time, 1 interrupted (SIGINT, SIGTERM, SIGHUP),
2 refused (bad configuration, nothing moved), 3 fault (bus, servo, load cell or disk),
4 not kept in real time (stopped "late" or finished "degraded").
"""


import csv
import dataclasses
import datetime
import errno
import io
import json
import math
import os
import pathlib
import shutil
import signal
import sys
import tempfile
import threading

import numpy as np

from fishdrake.atomic_io import open_atomic, write_json_atomic, write_text_atomic
from fishdrake.report import lock_output_folder

RAMP_S = 1.0  # smooth-step fade-in of the drive, so the servos do not start with a jump
SERVO_FAULTS = ("drop", "corrupt", "late", "silent", "hwerror", "vanish", "reboot", "limp")
CELL_FAULTS = ("cellstall", "celldisconnect", "celljoin", "cellsaturate", "celldowngrade")
FAULT_KINDS = SERVO_FAULTS + CELL_FAULTS
NEEDS_ID = ("silent", "hwerror", "reboot", "limp")
CELL_STALL_DEFAULT_S = 8.0  # --inject cellstall@T without a length: past DRY_RUN_CELL_STALL_S
DRY_RUN_REPLY_TIMEOUT_S = 0.5  # the emulated servos share the host's CPU (see _start_emulators)
DRY_RUN_WATCHDOG_S = 2.0  # > (max_retries + 1) × DRY_RUN_REPLY_TIMEOUT_S
DRY_RUN_BAUD = 1_000_000  # the dry run's emulated bus (module docstring); 0 = the rig file's
DRY_RUN_EMULATOR_WAKE_S = 0.005  # the dry run's emulator thread wakes 200×/s, not 1000×/s, when idle
# A shared host stops a process now and then: with two busy processes and other jobs
# (load average ≈ 6 on 2 cores) a plain 25 ms sleep overslept by up to 0.56 s, and dry
# runs stopped "late" after one 1–1.9 s gap although they ran at 40 Hz otherwise. A dry
# run tolerates this much lateness (the rig file's value if larger); its summary still
# reports every lateness figure.
DRY_RUN_REALTIME_TOLERANCE_S = 5.0
# The emulated load cell is a thread too: with two busy processes beside the test suite a
# plain dry run once read no line for 1.03 s and stopped on a "stall" of the host's making.
DRY_RUN_CELL_STALL_S = 5.0
LATE_REPLY_S = 0.6  # --inject late: one reply this late, past the dry run's reply timeout
# The swim diagram's drive spline is built for the whole run (station.drive_trajectory:
# 64 knots per drive period): measured ~0.3 GiB of memory per hour at trevally's
# 0.75 Hz. One hour bounds it (and one run's tank time).
MAX_DURATION_S = 3600.0
ROW_BYTES_MAX = 24  # bytes per samples.csv value, at most (the log-size bound of check_output)
OVERRUN_FRACTION = 0.1  # an update later than (1 + this) periods after the previous one is an overrun
FIRST_READING_S = 5.0  # the load cell's first reading must come this soon after its port opens (Uno reset: 1–2 s)
EXIT_CODES = {"completed": 0, "interrupted": 1, "refused": 2, "fault": 3, "late": 4, "degraded": 4}


def parse_fault(text, ids):
    """'silent:3@1.5' → ('silent', 3, 1.5); 'cellstall:2@4' → ('cellstall', 2.0, 4.0);
    ValueError naming what is allowed."""
    try:
        what, at = text.split("@")
        kind, _, arg = what.partition(":")
        at = float(at)
        if kind == "cellstall":
            arg = float(arg) if arg else CELL_STALL_DEFAULT_S
            if not (math.isfinite(arg) and arg > 0):
                raise ValueError
        else:
            arg = int(arg) if arg else None
    except ValueError:
        raise ValueError(f"--inject {text!r}: use KIND[:ID]@SECONDS, e.g. silent:3@1.5 "
                         f"(cellstall[:SECONDS]@T for the load cell)") from None
    if kind not in FAULT_KINDS:
        raise ValueError(f"--inject {text!r}: fault kind {kind!r} unknown; allowed: {', '.join(FAULT_KINDS)}")
    if not (math.isfinite(at) and at >= 0):
        raise ValueError(f"--inject {text!r}: the time {at} must be a finite number of seconds ≥ 0")
    if kind in SERVO_FAULTS:
        if arg is not None and arg not in ids:
            raise ValueError(f"--inject {text!r}: ID {arg} is not on the bus; IDs: {ids}")
        if kind in NEEDS_ID and arg is None:
            raise ValueError(f"--inject {text!r}: {kind} needs a servo ID, e.g. {kind}:{ids[-1]}@{at}")
    elif kind != "cellstall" and arg is not None:
        raise ValueError(f"--inject {text!r}: {kind} takes no argument")
    return kind, arg, at


class SampleLog:
    """samples.csv, one row per control update, each row one ``os.write`` (a write that
    fails, or writes part of the row, is cut back to the last whole row before the
    error propagates); keeps no rows."""

    def __init__(self, path, joint_names):
        self.path = path
        self.columns = (["t_s", "host_time_s", "lateness_s", "fresh"]
                        + [f"{q}_{n}_{u}" for q, u in (("desired", "rad"), ("commanded", "rad"),
                                                       ("measured", "rad"), ("velocity", "rad_s"),
                                                       ("current", "a")) for n in joint_names]
                        + ["supply_voltage_v", "thrust_n", "cell_age_s", "flags"])
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self._size = 0
        self.count = 0
        self.flag_rows = {}  # flag -> rows carrying it
        self._write_row(self.columns)

    def _write_row(self, values):
        buffer = io.StringIO()
        csv.writer(buffer).writerow(values)
        data = buffer.getvalue().encode()
        try:
            done = 0
            while done < len(data):  # a short write is followed by the write that says why
                written = os.write(self._fd, data[done:])
                if not written:
                    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
                done += written
        except OSError:
            try:
                os.ftruncate(self._fd, self._size)  # no half row
            except OSError:
                pass
            raise
        self._size += len(data)

    def __call__(self, s):
        flags = s.get("flags") or []
        row = ([f"{s['t']:.6f}", f"{s['host_time']:.6f}", f"{s['lateness']:.6f}", int(s["fresh"])]
               + [f"{v:.6g}" for key in ("desired", "commanded", "position", "velocity", "current")
                  for v in s[key]]
               + [f"{s.get('supply_voltage', math.nan):.4g}", f"{s['thrust']:.6g}", f"{s.get('cell_age', math.nan):.4f}", ";".join(flags)])
        self._write_row(row)
        self.count += 1
        for flag in flags:
            self.flag_rows[flag] = self.flag_rows.get(flag, 0) + 1

    def close(self):
        """Closes the log's file descriptor (the rows already written stay complete)."""
        if self._fd is not None:
            try:
                os.close(self._fd)
            except OSError:
                pass
            self._fd = None


def flag_suspect_rows(path, t_from_s, t_to_s):
    """Adds the flag ``suspect`` to the rows of samples.csv with t_from_s < t_s < t_to_s:
    those logged after the last read-back that found the faulty servo holding and before
    the row that found the fault, when it may already have been limp, stopped or in
    error. The file is rewritten whole and renamed into place (``atomic_io``), so a kill
    leaves the rows as they were or as marked. Returns the number of rows marked."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    header, marked = rows[0], 0
    t_col, flags_col = header.index("t_s"), header.index("flags")
    for row in rows[1:]:
        if len(row) != len(header):
            continue
        if t_from_s < float(row[t_col]) < t_to_s:
            row[flags_col] = ";".join([f for f in row[flags_col].split(";") if f] + ["suspect"])
            marked += 1
    if marked:
        with open_atomic(path) as f:
            csv.writer(f).writerows(rows)
    return marked


def read_samples(path, joint_names):
    """The columns of samples.csv as arrays: t, host_time, lateness, fresh (T,), desired,
    measured (T, N), thrust (T,). Complete rows only."""
    with open(path, newline="") as f:
        reader = csv.reader(f)
        header = next(reader)
        rows = [r for r in reader if len(r) == len(header)]
    numeric = [k for k, name in enumerate(header) if name != "flags"]
    data = np.array([[r[k] for k in numeric] for r in rows], dtype=float).reshape(len(rows), len(numeric))
    column = {header[k]: data[:, j] for j, k in enumerate(numeric)}
    return {"t": column["t_s"], "host_time": column["host_time_s"], "lateness": column["lateness_s"],
            "fresh": column["fresh"],
            "desired": np.stack([column[f"desired_{n}_rad"] for n in joint_names], axis=1),
            "measured": np.stack([column[f"measured_{n}_rad"] for n in joint_names], axis=1),
            "current": np.stack([column[f"current_{n}_a"] for n in joint_names], axis=1),
            "velocity": np.stack([column[f"velocity_{n}_rad_s"] for n in joint_names], axis=1),
            "supply_voltage": column.get("supply_voltage_v", np.full(len(rows), np.nan)),
            "thrust": column["thrust_n"]}


def count_overruns(host_time_s, period_s, fraction=OVERRUN_FRACTION):
    """Updates that began more than (1 + ``fraction``) periods after the previous one."""
    intervals = np.diff(np.asarray(host_time_s, dtype=float))
    return int((intervals > (1.0 + fraction) * period_s).sum())


def summarize(samples_path, rig, drive_period_s, ramp_s, status, message, species_name="", simulate_energy=True):
    """From samples.csv: real-time figures, measured mean thrust, Lighthill thrust from
    the measured tip motion (with ``scenarios.lighthill_virtual_mass``: the species'
    fitted m, as ``fishdrake simulate`` and ``fishdrake analyze`` use it), tracking errors."""
    from fishdrake.scenarios import lighthill_virtual_mass
    from fishdrake.hydrodynamics import lighthill_mean_thrust
    from fishdrake.kinematics import planar_chain_points
    columns = read_samples(samples_path, rig.joint_names)
    t, measured, desired, thrust = columns["t"], columns["measured"], columns["desired"], columns["thrust"]
    summary = {"status": status, "message": message, "samples": int(len(t))}
    if not len(t):
        return summary
    summary["duration_s"] = float(t[-1] - t[0])
    summary["fresh_fraction"] = float(columns["fresh"].mean())
    summary["host_elapsed_s"] = float(columns["host_time"][-1] - columns["host_time"][0])
    lateness = columns["lateness"]
    summary["realtime"] = {
        "target_rate_hz": 1.0 / rig.control_period_s,
        "achieved_rate_hz": (float((len(t) - 1) / summary["host_elapsed_s"])
                             if summary["host_elapsed_s"] > 0 else None),
        "overruns": count_overruns(columns["host_time"], rig.control_period_s),
        "overrun_rule": f"an update more than {1 + OVERRUN_FRACTION:g} control periods after the previous one",
        "lateness_s": {"p50": float(np.percentile(lateness, 50)), "p95": float(np.percentile(lateness, 95)),
                       "p99": float(np.percentile(lateness, 99)), "max": float(lateness.max()),
                       "final": float(lateness[-1])},
        "updates_past_tolerance": int((lateness > rig.realtime_tolerance_s).sum()),
        "tolerance_s": rig.realtime_tolerance_s, "action": rig.realtime_action}
    # Whole drive periods after the ramp.
    start = ramp_s
    periods = math.floor((t[-1] - start) / drive_period_s) if t[-1] > start else 0
    window = (t >= start) & (t < start + periods * drive_period_s) if periods else (t >= start)
    summary["periods_used"] = int(periods)
    finite = window & np.isfinite(thrust)
    summary["measured_mean_thrust_n"] = float(thrust[finite].mean()) if finite.any() else None
    if window.sum() >= 3:
        tip_y = planar_chain_points(measured[window], rig.link_lengths_m)[:, -1, 1]
        tip_v = np.gradient(tip_y, t[window])
        m, source = lighthill_virtual_mass(species_name, rig.fin_width_m)
        summary["lighthill_mean_thrust_n"] = lighthill_mean_thrust(tip_v, m)
        summary["virtual_mass_per_length_kg_m"] = float(m)
        summary["virtual_mass_source"] = source
        summary["tip_amplitude_m"] = float((tip_y.max() - tip_y.min()) / 2)
    else:
        summary["lighthill_mean_thrust_n"] = None
    error = desired[window] - measured[window] if window.any() else desired - measured
    summary["tracking_error"] = {
        name: {"rms_deg": float(np.degrees(np.sqrt(np.mean(error[:, k] ** 2)))),
               "max_deg": float(np.degrees(np.abs(error[:, k]).max()))}
        for k, name in enumerate(rig.joint_names)}
    summary["energy"] = measured_energy(t[window], columns["supply_voltage"][window], columns["current"][window],
                                        columns["velocity"][window], rig.joint_names)
    if simulate_energy and species_name and summary["energy"]:
        summary["energy"]["simulated"] = simulated_rig_energy(species_name, rig)
    return summary


def measured_energy(t, voltage, current, velocity, joint_names):
    """The rig's electrical input over the window's samples, by ``fishdrake.energy``'s
    definition from what each cycle reads: V the first servo's Present Input Voltage (the
    servos share one supply), I each servo's Present Current (the winding's current i plus
    the standby draw signed like it: ``servo.motor_current``'s model) and ω its Present
    Velocity. The duty follows from the winding, duty·V = R·i + K_e·ω, so per servo
    P_el = duty·V·i + V·I_standby = (R·i + K_e·ω)·i + V·I_standby [W], split as copper
    R·i², friction b·ω², standby and shaft K_t·i·ω − b·ω². Period means and the window's
    energy (trapezoid over the samples) [J]; ``raw_vi_power_w`` is Σ V·|I| beside it.
    Empty without two samples with a voltage."""
    from fishdrake import energy as energy_model

    ok = np.isfinite(voltage) & np.all(np.isfinite(current), axis=1) & np.all(np.isfinite(velocity), axis=1)
    if ok.sum() < 2:
        return {}
    t, voltage, current, omega = t[ok], voltage[ok], current[ok], velocity[ok]
    e = energy_model.MotorElectrics()
    standby = e.params.standby_current_a
    winding = current - np.sign(current) * standby
    parts = {"copper": e.resistance_ohm * winding**2, "friction": e.friction_nm_s * omega**2,
             "standby": np.repeat(voltage[:, None] * standby, current.shape[1], axis=1),
             "mechanical": e.torque_constant_nm_a * winding * omega - e.friction_nm_s * omega**2}
    parts["electrical"] = (e.resistance_ohm * winding + e.back_emf_v_s * omega) * winding + parts["standby"]
    span = float(t[-1] - t[0])
    means = {k: np.trapezoid(v, t, axis=0) / span for k, v in parts.items()}
    raw = np.trapezoid(voltage[:, None] * np.abs(current), t, axis=0) / span
    record = {"definition": "P_el = duty·V·i + V·I_sb per servo (fishdrake.energy), duty·V = R·i + K_e·ω from the "
                            "measured Present Current (126) and Velocity (128); V Present Input Voltage (144)",
              "window_s": [float(t[0]), float(t[-1])],
              "mean_supply_voltage_v": float(voltage.mean()), "min_supply_voltage_v": float(voltage.min()),
              "measured_power_w": float(means["electrical"].sum()), "measured_energy_j": float(means["electrical"].sum() * span),
              "raw_vi_power_w": float(raw.sum())}
    for k, v in means.items():
        record[f"measured_{k}_power_per_joint_w"] = {n: float(x) for n, x in zip(joint_names, v)}
        record[f"measured_{k}_power_w"] = float(v.sum())
    return record


_SIMULATED = {}


def simulated_rig_energy(species_name, rig):
    """The same drive simulated (``fishdrake simulate``'s tethered species scenario, the
    rig's gains and link lengths, in water): its energy account's electrical input (per
    joint), losses and shaft power [W], the same definitions as ``measured_energy``.
    Cached per species and rig; None (with the reason) if the simulation cannot run."""
    key = (species_name, tuple((j.p_gain, j.i_gain, j.d_gain) for j in rig.joints), tuple(rig.link_lengths_m))
    if key in _SIMULATED:
        return _SIMULATED[key]
    from fishdrake.scenario import load_scenario
    from fishdrake.simulate import minimum_duration_s, run

    try:
        gains = {f"{k}_gains": [getattr(j, f"{k}_gain") for j in rig.joints] for k in ("p", "i", "d")}
        text = "{" + ", ".join(f"{k}: {v}" for k, v in gains.items()) + "}"
        scenario = load_scenario(scenario_name=species_name,
                                 scenario_text=f"{{servo: {text}, tail: {{link_lengths_m: {list(rig.link_lengths_m)}}}}}")
        scenario = load_scenario(scenario_name=species_name, scenario_text=(
            f"{{duration_s: {minimum_duration_s(scenario):.6g}, servo: {text}, "
            f"tail: {{link_lengths_m: {list(rig.link_lengths_m)}}}}}"))
        result = run(scenario)
        account = result.summary.energy
        value = {"scenario": f"{species_name} (tethered, in water; fishdrake simulate, 12 V)",
                 "electrical_power_w": account["electrical_power_w"],
                 "electrical_power_per_joint_w": dict(zip(rig.joint_names, account["electrical_power_per_joint_w"])),
                 **{f"{k}_power_w": account[f"{k}_power_w"] for k in ("copper", "friction", "standby", "mechanical")}}
    except Exception as error:  # the comparison must never cost the rig's own record
        value = {"unavailable": f"{type(error).__name__}: {error}"}
    _SIMULATED[key] = value
    return value


def _versions():
    out = {}
    for name in ("dynamixel_sdk", "pydrake", "numpy", "serial"):
        try:
            module = __import__(name)
            out[name] = getattr(module, "__version__", "unknown")
        except Exception:
            out[name] = None
    try:
        from importlib.metadata import version
        out["dynamixel_sdk"] = version("dynamixel-sdk")
        out["drake"] = version("drake")
    except Exception:
        pass
    return out


def _say(text, err=False):
    print(text, file=sys.stderr if err else sys.stdout, flush=True)


def main(args, restore_signals=True):
    """Runs the rig with the parsed arguments of ``hw/run_tail.py`` (``args``, an
    ``argparse.Namespace``); returns the exit status. ``restore_signals=False`` (the
    command line) keeps ignoring stop signals after the run, until the process has
    exited."""
    from fishdrake.hardware.shutdown import StopRequested, StopSignals
    stop = StopSignals(note=lambda text: _say(f"run_tail: {text}", err=True), restore=restore_signals)
    with stop:
        try:
            return run(args, stop)
        except StopRequested as signal_:
            _say(f"run_tail: {signal_.name} before the run started: nothing moved", err=True)
            return EXIT_CODES["interrupted"]


def validate(args):
    """Everything checked before anything opens: (rig, species, source, faults)."""
    from fishdrake.hardware import control_table as ct
    from fishdrake.hardware.rig import check_joint_trajectory, load_rig, validate_rig
    from fishdrake.species import get_species
    from fishdrake.trajectory_source import WaveTrajectorySource

    species = get_species(args.species)
    if not (args.duration > 0 and math.isfinite(args.duration)):
        raise ValueError(f"--duration {args.duration} must be a positive number of seconds")
    if args.duration > MAX_DURATION_S:
        raise ValueError(f"--duration {args.duration:g} s is too long; allowed: up to {MAX_DURATION_S:g} s "
                         f"(the drive spline is built for the whole run: ~0.3 GiB of memory per hour)")
    if args.port is not None and not args.port:
        raise ValueError("--port is empty; give the servo bus device (e.g. /dev/ttyUSB0), or leave --port out "
                         "to use the rig file's port")
    if args.port and args.dry_run:
        raise ValueError(f"--port {args.port}: a dry run starts its own servo-bus emulator and drives no "
                         "port; leave --port out (or drop --dry-run to drive that port)")
    dry_baud = getattr(args, "dry_run_baud", DRY_RUN_BAUD)
    if dry_baud != DRY_RUN_BAUD and not args.dry_run:
        raise ValueError(f"--dry-run-baud {dry_baud}: only for --dry-run (the rig file sets the rig's baud)")
    if dry_baud and dry_baud not in ct.SUPPORTED_BAUDS:
        raise ValueError(f"--dry-run-baud {dry_baud} is not supported; allowed: 0 (the rig file's) or "
                         f"{', '.join(str(b) for b in ct.SUPPORTED_BAUDS)}")
    rig = load_rig(args.rig)
    if args.port:
        try:
            rig = validate_rig(dataclasses.replace(rig, port=args.port))
        except ValueError as error:
            raise ValueError(f"--port {args.port}: {error}") from None
    if args.inject and not args.dry_run:
        raise ValueError("--inject is for --dry-run only")
    if args.load_cell_port is not None:
        if args.dry_run:
            raise ValueError(f"--load-cell-port {args.load_cell_port}: a dry run starts its own load-cell "
                             "emulator; leave --load-cell-port out (or use --no-load-cell)")
        if not args.load_cell_port:
            raise ValueError("--load-cell-port is empty; give the device, or use --no-load-cell")
        try:
            rig = validate_rig(dataclasses.replace(
                rig, load_cell=dataclasses.replace(rig.load_cell, port=args.load_cell_port)))
        except ValueError as error:
            raise ValueError(f"--load-cell-port {args.load_cell_port}: {error}") from None
    if args.no_load_cell:
        rig = dataclasses.replace(rig, load_cell=dataclasses.replace(rig.load_cell, port=""))
    if not args.dry_run:
        check_ports_exist(rig, args)
    faults = [parse_fault(text, rig.ids) for text in args.inject]
    if args.no_load_cell and any(kind in CELL_FAULTS for kind, _, _ in faults):
        raise ValueError("--inject: a load-cell fault needs the load cell; leave --no-load-cell out")
    source = WaveTrajectorySource(species.drive, ramp_s=RAMP_S)
    if species.drive.num_joints != len(rig.joints):
        raise ValueError(f"species {species.name!r} drives {species.drive.num_joints} joints; "
                         f"the rig has {len(rig.joints)}")
    times = np.arange(0.0, RAMP_S + species.drive.period_s, 1e-3)
    states = np.array([source.state_at(t) for t in times])
    n = species.drive.num_joints
    check_joint_trajectory(states[:, :n], states[:, n:], rig)
    if not args.dry_run:
        check_ports_free(rig)
    check_output(args.out, args.duration, rig)
    return rig, species, source, faults


def check_output(out, duration_s, rig):
    """Refuses (ValueError, one line) an output folder that cannot take the run: not a
    folder, not creatable, not writable (read-only file system, permissions), or with
    less free space than the whole log can take. Creates ``out`` if needed."""
    path = pathlib.Path(out)
    if path.exists() and not path.is_dir():
        raise ValueError(f"--out {out}: is a file, not a folder; give a folder for the run folders")
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path, prefix=".fishdrake-probe-") as probe:  # unnamed (O_TMPFILE) on Linux
            probe.write(b"x" * 4096)
            probe.flush()
            os.fsync(probe.fileno())
    except OSError as error:
        reason = {errno.EROFS: "is on a read-only file system", errno.EACCES: "is not writable (permission denied)",
                  errno.EPERM: "is not writable (not permitted)", errno.ENOSPC: "has no space left",
                  errno.ENOTDIR: "has a file where a folder should be"}.get(error.errno, f"cannot be written: {error}")
        raise ValueError(f"--out {out}: {reason}; give a writable folder") from None
    columns = 4 + 5 * len(rig.joints) + 3
    needed = duration_s / rig.control_period_s * columns * ROW_BYTES_MAX + 2 ** 20
    free = shutil.disk_usage(path).free
    if needed > free:
        raise ValueError(f"--out {out}: {free / 2 ** 20:.1f} MiB free, but a {duration_s:g} s log at "
                         f"{1 / rig.control_period_s:g} Hz can take up to {needed / 2 ** 20:.1f} MiB; free some "
                         f"space, shorten --duration or choose another folder")


def _missing_device(port):
    """True for a device path that is not there (a name that is not a path, such as
    Windows' COM3, is left to the port's own open)."""
    return port.startswith("/") and not os.path.exists(port)


def check_ports_exist(rig, args):
    """Refuses a servo or load-cell port that does not exist, naming which it is and
    where it came from, before a run folder is made."""
    if _missing_device(rig.port):
        where = "--port" if args.port else f"port in {args.rig}"
        raise ValueError(f"servo port {rig.port!r} ({where}) does not exist; give the U2D2's device "
                         "(ls /dev/ttyUSB*) or the servo-bus path that `fishdrake emulate-bus` prints")
    port = rig.load_cell.port
    if port and _missing_device(port):
        where = "--load-cell-port" if args.load_cell_port else f"load_cell.port in {args.rig}"
        raise ValueError(f"load-cell port {port!r} ({where}) does not exist; give the Arduino's device "
                         "(ls /dev/ttyACM*) or the load-cell path that `fishdrake emulate-bus --load-cell` "
                         "prints with --load-cell-port DEVICE, or run without one with --no-load-cell")


def check_ports_free(rig):
    """Refuses a servo or load-cell port another process holds, naming it (``portlock``;
    the device layer's own lock guards the run itself)."""
    from fishdrake.hardware.portlock import check_free
    check_free(rig.port, "servo port")
    if rig.load_cell.port:
        check_free(rig.load_cell.port, "load-cell port")


def _is_pseudo_terminal(port):
    """A pty (/dev/pts/N, or a link to one): what the emulators open; a U2D2 or an
    Arduino Uno is a USB serial device (/dev/ttyUSB*, /dev/ttyACM*)."""
    if not port:
        return False
    real = os.path.realpath(port)
    return real.startswith("/dev/pts/") or real.startswith("/dev/ttys") or real == "/dev/ptmx"


def emulation_record(rig, dry_run):
    """metadata/summary ``emulated``: which devices were emulators, and how that is known."""
    if dry_run:
        return {"servo_bus": True, "load_cell": bool(rig.load_cell.port),
                "how": "run_tail.py --dry-run started its own emulators"}
    bus, cell = _is_pseudo_terminal(rig.port), _is_pseudo_terminal(rig.load_cell.port)
    ptys = [f"{what} {port}" for what, port, flag in (("servo bus", rig.port, bus),
                                                       ("load cell", rig.load_cell.port, cell)) if flag]
    how = (f"{' and '.join(ptys)} {'is a pseudo-terminal' if len(ptys) == 1 else 'are pseudo-terminals'}, "
           "as the emulators of fishdrake emulate-bus open" if ptys else "serial devices, not pseudo-terminals")
    return {"servo_bus": bus, "load_cell": cell, "how": how}


def run(args, stop):
    """One rig run from parsed arguments: validates the rig and the drive before any motion, drives
    the tail in real time while logging every sample, and on any way out turns the torque off and
    writes ``summary.json``. ``stop``: the run's ``StopSignals`` (Ctrl-C, SIGTERM, SIGHUP).
    Returns the exit status (``EXIT_CODES``)."""
    try:
        rig, species, source, faults = validate(args)
    except ValueError as error:
        _say(f"run_tail: refused before any motion: {error}", err=True)
        return EXIT_CODES["refused"]
    emulators = []
    held = []  # the run folder's lock, released however the run ends
    try:
        if args.dry_run:
            rig = _start_emulators(rig, emulators, faults, with_load_cell=not args.no_load_cell,
                                   species_name=species.name, baud=getattr(args, "dry_run_baud", DRY_RUN_BAUD))
        return _run_validated(args, rig, species, source, emulators, stop, held)
    finally:
        for fd in held:
            os.close(fd)
        for emulator in reversed(emulators):
            emulator.stop()


def _start_emulators(rig, emulators, faults, with_load_cell=True, species_name="", baud=DRY_RUN_BAUD):
    from fishdrake.scenarios import lighthill_virtual_mass
    from fishdrake.hardware.emulator import ServoBusEmulator
    from fishdrake.hardware.loadcell import LoadCellCalibration, LoadCellEmulator
    from fishdrake.hardware.rig import give_up_time_s
    from fishdrake.kinematics import planar_chain_velocities

    baud = baud or rig.baud
    bus_emulator = ServoBusEmulator(ids=rig.ids, baud=baud, wake_s=DRY_RUN_EMULATOR_WAKE_S).start()
    emulators.append(bus_emulator)
    # The emulated load cell reads the tip's reactive thrust (m/2)·ẏ² with the m the
    # summary and `fishdrake analyze` use, so a dry run's figures are on the rig's scale.
    m, _ = lighthill_virtual_mass(species_name, rig.fin_width_m)

    def reactive_thrust():
        v = planar_chain_velocities(bus_emulator.angles_rad(), bus_emulator.velocities_rad_s(),
                                    rig.link_lengths_m)[-1, 1]
        return 0.5 * m * v * v

    load_cell = rig.load_cell
    if with_load_cell:
        if not load_cell.counts_per_newton:
            load_cell = LoadCellCalibration(84000.0, 2.2e5, math.nan).to_config(load_cell)
        cell_emulator = LoadCellEmulator(reactive_thrust, load_cell.offset_counts,
                                         load_cell.counts_per_newton * load_cell.thrust_sign).start()
        emulators.append(cell_emulator)
        load_cell = dataclasses.replace(load_cell, port=cell_emulator.device_path,
                                        stall_s=max(load_cell.stall_s, DRY_RUN_CELL_STALL_S))
        cell_text = (f"load-cell emulator on {cell_emulator.device_path} (a stall past {load_cell.stall_s:g} s; the "
                     f"rig file's {rig.load_cell.stall_s:g} s)")
    else:
        load_cell = dataclasses.replace(load_cell, port="")
        cell_text = "no load cell (--no-load-cell)"
    bus_emulator.scheduled_faults = faults
    # The emulated servos are a thread of this process: on a busy host they answer when
    # they get the CPU, which a real servo does not need. Give them time, so that a
    # dry run's faults are the injected ones, not the host's load.
    # The bus watchdog then has to outlast those waits (the rig file's value if longer).
    reply_timeout_s = max(rig.reply_timeout_s, DRY_RUN_REPLY_TIMEOUT_S)
    watchdog_s = max(rig.bus_watchdog_s, DRY_RUN_WATCHDOG_S) if rig.bus_watchdog_s else 0.0
    tolerance_s = max(rig.realtime_tolerance_s, DRY_RUN_REALTIME_TOLERANCE_S)
    dry = dataclasses.replace(rig, port=bus_emulator.device_path, load_cell=load_cell, baud=baud,
                              reply_timeout_s=reply_timeout_s, bus_watchdog_s=watchdog_s,
                              realtime_tolerance_s=tolerance_s)
    baud_text = (f"{baud} baud (the rig file's {rig.baud} baud cycle is "
                 f"{_cycle_ms(rig):.0f} ms of the {rig.control_period_s * 1e3:g} ms period on the wire; "
                 f"--dry-run-baud 0 keeps it)" if baud != rig.baud else f"{baud} baud (the rig file's)")
    print(f"dry run: servo bus emulator on {bus_emulator.device_path} at {baud_text}, {cell_text}; "
          f"control period {rig.control_period_s * 1e3:g} ms; replies waited for up to {reply_timeout_s} s, "
          f"a silent bus given up within {give_up_time_s(dry):.1f} s; lateness behind real time tolerated up "
          f"to {tolerance_s:g} s (the rig file's {rig.realtime_tolerance_s:g} s: this host's CPU is shared)")
    return dry


def _cycle_ms(rig):
    from fishdrake.hardware.rig import estimated_cycle_time_s
    return estimated_cycle_time_s(rig) * 1e3


def _arm_faults(emulators, faults):
    bus_emulator = emulators[0]
    cell = emulators[1] if len(emulators) > 1 else None
    actions = {
        "drop": lambda i: bus_emulator.drop_replies(2, i),
        "corrupt": lambda i: bus_emulator.corrupt_replies(1, i),
        "late": lambda i: bus_emulator.delay_replies(1, LATE_REPLY_S, i),
        "silent": lambda i: bus_emulator.set_silent(i),
        "hwerror": lambda i: bus_emulator.inject_hardware_error(i),
        "vanish": lambda i: bus_emulator.vanish(),
        "reboot": lambda i: bus_emulator.reboot_servo(i),
        "limp": lambda i: bus_emulator.drop_torque(i),
        "cellstall": lambda seconds: cell.stall(seconds),
        "celldisconnect": lambda _: cell.disconnect(),
        "celljoin": lambda _: cell.join_next(),
        "cellsaturate": lambda _: cell.saturate(1),
        "celldowngrade": lambda _: cell.downgrade(),
    }
    timers = []
    for kind, arg, at in faults:
        timer = threading.Timer(at, actions[kind], args=(arg,))
        timer.daemon = True
        timer.start()
        timers.append(timer)
    return timers


def _torque_text(bus):
    if bus.torque_off_acknowledged:
        return f"torque off (acknowledged by servos {sorted(bus.torque_off_ids)}), port released"
    if not bus.torque_on and not bus.torque_off_ids and not bus.is_open and bus.cycles == 0 and bus.port is None:
        return "the bus never opened: torque was not switched on"
    return bus.torque_text() + ", port released"


def fault_record(error, bus=None):
    """The summary's ``faults.ended_by`` for the exception that ended a run."""
    from fishdrake.hardware.device import BusFault
    from fishdrake.hardware.loadcell import LoadCellFault
    if isinstance(error, BusFault):
        record = {"kind": error.kind, "servo_ids": list(error.servo_ids)}
        if bus is not None:
            record["joints"] = [bus.names[bus.ids.index(i)] for i in error.servo_ids if i in bus.ids]
    elif isinstance(error, LoadCellFault):
        record = {"kind": error.kind}
    elif isinstance(error, OSError):
        record = {"kind": "disk", "errno": errno.errorcode.get(error.errno, error.errno)}
    else:
        record = {"kind": type(error).__name__}
    for key in ("t_s", "verified_t_s"):
        if getattr(error, key, None) is not None:
            record[key] = float(getattr(error, key))
    return record


def _run_validated(args, rig, species, source, emulators, stop, held):
    """The run once everything checkable is checked: the run folder, the drive in real time
    (``_drive``), torque off and the ports closed on every way out (``_RigSession.shut_down``),
    then the summary (``_finish``). Returns the exit status."""
    from fishdrake.hardware.device import BusFault, TailBus
    from fishdrake.hardware.interface import RealtimeFault
    from fishdrake.hardware.loadcell import LoadCellFault
    from fishdrake.hardware.portlock import PortBusy
    from fishdrake.hardware.shutdown import StopRequested

    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y%m%dT%H%M%S.%fZ")
    folder = pathlib.Path(args.out) / f"{stamp}_{species.name}{'_dry' if args.dry_run else ''}"
    try:
        log, metadata = _make_run_folder(folder, args, rig, species, emulators, stamp, held)
    except OSError as error:
        _say(f"run_tail: refused before any motion: --out {args.out}: cannot write the run folder {folder}: "
             f"{error.strerror or error}", err=True)
        return EXIT_CODES["refused"]
    _say(f"run folder: {folder}")

    session = _RigSession(TailBus.from_rig(rig, log=_say), log, stop)
    status, message, ended_by = "completed", "", None

    def interrupted(signal_):
        who = "Ctrl-C: stopped by the user" if signal_.name == "SIGINT" else f"{signal_.name}: stopped by a signal"
        return "interrupted", who

    try:
        try:
            _drive(session, args, rig, species, emulators)
        except StopRequested as signal_:
            status, message = interrupted(signal_)
        except (BusFault, LoadCellFault) as fault:
            status, message, ended_by = "fault", str(fault), fault_record(fault, session.bus)
        except RealtimeFault as late:
            status, message = "late", str(late)
        except PortBusy as error:  # another process took the port since the check
            status, message = "refused", f"{error}; nothing moved"
        except OSError as error:  # the disk: samples.csv could not be written
            status = "fault"
            message = (f"writing {log.path} failed: {error.strerror or error}; the run was stopped "
                       f"({log.count} whole rows kept)")
            ended_by = fault_record(error)
        except ValueError as error:  # a port that exists but does not open, a refused baud: nothing moved
            status, message = "refused", f"{error}; nothing moved"
        except RuntimeError as error:  # a fault raised inside a Drake callback may arrive wrapped
            status, message = "fault", str(error)
        finally:
            session.shut_down()
    except StopRequested as signal_:  # the first signal landed as the shutdown began
        status, message = interrupted(signal_)
        session.shut_down()
    return _finish(session, rig, species, folder, stamp, metadata, status, message, ended_by)


def _make_run_folder(folder, args, rig, species, emulators, stamp, held):
    """Creates the run folder, takes its lock (held while the run writes: ``analyze`` tells
    a run in progress from one that died; appended to ``held``), opens samples.csv and writes
    metadata.json first. Returns (the sample log, the metadata). OSError when it cannot."""
    drive = species.drive
    folder.mkdir(parents=True, exist_ok=False)
    lock = lock_output_folder(folder, flag="run folder")
    if lock is not None:
        held.append(lock)
    log = SampleLog(folder / "samples.csv", rig.joint_names)
    metadata = {
        "species": species.name, "started_utc": stamp, "dry_run": args.dry_run,
        "emulated": emulation_record(rig, args.dry_run),
        "duration_s": args.duration, "ramp_s": RAMP_S, "argv": sys.argv,
        "injected_faults": [list(f) for f in getattr(emulators[0], "scheduled_faults", [])] if emulators else [],
        "drive": {"amplitudes_rad": drive.amplitudes_rad.tolist(), "phases_rad": drive.phases_rad.tolist(),
                  "frequency_hz": np.atleast_1d(drive.frequency_hz).tolist(),
                  "offsets_rad": drive.offsets_rad.tolist()},
        "rig": dataclasses.asdict(rig), "columns": log.columns, "versions": _versions(),
    }
    write_json_atomic(folder / "metadata.json", metadata, indent=2, default=str)
    return log, metadata


class _RigSession:
    """What a rig run holds open: the servo bus, the load cell's reader and monitor, the
    hardware interface and the sample log; ``shut_down`` closes them all (torque off first),
    whatever was opened by then."""

    def __init__(self, bus, log, stop):
        self.bus, self.log, self.stop = bus, log, stop
        self.reader = self.monitor = self.interface = None

    def shut_down(self):
        self.stop.stopping = True  # from here on a signal is noted, not raised
        self.bus.close()
        if self.reader is not None:
            self.reader.close()
        self.log.close()


def _open_load_cell(session, rig):
    """The load cell's reader (kept on ``session`` as soon as it is open, so a shutdown
    closes it) and its first reading within ``FIRST_READING_S``; then its monitor."""
    from fishdrake.hardware.loadcell import LoadCellCalibration, LoadCellMonitor, LoadCellReader

    calibration = LoadCellCalibration.from_config(rig.load_cell) if rig.load_cell.counts_per_newton else None
    if calibration is None:
        _say("load cell not calibrated: thrust is logged as NaN (run fishdrake calibrate-load-cell)")
    jump = rig.load_cell.max_jump_n * abs(rig.load_cell.counts_per_newton)
    session.reader = LoadCellReader(rig.load_cell.port, rig.load_cell.baud, calibration,
                                    max_jump_counts=jump, warn=lambda text: _say(f"warning: {text}")).open()
    try:
        session.reader.wait_for_samples(1, FIRST_READING_S)
    except ValueError as error:
        raise ValueError(f"{error}: is the Arduino running hx711_loadcell.ino?") from None
    session.monitor = LoadCellMonitor(session.reader, rig.load_cell.stall_s, rig.load_cell.stall_action)


def _drive(session, args, rig, species, emulators):
    """The load cell opened, the bus started (torque off), the swim diagram with the rig in
    the tail station's place built, torque on, then the drive in real time to
    ``args.duration``; raises whatever ends it early (the caller shuts down)."""
    from fishdrake.hardware.interface import HardwareTailInterface, MakeRealtimeSimulator
    from pydrake.systems.analysis import ApplySimulatorConfig, SimulatorConfig

    from fishdrake.scenario import HardwareTail, Scenario
    from fishdrake.station import MakeSwimDiagram

    if rig.load_cell.port:
        _open_load_cell(session, rig)
    session.bus.open(torque=False)
    # The same swim diagram as in simulation, with the rig in the tail station's place:
    # the swim dynamics turn the load cell's thrust into a forward-speed estimate.
    scenario = Scenario(species=species.name, trajectory="harmonic", duration_s=args.duration,
                        ramp_s=RAMP_S, driver=HardwareTail(control_period_s=rig.control_period_s))
    session.interface = HardwareTailInterface(session.bus, session.monitor, rig.control_period_s, session.log,
                                              rig.realtime_tolerance_s, rig.realtime_action)
    swim = MakeSwimDiagram(scenario, station=session.interface)
    simulator = MakeRealtimeSimulator(swim.diagram)
    # Fixed steps at the control period for the swim state: the load cell's thrust
    # arrives as a staircase, which an error-controlled integrator would chase.
    ApplySimulatorConfig(SimulatorConfig(integration_scheme="runge_kutta2", max_step_size=rig.control_period_s,
                                         use_error_control=False, target_realtime_rate=1.0), simulator)
    # Watchdog armed, then torque on; the first control update follows at once.
    session.bus.enable_torque()
    simulator.Initialize()  # real-time pacing counts from here
    if emulators:
        _arm_faults(emulators, emulators[0].scheduled_faults)
    # In one-second chunks, emptying the diagram's loggers after each: samples.csv
    # is the record, so memory stays flat however long the run.
    context = simulator.get_mutable_context()
    t = 0.0
    while t < args.duration:
        t = min(args.duration, t + 1.0)
        simulator.AdvanceTo(t)
        for logger in swim.loggers.values():
            logger.FindMutableLog(context).Clear()


def _finish(session, rig, species, folder, stamp, metadata, status, message, ended_by):
    """After the shutdown: a run that fell behind real time marked degraded, the suspect rows
    flagged, how it ended said, and the summary computed from samples.csv, written and
    printed. Returns the exit status."""
    from fishdrake.hardware.rig import give_up_time_s, servo_check_interval_s

    bus, log, interface = session.bus, session.log, session.interface
    if status == "completed" and interface is not None and interface.late_updates:
        status = "degraded"
        message = (f"{interface.late_updates} control updates ran more than {rig.realtime_tolerance_s} s "
                   f"behind real time (worst {interface.max_lateness_s:.3f} s): the rig was driven slower "
                   f"than the drive's frequency")
    torque = _torque_text(bus)
    suspect = None
    if ended_by and "verified_t_s" in ended_by and "t_s" in ended_by:
        suspect = [ended_by["verified_t_s"], ended_by["t_s"]]
        try:
            marked = flag_suspect_rows(log.path, *suspect)
            if marked:
                log.flag_rows["suspect"] = marked
        except OSError as error:  # the rows are on disk as written; the span is in the summary
            _say(f"run_tail: could not mark the suspect rows in {log.path}: {error.strerror or error}", err=True)
    if status != "completed":
        _say(f"run_tail: {status}: {message}; {torque}; {log.count} samples kept in "
             f"{folder / 'samples.csv'}", err=True)
    else:
        _say(f"run_tail: {torque}")
    try:
        summary = summarize(log.path, rig, species.drive.period_s, RAMP_S, status, message, species.name)
    except Exception as error:  # the samples are on disk; say why the figures are missing
        summary = {"status": status, "message": message, "samples": log.count,
                   "summary_error": f"{type(error).__name__}: {error}"}
        _say(f"run_tail: could not summarize {log.path}: {error}", err=True)
    summary["exit_code"] = EXIT_CODES[status]
    summary["emulated"] = metadata["emulated"]
    summary["torque_off"] = {"acknowledged_by": sorted(bus.torque_off_ids),
                             "all_acknowledged": bus.torque_off_acknowledged,
                             "states": {str(i): state for i, state in bus.torque_states().items()}}
    summary["faults"] = {"ended_by": ended_by, "rows_flagged": dict(log.flag_rows)}
    if suspect is not None:
        summary["faults"]["suspect_rows_t_s"] = suspect
    summary["load_cell"] = session.monitor.report() if session.monitor is not None else None
    summary["bus"] = {"cycles": bus.cycles, "failed_cycles": bus.failed_cycles, "retries": bus.retries,
                      "stale_replies_discarded": bus.stale_replies,
                      "servo_check_interval_s": servo_check_interval_s(rig),
                      "give_up_time_s": give_up_time_s(rig)}
    summary["signals_received"] = [signal.Signals(s).name for s in session.stop.received]
    summary["run_folder"] = str(folder)
    summary["summary_file"] = _write_summary(summary, folder, stamp)
    _print_summary(summary)
    return EXIT_CODES[status]


def _write_summary(summary, folder, stamp):
    """Writes summary.json in the run folder, else in the temporary folder; returns
    where it went (None if nowhere), saying so on stdout when not in the run folder."""
    text = json.dumps(summary, indent=2)
    first_error = None
    for path in (folder / "summary.json", pathlib.Path(tempfile.gettempdir()) / f"fishdrake-summary-{stamp}.json"):
        try:
            write_text_atomic(path, text)
            if first_error is not None:
                _say(f"run_tail: summary.json could not be written in {folder} ({first_error}); written to {path}")
            return str(path)
        except OSError as error:
            first_error = first_error or (error.strerror or str(error))  # the old file (if any) is intact
    _say(f"run_tail: summary.json could not be written anywhere ({first_error}); it is only in the output below")
    return None


def _print_summary(s):
    def mn(value):
        return "n/a" if value is None else f"{value * 1e3:.2f} mN"
    print(f"run {s['status']}: {s['samples']} samples"
          + (f" over {s['duration_s']:.2f} s, {s['periods_used']} whole periods" if "duration_s" in s else ""))
    faults = s.get("faults") or {}
    ended = faults.get("ended_by")
    if ended:
        where = ", ".join(ended.get("joints") or [])
        when = f" at t = {ended['t_s']:.3f} s" if "t_s" in ended else ""
        print(f"  fault: {ended['kind']}{' (' + where + ')' if where else ''}{when}: {s['message']}")
        if "suspect_rows_t_s" in faults:
            a, b = faults["suspect_rows_t_s"]
            print(f"  the servo was last seen holding torque at t = {a:.3f} s: rows from then to {b:.3f} s "
                  f"may show it limp")
    if faults.get("rows_flagged"):
        print("  rows flagged: " + ", ".join(f"{k} {v}" for k, v in sorted(faults["rows_flagged"].items())))
    cell = s.get("load_cell")
    if cell:
        lines, readings = cell["lines"], cell["readings"]
        print(f"  load cell: protocol {cell['protocol']}, {cell['samples']} readings, oldest reading in a row "
              f"{cell['max_age_s']:.2f} s, stalls {cell['stall_events']}"
              f"{', DISCONNECTED' if cell['disconnected'] else ''}; rejected: {lines['bad_checksum']} bad checksum, "
              f"{lines['garbled']} garbled, {readings['jump_rejected']} implausible jumps; {lines['lost']} lines "
              f"lost, {readings['saturated']} saturated, {lines['old_format']} old-format lines")
    if "realtime" in s:
        rt = s["realtime"]
        late = rt["lateness_s"]
        rate = "n/a" if rt["achieved_rate_hz"] is None else f"{rt['achieved_rate_hz']:.1f} Hz"
        print(f"  control rate: {rate} of {rt['target_rate_hz']:.1f} Hz, {rt['overruns']} overrun periods; "
              f"behind real time: p50 {late['p50'] * 1e3:.1f} ms, p99 {late['p99'] * 1e3:.1f} ms, "
              f"max {late['max'] * 1e3:.1f} ms")
        print(f"  measured mean thrust:           {mn(s['measured_mean_thrust_n'])}")
        print(f"  Lighthill (measured tip motion): {mn(s['lighthill_mean_thrust_n'])}")
        for name, e in s["tracking_error"].items():
            print(f"  tracking error {name}: RMS {e['rms_deg']:.2f}°, max {e['max_deg']:.2f}°")
        energy = s.get("energy") or {}
        if energy:
            sim = energy.get("simulated") or {}
            print(f"  electrical input (measured): {energy['measured_power_w']:.2f} W ({energy['measured_energy_j']:.1f} J "
                  f"over the window): copper {energy['measured_copper_power_w']:.2f}, friction "
                  f"{energy['measured_friction_power_w']:.2f}, standby {energy['measured_standby_power_w']:.2f}, shaft "
                  f"{energy['measured_mechanical_power_w']:.3f} W; supply {energy['mean_supply_voltage_v']:.2f} V (min "
                  f"{energy['min_supply_voltage_v']:.1f} V); raw Σ V·|I| {energy['raw_vi_power_w']:.2f} W")
            if "electrical_power_w" in sim:
                print(f"  electrical input (simulated, the same drive in water): {sim['electrical_power_w']:.2f} W: copper "
                      f"{sim['copper_power_w']:.2f}, friction {sim['friction_power_w']:.2f}, standby "
                      f"{sim['standby_power_w']:.2f}, shaft {sim['mechanical_power_w']:.3f} W")
            elif sim:
                print(f"  electrical input (simulated): {sim['unavailable']}")
    sys.stdout.flush()
