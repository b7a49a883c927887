"""Parameter sweeps of the swim diagram: a grid in, a table of results out.

A sweep varies one or more scenario fields, each named by its dotted path in the
``fishdrake.scenario.Scenario`` tree (``frequency_hz``, ``amplitude_scale``, ``species``,
``tail.link_lengths_m``, ``hydro.virtual_mass_kg_m``, ``servo.p_gains``, …), over the
Cartesian product of their values. Each point is one ``simulate.run`` of the base
scenario with those fields replaced, summarized as ``simulate.summarize`` does (mean,
max and min load-cell thrust, the Lighthill mean, steady speed, tracking error).

Where the points run: ``fishdrake.executor`` (Dask distributed) — an embedded local
cluster of worker *processes*, one per core by default, or an existing Dask cluster at
``scheduler``; ``workers=0`` runs the points in this process, one by one. Drake's Python
systems cannot run in parallel threads and a diagram cannot cross a process boundary, so
each point travels as its scenario's YAML text (``yaml_dump_typed``) and its worker builds
its own diagram.

Resuming: every finished point is appended to the results file (JSON lines) and flushed
at once. A point's key is its parameter values plus a hash of the base scenario (its YAML
text), so a rerun with the same base and grid skips every point already finished in the
file and runs only the missing ones (and those that raised); a changed base scenario
computes them all afresh (old lines stay in the file, ignored). A line cut short by a
crash is ignored. Beside the results file the sweep writes its table (CSV, and Parquet
when pyarrow is installed: one row per point, columns named with their SI units) and a
record of the run (the grid, the base scenario, the package versions).

The caudal-only preset (``caudal_only_scenario``) is the thesis's Fig. 5.2 set-up: θ3
alone at 30°, θ1 = θ2 = 0, at 0.55 Hz. It needs no new scenario field: the boxfish's
Table 5.1 drive is exactly that motion at 20° (θ3 only, zero phase), so the preset is
the boxfish drive scaled by 30°/20°; the virtual parameter ``caudal_amplitude_deg``
sweeps its amplitude in degrees.
"""

import contextlib
import csv
import dataclasses
import hashlib
import json
import math
import pathlib
import re
import time
import typing
from dataclasses import dataclass, field

import numpy as np
import yaml
from pydrake.common.yaml import yaml_dump_typed, yaml_load_typed

from fishdrake.atomic_io import atomic_path, open_atomic, write_json_atomic, write_text_atomic

from fishdrake.executor import ResultStore
from fishdrake.report import SPEED_SETTLED_PERCENT
from fishdrake.scenario import Scenario, validate_scenario
from fishdrake.waves import HarmonicDrive

#: The result fields of one point (SI), in table order.
RESULT_FIELDS = ("mean_thrust_n", "max_thrust_n", "min_thrust_n", "mean_lighthill_thrust_n",
                 "steady_speed_m_s", "speed_from_mean_thrust_m_s", "max_tracking_error_percent")

# Fig. 5.2: θ3 only, 30° for the frequency sweep, 0.55 Hz for the amplitude sweep.
CAUDAL_ONLY_AMPLITUDE_DEG = 30.0
CAUDAL_ONLY_FREQUENCY_HZ = 0.55
_BOXFISH_CAUDAL_DEG = 20.0  # Table 5.1: the boxfish drive is θ3 alone at 20°
CAUDAL_AMPLITUDE_PARAM = "caudal_amplitude_deg"
#: The most points a sweep's grid may hold (each is a whole simulation): a larger grid, or
#: a COUNT above it, is refused before anything is built.
MAX_POINTS = 100_000


# ----------------------------------------------------------------------------- caudal only


def caudal_only_drive(amplitude_deg=CAUDAL_ONLY_AMPLITUDE_DEG, frequency_hz=CAUDAL_ONLY_FREQUENCY_HZ):
    """The Fig. 5.2 drive: θ3 = A sin(2π f t), θ1 = θ2 = 0 (thesis §5.1)."""
    return HarmonicDrive.from_degrees([0.0, 0.0, amplitude_deg], [0.0, 0.0, 0.0], frequency_hz)


