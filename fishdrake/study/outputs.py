"""The study's outputs: designs.csv/.json and validation.json written from the results
(``write_outputs``), their rows, and ``stored_study``, which reads back what an interrupted
study had finished from its stores (the solve and validation keys of ``solve`` and
``validation``). Above the solver, the validation and the answer it reports."""

import math

import numpy as np

from fishdrake.atomic_io import open_atomic, write_json_atomic
from fishdrake.study.answer import effective_links, idle_joints
from fishdrake.study.records import design_key, from_record
from fishdrake.study.batch import seeded_key, solve_key
from fishdrake.study.validation import validation_key


def _finite(value):
    return float(value) if value is not None and math.isfinite(value) else None


def design_rows(results):
    """One dict per optimum of ``results``: species, n_links, design, the lengths [m], the
    command sent to the servos (amplitudes and phases [rad] and [deg], offsets, frequency
    [Hz]) and the motion it produces, the servo gains (Dynamixel P, I, D), the figures and the
    verdict."""
    from fishdrake.study.servo_model import default_gains

    rows = []
    for r in results:
        for d in (r.designs if r.fits else []):
            c, motion, sent = d.check, d.drive, d.sent
            p, i, dd = (list(g) for g in zip(*(d.gains or default_gains(r.num_links))))
            rows.append(dict(
                species=r.species, n_links=r.num_links, design=d.label, objective=d.objective,
                s_sum_bound_m2=_finite(d.s_sum_bound_m2), lengths_m=c.lengths_m.tolist(), frequency_hz=d.frequency_hz,
                command_amplitudes_rad=sent.amplitudes_rad.tolist(), command_phases_rad=sent.phases_rad.tolist(),
                command_offsets_rad=sent.offsets_rad.tolist(),
                command_amplitudes_deg=np.rad2deg(sent.amplitudes_rad).tolist(),
                command_phases_deg=np.rad2deg(sent.phases_rad).tolist(),
                motion_amplitudes_rad=motion.amplitudes_rad.tolist(), motion_phases_rad=motion.phases_rad.tolist(),
                p_gains=p, i_gains=i, d_gains=dd, s_sum_m2=c.s_sum_m2, mean_thrust_n=c.mean_thrust_n,
                net_thrust_n=c.net_thrust_n, speed_m_s=c.speed_m_s, tethered_speed_m_s=_finite(c.tethered_speed_m_s),
                swimming_thrust_n=_finite(c.swimming_thrust_n), swimming_net_thrust_n=_finite(c.swimming_net_thrust_n),
                peak_torque_nm=c.peak_torque_nm.tolist(),
                peak_speed_rad_s=c.peak_speed_rad_s.tolist(), peak_motor_duty=c.peak_motor_duty.tolist(),
                binding=list(d.binding), solver_status=d.solver_status, solver_success=d.solver_success,
                verdict=d.verdict, virtual_mass_kg_m=r.virtual_mass_kg_m,
                s_sum_budget_m2=_finite(r.s_sum_budget_m2), line_margin=d.line_margin, min_pitch_m=_finite(r.min_pitch_m),
                idle_joints=list(idle_joints(d)), effective_links=effective_links(d), tip_rms_m_s=c.tip_rms_m_s,
                band_labels=list(r.band_labels),
                band_thrust_n=None if d.band_thrust_n is None else np.asarray(d.band_thrust_n).tolist(),
                band_speed_m_s=None if d.band_speed_m_s is None else np.asarray(d.band_speed_m_s).tolist()))
    return rows


#: The per-joint lists of ``design_rows`` and their CSV columns ({j}: the joint or link, 1-based).
_JOINT_COLUMNS = dict(lengths_m="length_{j}_m", command_amplitudes_rad="command_amplitude_{j}_rad",
                      command_phases_rad="command_phase_{j}_rad", command_offsets_rad="command_offset_{j}_rad",
                      command_amplitudes_deg="command_amplitude_{j}_deg", command_phases_deg="command_phase_{j}_deg",
                      motion_amplitudes_rad="motion_amplitude_{j}_rad", motion_phases_rad="motion_phase_{j}_rad",
                      p_gains="p_gain_{j}", i_gains="i_gain_{j}", d_gains="d_gain_{j}",
                      peak_torque_nm="peak_torque_{j}_nm", peak_speed_rad_s="peak_speed_{j}_rad_s",
                      peak_motor_duty="peak_motor_duty_{j}")


