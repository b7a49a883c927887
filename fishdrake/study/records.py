"""The study's results as plain JSON-able data and back: what a resumed study reads from its
store (``fishdrake.executor.ResultStore``), and what ``--out`` writes for a builder
(``design_rows``: one row per optimum, every number unrounded in SI units or the unit its
name says)."""

import dataclasses
import hashlib
import json
import math

import numpy as np

from fishdrake.atomic_io import open_atomic, write_json_atomic

from fishdrake.study.designs import DesignResult, OptimalDesign
from fishdrake.study.measures import DesignCheck
from fishdrake.study.validation import Validation
from fishdrake.waves import HarmonicDrive

_TYPES = {cls.__name__: cls for cls in (DesignResult, OptimalDesign, DesignCheck, HarmonicDrive, Validation)}


def to_record(value):
    """``value`` (a study result, a list of them, arrays, numbers) as JSON-able data: every
    dataclass of the study becomes {"type": name, field: …}, every array {"array": list}."""
    if dataclasses.is_dataclass(value) and type(value).__name__ in _TYPES:
        record = {"type": type(value).__name__}
        for field in dataclasses.fields(value):
            record[field.name] = to_record(getattr(value, field.name))
        return record
    if isinstance(value, np.ndarray):
        return {"array": value.tolist()}
    if isinstance(value, (list, tuple)):
        return [to_record(v) for v in value]
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return value.item()
    if value is None or isinstance(value, (str, bool, int, float)):
        return value
    raise TypeError(f"a study record cannot hold {type(value).__name__} ({value!r})")


def from_record(record):
    """The inverse of ``to_record``. Tuples come back as lists, except the fields the
    dataclasses declare as tuples."""
    if isinstance(record, list):
        return [from_record(v) for v in record]
    if not isinstance(record, dict):
        return record
    if set(record) == {"array"}:
        return np.asarray(record["array"], dtype=float)
    cls = _TYPES.get(record.get("type"))
    if cls is None:
        raise ValueError(f"not a study record: type {record.get('type')!r}")
    values = {}
    for field in dataclasses.fields(cls):
        if field.name in record:
            value = from_record(record[field.name])
            values[field.name] = tuple(value) if field.type in ("tuple", tuple) and isinstance(value, list) else value
    result = cls(**values)
    if isinstance(result, DesignResult) and result.s_sum_design is not None:
        result.drivable, result.drive = result.s_sum_design.check, result.s_sum_design.drive  # one object, as solved
    return result


def _digest(value):
    return hashlib.sha1(json.dumps(value, sort_keys=True).encode()).hexdigest()


#: The modules whose constants (upper-case names: the solve strategy's tolerances, steps and
#: retries, the servo model's harmonics and gains, the water model's choices) shape a solve.
_SOLVE_MODULES = ("fishdrake.study.problem", "fishdrake.study.servo_model", "fishdrake.study.measures",
                  "fishdrake.study.models", "fishdrake.study.solve")


def _constants(module_names):
    """{module.NAME: repr} of the modules' upper-case constants (numbers, strings, tuples)."""
    import importlib

    found = {}
    for name in module_names:
        module = importlib.import_module(name)
        for key, value in vars(module).items():
            if key.isupper() and isinstance(value, (bool, int, float, str, tuple, np.ndarray)):
                found[f"{name}.{key}"] = repr(_plain(value))
    return found