def caudal_only_scenario(base=None, amplitude_deg=CAUDAL_ONLY_AMPLITUDE_DEG,
                         frequency_hz=CAUDAL_ONLY_FREQUENCY_HZ):
    """``base`` (default: the schema's defaults) driven as in Fig. 5.2. Implemented as the
    boxfish's Table 5.1 drive (θ3 alone, 20°, zero phase) scaled to ``amplitude_deg``, so
    ``station.desired_trajectory`` of the result equals ``caudal_only_drive``."""
    base = Scenario() if base is None else base
    if len(base.tail.link_lengths_m) != 3:
        raise ValueError(f"the caudal-only drive is for the 3-link tail; this tail has "
                         f"{len(base.tail.link_lengths_m)} links")
    if not np.isfinite(amplitude_deg) or amplitude_deg < 0:
        raise ValueError(f"caudal amplitude {amplitude_deg!r}° must be finite and ≥ 0")
    return validate_scenario(dataclasses.replace(
        base, species="boxfish", trajectory="harmonic", amplitude_scale=float(amplitude_deg) / _BOXFISH_CAUDAL_DEG,
        frequency_hz=float(frequency_hz)))


# ----------------------------------------------------------------------------- parameters


@dataclass
class SweepParameter:
    """One axis of a sweep's grid: a dotted path into the ``Scenario`` (or ``caudal_amplitude_deg``)
    and its values."""
    path: str  # dotted path into the Scenario, or "caudal_amplitude_deg"
    values: list

    def __post_init__(self):
        if not self.values:
            raise ValueError(f"sweep parameter {self.path!r} has no values")


def _field_type(path):
    """The annotated type of the Scenario field at ``path``; ValueError naming the allowed ones."""
    cls = Scenario
    parts = path.split(".")
    for depth, name in enumerate(parts):
        hints = typing.get_type_hints(cls)
        if name not in hints:
            prefix = ".".join(parts[:depth])
            allowed = ", ".join(f"{prefix + '.' if prefix else ''}{n}" for n in hints)
            raise ValueError(f"unknown scenario parameter {path!r}: {name!r} is not a field"
                             f"{' of ' + prefix if prefix else ''}; allowed: {allowed}"
                             f"{', ' + CAUDAL_AMPLITUDE_PARAM if not prefix else ''}")
        kind = hints[name]
        if depth < len(parts) - 1:
            if not dataclasses.is_dataclass(kind):
                raise ValueError(f"unknown scenario parameter {path!r}: {'.'.join(parts[:depth + 1])} "
                                 "is not a group of fields")
            cls = kind
    return kind


def _coerce(path, kind, value):
    origin, args = typing.get_origin(kind), typing.get_args(kind)
    if origin is typing.Union and type(None) in args:
        if value is None:
            return None
        kind = next(a for a in args if a is not type(None))
        origin, args = typing.get_origin(kind), typing.get_args(kind)
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{path} = {value!r}: a number is expected")
        return float(value)
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or int(value) != value:
            raise ValueError(f"{path} = {value!r}: an integer is expected")
        return int(value)
    if kind is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{path} = {value!r}: true or false is expected")
        return value
    if kind is str:
        return str(value)
    if origin in (list, typing.List):
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"{path} = {value!r}: a list is expected, e.g. [0.1, 0.08, 0.07]")
        return [_coerce(f"{path}[{i}]", args[0], v) for i, v in enumerate(value)]
    raise ValueError(f"{path}: fields of type {kind} cannot be swept; sweep one of its numeric fields")


def set_parameter(scenario, path, value):
    """A copy of ``scenario`` with the field at dotted ``path`` set to ``value`` (coerced
    to the field's type), validated. ``caudal_amplitude_deg`` sets the caudal-only drive's
    amplitude (the scenario must be a caudal-only one, see ``caudal_only_scenario``)."""
    if path == CAUDAL_AMPLITUDE_PARAM:
        if scenario.species != "boxfish" or scenario.trajectory != "harmonic":
            raise ValueError(f"{CAUDAL_AMPLITUDE_PARAM} is for the caudal-only drive (use caudal_only_scenario / "
                             f"--caudal-only); this scenario drives the {scenario.species} {scenario.trajectory}")
        value = _coerce(path, float, value)
        if value < 0:
            raise ValueError(f"{CAUDAL_AMPLITUDE_PARAM} = {value!r} must be ≥ 0°")
        return validate_scenario(dataclasses.replace(scenario, amplitude_scale=value / _BOXFISH_CAUDAL_DEG))
    value = _coerce(path, _field_type(path), value)
    if path == "species":  # as --species resolves it: the species' drive and fitted virtual mass
        from fishdrake.scenario import with_species

        return with_species(scenario, value)
    parts = path.split(".")

    def replace(node, names):
        if len(names) == 1:
            return dataclasses.replace(node, **{names[0]: value})
        return dataclasses.replace(node, **{names[0]: replace(getattr(node, names[0]), names[1:])})

    return validate_scenario(replace(scenario, parts))