def csv_columns(rows):
    """The rows flattened for a CSV file: per-joint lists become one column per joint
    (``_JOINT_COLUMNS``; empty beyond a design's N), the binding constraints one "; " list."""
    width = max((len(r["lengths_m"]) for r in rows), default=0)
    flat = []
    for row in rows:
        out = {}
        for key, value in row.items():
            if key in _JOINT_COLUMNS:
                for j in range(width):
                    out[_JOINT_COLUMNS[key].format(j=j + 1)] = value[j] if j < len(value) else None
            elif key == "binding":
                out[key] = "; ".join(value)
            else:
                out[key] = value
        flat.append(out)
    return flat


def validation_rows(results):
    """One dict per validated optimum for ``validation.json``: species, n_links, design, the
    thrust's and speed's errors of the swim diagram against the study [%] and the cause of a
    miss ("" within tolerance)."""
    rows = []
    for r in results:
        for d in (r.designs if r.fits else []):
            v = d.validation
            if v is None:
                continue
            rows.append(dict(species=r.species, n_links=r.num_links, design=d.label, objective=d.objective,
                             thrust_error_percent=v.thrust_difference * 100,
                             net_thrust_error_percent=v.net_thrust_difference * 100,
                             speed_error_percent=v.speed_difference * 100,
                             tracked_thrust_error_percent=v.tracked_thrust_difference * 100,
                             predicted_thrust_n=v.predicted_lighthill_thrust_n, simulated_thrust_n=v.lighthill_thrust_n,
                             predicted_net_thrust_n=v.predicted_net_thrust_n, simulated_net_thrust_n=v.net_thrust_n,
                             predicted_speed_m_s=v.predicted_speed_m_s, simulated_speed_m_s=v.speed_m_s,
                             free_speed_error_percent=_finite(v.free_speed_error_percent),
                             predicted_free_speed_m_s=_finite(v.predicted_free_speed_m_s),
                             simulated_free_speed_m_s=_finite(v.free_speed_m_s), free_converged=v.free_converged,
                             free_within_tolerance=v.free_within_tolerance, free_wall_time_s=_finite(v.free_wall_time_s),
                             amplitude_ratio=[_finite(a) for a in v.amplitude_ratio],
                             phase_lag_deg=[_finite(a) for a in v.phase_lag_deg],
                             within_tolerance=v.within_tolerance, cause=v.reason, wall_time_s=v.wall_time_s))
    return rows


def write_outputs(results, folder, partial=False):
    """designs.json and designs.csv (every optimum, unrounded), and validation.json where any
    optimum was validated, in ``folder``; each JSON file says whether the study is
    ``partial`` (interrupted: only the finished designs). Returns the paths written."""
    import csv
    import pathlib

    folder = pathlib.Path(folder)
    rows = design_rows(results)
    paths = [folder / "designs.json", folder / "designs.csv"]
    write_json_atomic(paths[0], dict(partial=bool(partial), designs=rows), indent=1, allow_nan=True)
    flat = csv_columns(rows)
    with open_atomic(paths[1]) as f:
        fields = list(dict.fromkeys(k for row in flat for k in row))
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        for row in flat:
            writer.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in row.items()})
    checked = validation_rows(results)
    if checked:
        paths.append(folder / "validation.json")
        write_json_atomic(paths[-1], dict(partial=bool(partial), validations=checked), indent=1, allow_nan=True)
    return paths


def stored_study(folder, species_names, link_counts, options, validation_options=None):
    """The designs of this study (these species, N and options: ``solve_key``) that
    ``folder``'s stores hold, in species × N order, with the validation runs stored for
    them attached (``validation_key`` of ``validation_options``; None: any run of the
    design): what an interrupted study had finished."""
    import pathlib

    from fishdrake.executor import ResultStore

    folder = pathlib.Path(folder)
    designs = ResultStore(folder / "designs.jsonl").records()[0]
    runs = ResultStore(folder / "validations.jsonl").records()[0]
    results = []
    for name in species_names:
        for n in link_counts:
            key = solve_key(name, n, options)
            record = designs.get(seeded_key(key), designs.get(key))  # seeded from N − 1 where that round finished
            if record is None:
                continue
            result = from_record(record["result"])
            for d in (result.designs if result.fits else []):
                key = design_key(name, d) if validation_options is None else validation_key(name, d,
                                                                                            validation_options)
                found = [r for k, r in runs.items() if k == key or k.startswith(key + ":")]
                if found:
                    d.validation = from_record(found[-1]["result"])
            results.append(result)
    return results