def _plain(value):
    """``value`` with numpy scalars and arrays as Python numbers and tuples (one repr per value)."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (list, tuple, np.ndarray)):
        return tuple(_plain(v) for v in value)
    return value


def solve_settings(species_name, num_links, options):
    """Everything ``optimize_design(species_name, num_links, **options)`` solves with, as
    reprs: every keyword argument with its default filled in, the defaults it resolves
    (the water model, the species' virtual mass and frequency, the servo gains), the
    built tail's design, the solve modules' constants and the package version. A stored
    design is reused only when all of these are the same. Raises TypeError for an option
    ``optimize_design`` does not take."""
    from fishdrake.executor import installed_version
    from fishdrake.scenario import HydroConfig
    from fishdrake.species import get_species
    from fishdrake.study.models import study_virtual_mass
    from fishdrake.study.servo_model import default_gains
    from fishdrake.study.solve import DESIGN_SIGNATURE
    from fishdrake.tail_model import TailDesign

    given = {k: v for k, v in options.items() if k != "on_solve"}
    bound = DESIGN_SIGNATURE.bind(species_name, num_links, **given)
    bound.apply_defaults()
    settings = {k: v for k, v in bound.arguments.items() if k not in ("species", "num_links", "on_solve")}
    settings["hydro"] = HydroConfig() if settings["hydro"] is None else settings["hydro"]
    settings["virtual_mass_kg_m"] = study_virtual_mass(species_name, settings["virtual_mass_kg_m"], settings["hydro"])
    if settings["frequency_hz"] is None:
        settings["frequency_hz"] = get_species(species_name).wave.frequency_hz
    if settings["gains"] is None and settings["servo_loop"]:
        settings["gains"] = default_gains(num_links)
    settings = {k: repr(_plain(v)) for k, v in settings.items()}
    settings.update(_constants(_SOLVE_MODULES), tail=repr(TailDesign()), version=repr(installed_version()))
    return settings


def solve_key(species_name, num_links, options):
    """The store key of one design: "species:N:" and a hash of ``solve_settings``."""
    return f"{species_name}:{int(num_links)}:{_digest(solve_settings(species_name, num_links, options))[:16]}"


def design_key(species, design):
    """The identity of one optimum for the validation store: species, lengths and drive."""
    d = design.drive
    text = json.dumps([species, design.objective, repr(design.s_sum_bound_m2), design.lengths_m.tolist(),
                       d.amplitudes_rad.tolist(), d.phases_rad.tolist(), float(d.frequency_hz[0])])
    return f"{species}:{len(design.lengths_m)}:{design.objective}:{hashlib.sha1(text.encode()).hexdigest()[:12]}"


def validation_key(species, design, options):
    """The store key of one validation run: ``design_key`` and a hash of what the run
    simulates, the scenario ``validation_scenario`` builds from ``options`` (the lengths,
    the command and the gains sent, the water, the plant step, the duration and ramp, the
    servo law's settings) and the defaults of ``simulate.run`` it runs with."""
    import inspect

    from fishdrake.executor import installed_version
    from fishdrake.simulate import run
    from fishdrake.study.validation import validation_scenario

    from fishdrake.study.validation import FREE_VALIDATION_TOLERANCE, free_validation_scenario

    options = dict(options)
    free = options.pop("free", True)
    scenario, _ = validation_scenario(species, design, **options)
    run_defaults = {k: repr(p.default) for k, p in inspect.signature(run).parameters.items()
                    if p.default is not inspect.Parameter.empty}
    text = dict(scenario=repr(scenario), run=run_defaults, version=repr(installed_version()))
    if free:  # the free run's swimmer and its stop
        text["free"] = repr((free_validation_scenario(scenario, initial_speed_m_s=design.check.speed_m_s),
                             FREE_VALIDATION_TOLERANCE))
    return f"{design_key(species, design)}:{_digest(text)[:16]}"


def _finite(value):
    return float(value) if value is not None and math.isfinite(value) else None


def design_rows(results):
    """One dict per optimum of ``results``: species, n_links, design, the lengths [m], the
    command sent to the servos (amplitudes and phases [rad] and [deg], offsets, frequency
    [Hz]) and the motion it produces, the servo gains (Dynamixel P, I, D), the figures and the
    verdict."""
    from fishdrake.study.answer import effective_links, idle_joints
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
    from fishdrake.study.solve import seeded_key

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