def _yaml_value(text):
    from fishdrake.schema_check import check_yaml_bounds, yaml12_number

    check_yaml_bounds(text, f"the value {text[:40]!r}")
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError as error:
        raise ValueError(f"cannot read the value {text!r}: {error}") from None
    if isinstance(value, list):
        return [yaml12_number(v) for v in value]
    return yaml12_number(value)  # 2e1 and 1e-7 are numbers, as in a scenario file


def parse_parameter(text):
    """``PATH=START:STOP:COUNT`` (COUNT values from START to STOP inclusive), or
    ``PATH=V1,V2,...`` (scalars), or ``PATH=[V1, V2, ...]`` (a YAML list, for list-valued
    fields: ``tail.link_lengths_m=[[0.1,0.08,0.07],[0.12,0.07,0.06]]``)."""
    path, sep, spec = text.partition("=")
    path, spec = path.strip(), spec.strip()
    if not sep or not path or not spec:
        raise ValueError(f"--param {text!r}: use PATH=START:STOP:COUNT or PATH=V1,V2,... "
                         "(e.g. frequency_hz=0.2:0.8:13, species=trevally,boxfish)")
    if path != CAUDAL_AMPLITUDE_PARAM:
        _field_type(path)
    if spec.startswith("["):
        values = _yaml_value(spec)
        if not isinstance(values, list):
            raise ValueError(f"--param {text!r}: {spec!r} is not a YAML list")
    elif spec.count(":") == 2:
        start, stop, count = (p.strip() for p in spec.split(":"))
        try:
            start, stop = float(start), float(stop)
            count_f = float(count)
        except ValueError:
            raise ValueError(f"--param {text!r}: START:STOP:COUNT must be numbers") from None
        if not np.isfinite(count_f) or count_f != int(count_f) or count_f < 1:
            raise ValueError(f"--param {text!r}: COUNT = {count!r} must be an integer ≥ 1")
        if count_f > MAX_POINTS:
            raise ValueError(f"--param {text!r}: COUNT = {count} points is more than a sweep may hold "
                             f"({MAX_POINTS}, fishdrake.sweep.MAX_POINTS; each point is a whole simulation)")
        if not (np.isfinite(start) and np.isfinite(stop)):
            raise ValueError(f"--param {text!r}: START and STOP must be finite")
        values = [float(round(v, 12)) for v in np.linspace(start, stop, int(count_f))]
    else:
        items = [v.strip() for v in spec.split(",")]
        if "" in items:
            raise ValueError(f"--param {text!r}: value {items.index('') + 1} is empty; give V1,V2,... without "
                             "empty entries")
        values = [_yaml_value(v) for v in items]
    return SweepParameter(path, values)


def grid_points(parameters):
    """The Cartesian product of the parameters' values, as a list of {path: value}, the
    last parameter varying fastest."""
    total = math.prod(len(p.values) for p in parameters)
    if total > MAX_POINTS:
        raise ValueError(f"the grid holds {total} points ({' × '.join(str(len(p.values)) for p in parameters)}); "
                         f"a sweep may hold at most {MAX_POINTS} (fishdrake.sweep.MAX_POINTS)")
    points = [{}]
    for p in parameters:
        points = [dict(point, **{p.path: v}) for point in points for v in p.values]
    return points


# ----------------------------------------------------------------------------- keys, file


def scenario_yaml(scenario):
    """The scenario as ``yaml_dump_typed`` writes it: what a point sends its worker, and
    what the base hash is taken over."""
    return yaml_dump_typed(scenario)


def scenario_file_text(scenario):
    """``scenario_yaml`` with the tag of every top-level union field spelled out (the dump
    leaves out the first alternative's, ``!SimulatedTail``, which ``load_scenario``
    asks for), so the text loads back with ``load_scenario`` / ``--scenario``."""
    text = scenario_yaml(scenario)
    hints = typing.get_type_hints(Scenario)
    for f in dataclasses.fields(Scenario):
        options = [a for a in typing.get_args(hints[f.name]) if a is not type(None)]
        # Only a choice between dataclasses carries a tag; an Optional one (drive) is plain.
        if typing.get_origin(hints[f.name]) is typing.Union and len(options) > 1 and \
                all(dataclasses.is_dataclass(a) for a in options):
            tag = type(getattr(scenario, f.name)).__name__
            text = re.sub(rf"^{f.name}:(?! !)", f"{f.name}: !{tag}", text, flags=re.MULTILINE)
    return text


