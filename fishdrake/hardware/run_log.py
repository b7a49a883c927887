"""A rig run's records: ``samples.csv`` written row by row as it is measured (``SampleLog``),
the rows a late-found fault makes suspect, and the summary computed from the file
afterwards (real-time figures, thrust, tracking, the measured energy account beside the
same drive simulated), written atomically and printed. ``fishdrake.hardware.run`` drives
the rig and calls these; the module docstring there says what each file holds."""

import csv
import errno
import io
import json
import math
import os
import pathlib
import sys
import tempfile

import numpy as np

from fishdrake.atomic_io import open_atomic, write_text_atomic


def _say(text, err=False):
    """One line of the run's own output (stdout, or stderr with ``err``), flushed."""
    print(text, file=sys.stderr if err else sys.stdout, flush=True)


OVERRUN_FRACTION = 0.1  # an update later than (1 + this) periods after the previous one is an overrun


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
