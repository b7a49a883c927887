"""The study's results as plain JSON-able data and back: what a resumed study reads from its
store (``fishdrake.executor.ResultStore``), and what ``--out`` writes for a builder
(``design_rows``: one row per optimum, every number unrounded in SI units or the unit its
name says)."""

import dataclasses
import hashlib
import json

import numpy as np


from fishdrake.study.designs import DesignResult, OptimalDesign, Validation
from fishdrake.study.measures import DesignCheck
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


def digest(value):
    """A short stable hash of a JSON-able value (sha1 of its sorted JSON)."""
    return hashlib.sha1(json.dumps(value, sort_keys=True).encode()).hexdigest()


#: The modules whose constants (upper-case names: the solve strategy's tolerances, steps and
#: retries, the servo model's harmonics and gains, the water model's choices) shape a solve.
_SOLVE_MODULES = ("fishdrake.study.problem", "fishdrake.study.servo_model", "fishdrake.study.measures",
                  "fishdrake.study.models", "fishdrake.study.program", "fishdrake.study.solve")


def constants_of(module_names):
    """{module.NAME: repr} of the modules' upper-case constants (numbers, strings, tuples)."""
    import importlib

    found = {}
    for name in module_names:
        module = importlib.import_module(name)
        for key, value in vars(module).items():
            if key.isupper() and isinstance(value, (bool, int, float, str, tuple, np.ndarray)):
                found[f"{name}.{key}"] = repr(plain(value))
    return found


def plain(value):
    """``value`` with numpy scalars and arrays as Python numbers and tuples (one repr per value)."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (list, tuple, np.ndarray)):
        return tuple(plain(v) for v in value)
    return value


def design_key(species, design):
    """The identity of one optimum for the validation store: species, lengths and drive."""
    d = design.drive
    text = json.dumps([species, design.objective, repr(design.s_sum_bound_m2), design.lengths_m.tolist(),
                       d.amplitudes_rad.tolist(), d.phases_rad.tolist(), float(d.frequency_hz[0])])
    return f"{species}:{len(design.lengths_m)}:{design.objective}:{hashlib.sha1(text.encode()).hexdigest()[:12]}"


def solve_constants():
    """The solve modules' constants (``_SOLVE_MODULES``), a part of every solve's key."""
    return constants_of(_SOLVE_MODULES)