def base_hash(scenario):
    """A short hash of the base scenario's YAML text (the whole configuration)."""
    return hashlib.sha256(scenario_yaml(scenario).encode()).hexdigest()[:16]


def point_key(values, base):
    """The resume key of a point: its parameter values and the base scenario's hash."""
    return json.dumps({"base": base, "params": values}, sort_keys=True, separators=(",", ":"))


def read_results(path):
    """{key: record} of the points a results file holds that finished without an error
    (missing file → {}; a line cut short by a crash is ignored)."""
    return ResultStore(path).records()[0]


# ----------------------------------------------------------------------------- one point


def _plain(value):
    """JSON-able numbers, strings and lists from a summary field."""
    if isinstance(value, np.ndarray):
        return [_plain(v) for v in value.tolist()]
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return float(value)
    if isinstance(value, (np.integer, int)) and not isinstance(value, bool):
        return int(value)
    if isinstance(value, (str, bool)) or value is None:
        return value
    return str(value)


def summary_record(summary):
    """The JSON-able result of one run (SI units) from a ``simulate.RunSummary``: every
    field of the summary (arrays as lists, the analysis window as ``window_start_s`` and
    ``window_end_s``, the energy account's figures as ``energy_…``) plus the largest
    tracking error over the moving joints. Fields the
    summary gains later come along; ``RESULT_FIELDS`` missing from it read as NaN."""
    fields = (dataclasses.asdict(summary) if dataclasses.is_dataclass(summary)
              else {k: v for k, v in vars(summary).items() if not k.startswith("_")})
    record = {name: math.nan for name in RESULT_FIELDS}
    for name, value in fields.items():
        if name == "window_s":
            record["window_start_s"], record["window_end_s"] = (float(v) for v in value)
        elif name == "energy":  # the energy account's figures as energy_… columns (fishdrake.energy)
            record.update({f"energy_{key}": _plain(v) for key, v in (value or {}).items()})
        else:
            record[name] = _plain(value)
    tracking = np.asarray(getattr(summary, "tracking_error_percent", []), dtype=float)
    moving = tracking[np.isfinite(tracking)]
    record["max_tracking_error_percent"] = float(moving.max()) if moving.size else math.nan
    return record


def run_point(scenario_text):
    """Worker entry point: builds the point's diagram from its YAML text, runs it and
    returns its result record. A plain function of plain data, so it pickles to a
    spawned process."""
    from fishdrake.simulate import run

    scenario = validate_scenario(yaml_load_typed(schema=Scenario, data=scenario_text, defaults=Scenario()))
    # The window was checked for the whole grid (``run_sweep``'s min_periods) before any point ran.
    return summary_record(run(scenario, window_periods=0).summary)


def run_point_with_band(scenario_text):
    """``run_point`` plus the point's prediction band (``prediction_band``: the same run under
    each calibration and model choice, about 8 more runs): ``<quantity>_band_low`` and
    ``_band_high`` for each banded quantity [SI], and ``band_sources``."""
    from fishdrake.prediction_band import prediction_band
    from fishdrake.simulate import run

    scenario = validate_scenario(yaml_load_typed(schema=Scenario, data=scenario_text, defaults=Scenario()))
    summary = run(scenario).summary
    record = summary_record(summary)
    band = prediction_band(scenario, summary)
    for name, value in band.items():
        if isinstance(value, list) and len(value) == 2 and name not in ("sources", "variants", "failed"):
            record[f"{name}_band_low"], record[f"{name}_band_high"] = float(value[0]), float(value[1])
    record["band_sources"] = "; ".join(band["sources"])
    return record


# ----------------------------------------------------------------------------- the sweep


@dataclass
class SweepResult:
    """What ``run_sweep`` returns: the parameters, the base scenario's hash, one record per grid
    point (None where not run), the keys this call computed, and how many points the results file
    already held."""
    parameters: list
    base_hash: str
    records: list  # one per grid point, in grid order: its results-file line, None where not run
    computed: list = field(default_factory=list)  # keys run by this call (finished or failed)
    skipped: int = 0  # points found finished in the results file
    wall_time_s: float = 0.0
    results_path: str = ""
    table_paths: list = field(default_factory=list)  # the CSV (and Parquet) written

    @property
    def complete(self):
        """Every point has finished without an error."""
        return all(r is not None and not r.get("error") for r in self.records)

    @property
    def failed(self):
        """The records of the points whose run raised (``record["error"]`` says how)."""
        return [r for r in self.records if r is not None and r.get("error")]


def grid_scenarios(base, parameters, check=None, progress=False):
    """(points, scenarios): the grid's {path: value} dicts and the validated scenario of
    each. Every point is built before anything runs, so a bad value fails at once.
    ``check(scenario)``: a further test of each point's scenario (raising ValueError,
    which then names the point). ``progress``: a bar on stderr if building takes > 2 s."""
    from tqdm import tqdm

    points = grid_points(parameters)
    scenarios = []
    for values in tqdm(points, desc="checking the grid", unit="point", delay=2.0, disable=not progress):
        scenario = base
        # The species first: it brings its fitted virtual mass, which a swept m then replaces.
        for path, value in sorted(values.items(), key=lambda item: item[0] != "species"):
            scenario = set_parameter(scenario, path, value)
        if check is not None:
            try:
                check(scenario)
            except ValueError as error:
                raise ValueError(f"the point {', '.join(f'{k} = {v}' for k, v in values.items())}: {error}") from None
        scenarios.append(scenario)
    return points, scenarios


def check_point(scenario, min_periods=None):
    """A point's run checked as ``fishdrake simulate`` checks one: its window holds
    ``min_periods`` whole periods after the ramp (default ``simulate.ANALYSIS_PERIODS``; 0:
    any length), and the servos and the memory hold it (``scenario.check_run_limits``)."""
    from fishdrake.scenario import check_run_limits
    from fishdrake.simulate import ANALYSIS_PERIODS, check_window

    periods = ANALYSIS_PERIODS if min_periods is None else min_periods
    if isinstance(periods, bool) or int(periods) != periods or periods < 0:
        raise ValueError(f"min_periods = {min_periods!r} must be a whole number of periods ≥ 0")
    return check_run_limits(check_window(scenario, int(periods)))


def run_sweep(base, parameters, results_path, workers=None, progress=True, max_new_points=None,
              on_point=None, point_function=None, scheduler=None, executor=None, band=False, min_periods=None):
    """Runs every grid point of ``parameters`` on ``base`` that ``results_path`` (a JSON-
    lines file) does not already hold finished, appending each point to it as it
    completes; then writes the table (``results_table_paths``) beside it. A point that
    raises is written with its error and the others go on; a rerun tries it again.

    Where the points run (``fishdrake.executor``): ``workers`` local Dask worker processes
    (default one per core; 0: in this process), or the existing Dask cluster at
    ``scheduler``, or an open ``executor`` (reused across sweeps; then neither of the two
    others). ``max_new_points``: run at most this many missing points (in grid order) and
    stop — a partial sweep that a later call completes. ``on_point(record)`` is called in
    this process after each point is written (an exception from it stops the sweep; what
    was written stays, and so does the table of it). Every point is checked before any
    runs, as ``fishdrake sweep`` checks it (``check_point``: a window of ``min_periods``
    whole periods, default 5, 0 for any length; the servos; the memory). ``band``: each
    point carries its prediction band (``run_point_with_band``; a point's key says whether
    it has one, so a stored point without a band is computed again). Returns a SweepResult
    with the records in grid order."""
    from fishdrake.executor import Executor, check_workers

    check_workers(workers)
    if max_new_points is not None and (isinstance(max_new_points, bool) or int(max_new_points) != max_new_points
                                       or max_new_points < 0):
        raise ValueError(f"max_new_points = {max_new_points!r} must be an integer ≥ 0")
    if executor is not None and (workers is not None or scheduler is not None):
        raise ValueError("give an executor or workers/scheduler, not both")
    own = executor is None
    if own:
        executor = Executor(workers, scheduler)  # checks the scheduler address before any work
    base = validate_scenario(base)
    parameters = list(parameters)
    names = [p.path for p in parameters]
    if len(set(names)) != len(names):
        raise ValueError(f"a parameter is given twice: {names}")
    points, scenarios = grid_scenarios(base, parameters, lambda scenario: check_point(scenario, min_periods))
    digest = base_hash(base) + ("-band" if band else "")
    if point_function is None:
        point_function = run_point_with_band if band else run_point
    keys = [point_key(values, digest) for values in points]
    if len(set(keys)) != len(keys):
        raise ValueError("the grid repeats a point; give each value once")
    results_path = pathlib.Path(results_path)
    store = ResultStore(results_path)
    finished, failed = store.records()
    records = [finished.get(key, failed.get(key)) for key in keys]
    skipped = sum(key in finished for key in keys)
    computed = []
    result = SweepResult(parameters, digest, records, computed, skipped, 0.0, str(results_path))

    def on_result(i, outcome):
        records[i] = {"key": keys[i], "base": digest, "params": points[i], "result": outcome.result,
                      "error": outcome.error or None, "run_time_s": outcome.run_time_s}
        computed.append(keys[i])
        if on_point is not None:
            on_point(records[i])

    start = time.perf_counter()
    with contextlib.ExitStack() as stack:
        if own:
            stack.enter_context(executor)
        if skipped < len(keys) and max_new_points != 0:
            executor.start()  # a cluster that cannot start, or a scheduler that does not answer, fails here
        write_run_record(results_path, base, parameters, executor)
        try:
            executor.map(point_function, [scenario_yaml(s) for s in scenarios], keys, store=store,
                         extras=[{"base": digest, "params": values} for values in points],
                         progress="sweep" if progress else False, unit="point", on_result=on_result,
                         max_new=max_new_points)
        finally:  # also on Ctrl-C: the table of what the file holds (a point may be written, not yet reported)
            result.wall_time_s = time.perf_counter() - start
            finished, failed = store.records()
            records[:] = [finished.get(key, failed.get(key)) for key in keys]
            result.table_paths = write_results_table(result, results_path)
    return result


# ----------------------------------------------------------------------------- run folder


def _version(package):
    from fishdrake.executor import installed_version

    return installed_version(package) or "not installed"


def write_run_record(results_path, base, parameters, executor=None):
    """Beside the results file: ``<stem>.scenario.yaml`` (the base scenario, loadable with
    ``--scenario``) and
    ``<stem>.run.json`` (the grid, the base's hash, the package versions, where it ran)."""
    from fishdrake.provenance import checkout_commit

    results_path = pathlib.Path(results_path)
    results_path.parent.mkdir(parents=True, exist_ok=True)
    scenario_path = results_path.with_name(results_path.stem + ".scenario.yaml")
    write_text_atomic(scenario_path, scenario_file_text(base))
    record = {
        "grid": [{"path": p.path, "values": p.values} for p in parameters],
        "points": math.prod(len(p.values) for p in parameters),
        "base_scenario": scenario_path.name,
        "base_hash": base_hash(base),
        "results": results_path.name,
        "versions": {name: _version(name) for name in ("fishdrake", "drake", "dask", "distributed")},
        "checkout": checkout_commit(),  # the commit (and whether modified) when run from a checkout
        "executor": executor.describe() if executor is not None else "",
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    path = results_path.with_name(results_path.stem + ".run.json")
    write_json_atomic(path, record, indent=2)
    return path


def _cell(value):
    """A CSV/Parquet cell: numbers and text as they are, lists as JSON text."""
    if isinstance(value, (list, tuple, dict)):
        return json.dumps(value)
    return value


def results_rows(result):
    """One dict per grid point, in grid order: the swept parameters (by their dotted
    paths), ``status`` (ok, failed, missing), every scalar result (SI, the unit in the
    name: ``mean_thrust_n`` in N, ``steady_speed_m_s`` in m/s, ``wall_time_s`` in s, …),
    per-joint lists as ``joint1_…``, ``joint2_…``, ``run_time_s`` (the point's wall time in
    its worker, diagram build included), and the error of a failed point."""
    names = [p.path for p in result.parameters]
    rows = []
    for record, values in zip(result.records, grid_points(result.parameters)):
        row = {name: _cell(values[name]) for name in names}
        status = "missing" if record is None else ("failed" if record.get("error") else "ok")
        row["status"] = status
        if status == "ok":
            for name, value in record["result"].items():
                if name in row:
                    continue  # a swept field the summary repeats (species)
                if isinstance(value, list) and all(isinstance(v, (int, float)) for v in value):
                    row.update({f"joint{j + 1}_{name}": v for j, v in enumerate(value)})
                else:
                    row[name] = _cell(value)
        if record is not None:
            row["run_time_s"] = record.get("run_time_s")  # the point's wall time in its worker
        row["error"] = record.get("error") if status == "failed" else None
        rows.append(row)
    return rows


def results_table_paths(results_path):
    """The CSV and Parquet paths beside a results file."""
    results_path = pathlib.Path(results_path)
    return results_path.with_suffix(".csv"), results_path.with_suffix(".parquet")


def write_results_table(result, results_path):
    """``<stem>.csv`` (and ``<stem>.parquet`` when pyarrow is installed) beside the results
    file, written whole and renamed into place so an interruption never leaves half a
    table. Columns: see ``results_rows``; every row has every column (empty where a
    point has no value). Returns the paths written."""
    rows = results_rows(result)
    columns = list(dict.fromkeys(name for row in rows for name in row))
    columns.remove("error")
    columns.append("error")
    csv_path, parquet_path = results_table_paths(results_path)
    with open_atomic(csv_path) as f:
        writer = csv.DictWriter(f, fieldnames=columns, restval="")
        writer.writeheader()
        writer.writerows({k: ("" if v is None else v) for k, v in row.items()} for row in rows)
    written = [csv_path]
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return written
    table = pa.Table.from_pylist([{name: row.get(name) for name in columns} for row in rows])
    with atomic_path(parquet_path) as temporary:
        pq.write_table(table, temporary)
    return written + [parquet_path]


# ----------------------------------------------------------------------------- reporting


def _value_text(value):
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, list):
        return "[" + ", ".join(_value_text(v) for v in value) + "]"
    return str(value)


def sweep_table(result):
    """(headers, rows) in the thesis's units (mN, cm/s, %), in grid order; points not
    run, or whose run raised, show as missing. The wall time is left out: the table is
    the physics."""
    headers = [p.path for p in result.parameters] + [
        "m (kg/m)", "mean thrust (mN)", "max (mN)", "min (mN)", "Lighthill mean (mN)", "speed (cm/s)",
        "eq. 28 speed (cm/s)", "max tracking error (%)"]
    scale = [1e3, 1e3, 1e3, 1e3, 100.0, 100.0, 1.0]
    energy = [(key, label) for key, label in ENERGY_COLUMNS
              if any(r is not None and not r.get("error") and key in r["result"] for r in result.records)]
    headers += [label for _, label in energy]
    banded = [(name, label, k) for name, label, k in BAND_COLUMNS
              if any(r is not None and not r.get("error") and f"{name}_band_low" in r["result"] for r in result.records)]
    headers += [label for _, label, _ in banded]
    rows = []
    for record, values in zip(result.records, grid_points(result.parameters)):
        row = [_value_text(values[p.path]) for p in result.parameters]
        if record is None or record.get("error"):
            row += [None] * (len(RESULT_FIELDS) + 1 + len(energy) + len(banded))
        else:  # the virtual mass each point ran with (it follows a swept species)
            row += [record["result"].get("virtual_mass_kg_m", math.nan)]
            row += [record["result"][name] * k for name, k in zip(RESULT_FIELDS, scale)]
            row += [record["result"].get(key, math.nan) for key, _ in energy]
            row += [f"{record['result'][f'{name}_band_low'] * k:.3g}–{record['result'][f'{name}_band_high'] * k:.3g}"
                    if f"{name}_band_low" in record["result"] else None for name, _, k in banded]
        rows.append(row)
    return headers, rows


#: The energy account's columns in the sweep's table (``fishdrake.energy``): the electrical
#: input and the shaft power [W], the Froude efficiency and the cost of transport (free
#: runs; a tethered point's is NaN, its Froude efficiency 0: U = 0), and a tethered point's
#: cost of transport at the speed the swim dynamics predict from its thrust.
ENERGY_COLUMNS = (("energy_electrical_power_w", "P_el (W)"), ("energy_mechanical_power_w", "P_shaft (W)"),
                  ("energy_froude_efficiency", "Froude η"), ("energy_cost_of_transport", "CoT"),
                  ("energy_predicted_cost_of_transport", "CoT at the predicted speed"))

#: The prediction band's columns in the sweep's table (``run_sweep(band=True)``).
BAND_COLUMNS = (("mean_thrust_n", "thrust band (mN)", 1e3), ("steady_speed_m_s", "speed band (cm/s)", 100.0))


def format_sweep(result, title=None):
    """The table, then one line per failed point naming its parameters and error."""
    from fishdrake.report import format_table

    headers, rows = sweep_table(result)
    text = format_table(headers, rows, float_format=".2f", title=title)
    notes = [f"failed: {', '.join(f'{k} = {_value_text(v)}' for k, v in values.items())}: {r['error']}"
             for r, values in zip(result.records, grid_points(result.parameters)) if r is not None and r.get("error")]
    unsettled = [values for r, values in zip(result.records, grid_points(result.parameters))
                 if r is not None and not r.get("error") and abs(r["result"].get("speed_change_percent", 0.0) or 0.0)
                 > SPEED_SETTLED_PERCENT]
    if unsettled:
        notes.append(f"warning: the speed of {len(unsettled)} point(s) is not settled (its period mean still changed "
                     f"by more than {SPEED_SETTLED_PERCENT:g} % over the last period; a longer --duration settles it): "
                     + "; ".join(", ".join(f"{k} = {_value_text(v)}" for k, v in values.items())
                                 for values in unsettled))
    return text + ("\n" + "\n".join(notes) if notes else "")


def _numeric(values):
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


#: Unit suffixes of scenario field names and how an axis label writes them.
_UNIT_SUFFIXES = (("_kg_m3", "kg/m³"), ("_kg_m2", "kg·m²"), ("_kg_m", "kg/m"), ("_m_s", "m/s"), ("_hz", "Hz"),
                  ("_deg", "°"), ("_kg", "kg"), ("_m2", "m²"), ("_s", "s"), ("_m", "m"))


def axis_label(path):
    """An axis label for a swept field: its words and unit (``frequency_hz`` → "frequency
    (Hz)", ``tail.fin_width_m`` → "tail fin width (m)"); the dotted path in brackets."""
    name = path.split(".")[-1]
    unit = next((text for suffix, text in _UNIT_SUFFIXES if name.endswith(suffix)), None)
    words = name[: -len(next(s for s, t in _UNIT_SUFFIXES if t == unit))] if unit else name
    group = path.rsplit(".", 1)[0].replace(".", " ") + " " if "." in path else ""
    label = f"{group}{words.replace('_', ' ')}" + (f" ({unit})" if unit else "")
    return label if label.replace(" ", "_") == path else f"{label} [{path}]"


def plot_sweep(result, path, title=None, dpi=110):
    """Mean thrust (with the max–min band and the Lighthill mean) and forward speed against
    the first parameter; one line per value of the second parameter, if any."""
    from fishdrake.plotting import _new_figure

    first = result.parameters[0]
    second = result.parameters[1] if len(result.parameters) > 1 else None
    points = grid_points(result.parameters)
    x_values = first.values
    numeric = _numeric(x_values)
    xs = np.asarray(x_values, dtype=float) if numeric else np.arange(len(x_values))
    figure = _new_figure(11, 4.5)
    ax_thrust, ax_speed = figure.subplots(1, 2)
    groups = second.values if second is not None else [None]
    for g_index, g in enumerate(groups):
        label = "" if second is None else f"{second.path} = {_value_text(g)}"
        rows = []
        for x in x_values:
            record = next((r for r, v in zip(result.records, points)
                           if r is not None and not r.get("error") and v[first.path] == x and (second is None or v[second.path] == g)), None)
            rows.append([math.nan] * 6 if record is None else
                        [record["result"][k] for k in ("mean_thrust_n", "max_thrust_n", "min_thrust_n",
                                                       "mean_lighthill_thrust_n", "steady_speed_m_s",
                                                       "speed_from_mean_thrust_m_s")])
        data = np.asarray(rows, dtype=float)
        color = f"C{g_index % 10}"
        ax_thrust.plot(xs, data[:, 0] * 1e3, "o-", color=color, label=f"load cell mean {label}".strip())
        ax_thrust.plot(xs, data[:, 3] * 1e3, "s--", color=color, mfc="none",
                       label=f"Lighthill mean {label}".strip())
        if second is None:  # the load cell's swing (±0.9 N) on its own axis: it would squash the mN means
            ax_swing = ax_thrust.twinx()
            ax_swing.fill_between(xs, data[:, 2] * 1e3, data[:, 1] * 1e3, color="0.5", alpha=0.15)
            ax_swing.set_ylabel("load cell min–max (mN, shaded)", color="0.4")
        ax_speed.plot(xs, data[:, 4] * 100, "o-", color=color, label=f"swim dynamics {label}".strip())
        ax_speed.plot(xs, data[:, 5] * 100, "s--", color=color, mfc="none",
                      label=f"eq. (28) from the mean {label}".strip())
    for ax in (ax_thrust, ax_speed):
        ax.set_xlabel(axis_label(first.path))
        if not numeric:
            ax.set_xticks(xs, [_value_text(v) for v in x_values])
        ax.legend(fontsize=7)
    ax_thrust.set_ylabel("thrust (mN)")
    ax_thrust.set_title("mean thrust (cf. Fig. 5.2)")
    ax_speed.set_ylabel("forward speed (cm/s)")
    ax_speed.set_title("forward speed (cf. Fig. 5.3)")
    if title:
        figure.suptitle(title)
    figure.savefig(path, dpi=dpi)
    return path
