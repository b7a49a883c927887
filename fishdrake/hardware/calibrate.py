"""Load-cell calibration a rig operator runs: ``fishdrake calibrate-load-cell``.

With the rig's load cell streaming (``hw/rig.yaml`` ``load_cell.port``), it

1. asks for the empty cell and averages ``samples`` readings (the tare);
2. asks for each known mass in turn (the rig file's ``calibration_masses_g``, the
   thesis's 4 g and 6.5 g, or ``--masses``) and averages again;
3. fits raw = offset + k·m·g by least squares over all the points
   (``loadcell.calibrate``), giving k = counts per newton, the offset and the RMS
   residual;
4. writes offset_counts, counts_per_newton and residual_n into the rig file, after
   copying the old file to ``<rig>.<UTC time>.bak``; the new file is loaded back and
   validated, and the old one restored if that fails.

Each point's mean comes with its spread (sample standard deviation) and count. A point
is refused — nothing is written — if any sample is at the HX711's rails (saturated:
the cell is overloaded or miswired), if its spread exceeds ``max_noise_counts``
(something touches the cell, or the tank sloshes), or if the readings do not increase
with the mass by more than their noise allows (a mass that did not load the cell, or a
cell read the wrong way round). The first ``settle`` samples after each prompt are
thrown away, as the HX711 needs a few conversions to settle (docs/hardware.md#hx711).
"""

import dataclasses
import datetime
import math
import re
import shutil
from dataclasses import dataclass

import numpy as np

from fishdrake.atomic_io import write_text_atomic

from fishdrake.hardware.loadcell import G, RAW_MAX, RAW_MIN, LoadCellReader, calibrate

RAIL_MARGIN_COUNTS = 16  # samples this close to the 24-bit rails count as saturated


class CalibrationRefused(ValueError):
    """A reading that cannot be trusted; the rig file is left as it was."""


@dataclass(frozen=True)
class Point:
    """One known mass's reading: its mass [g], the mean and standard deviation of its raw counts,
    and the number of samples."""
    mass_g: float
    mean_counts: float
    spread_counts: float  # sample standard deviation
    samples: int


def measure_point(reader, mass_g, samples, settle, max_noise_counts, timeout_s):
    """Averages ``samples`` readings after dropping ``settle``; refuses saturated or
    noisy ones."""
    values = np.asarray(reader.wait_for_samples(settle + samples, timeout_s)[settle:], dtype=float)
    at_rail = (values >= RAW_MAX - RAIL_MARGIN_COUNTS) | (values <= RAW_MIN + RAIL_MARGIN_COUNTS)
    if at_rail.any():
        raise CalibrationRefused(
            f"the {mass_g:g} g reading is saturated: {int(at_rail.sum())} of {len(values)} samples at the "
            f"HX711's limits ({RAW_MIN}…{RAW_MAX}); check the cell's wiring and that it is not overloaded")
    point = Point(float(mass_g), float(values.mean()), float(values.std(ddof=1)), len(values))
    if point.spread_counts > max_noise_counts:
        raise CalibrationRefused(
            f"the {mass_g:g} g reading is too noisy: spread {point.spread_counts:.0f} counts over "
            f"{point.samples} samples, above the allowed {max_noise_counts:g}; keep the rig still "
            f"(no touching, no sloshing) and try again")
    return point


def check_increasing(points):
    """Refuses points whose means do not rise with the mass by more than 3 standard
    errors of the difference."""
    ordered = sorted(points, key=lambda q: q.mass_g)
    for low, high in zip(ordered, ordered[1:]):
        noise = math.sqrt(low.spread_counts ** 2 / low.samples + high.spread_counts ** 2 / high.samples)
        if not high.mean_counts - low.mean_counts > 3.0 * noise:
            raise CalibrationRefused(
                f"the reading does not increase with the mass: {low.mass_g:g} g gave "
                f"{low.mean_counts:.0f} counts, {high.mass_g:g} g gave {high.mean_counts:.0f} "
                f"(noise ±{noise:.0f}); check that the mass loads the cell, and that the cell is "
                f"wired so that load raises its reading")


def _replace_load_cell_values(text, values):
    """The rig YAML text with the load_cell block's keys set to ``values``, comments
    and layout kept; None if the block is not written one key per line."""
    lines = text.splitlines(keepends=True)
    try:
        start = next(k for k, line in enumerate(lines) if re.match(r"^load_cell:\s*(#.*)?$", line))
    except StopIteration:
        return None
    done = set()
    for k in range(start + 1, len(lines)):
        line = lines[k]
        if line.strip() and not line.startswith((" ", "\t")) and not line.lstrip().startswith("#"):
            break  # the next top-level key
        match = re.match(r"^(\s+)(\w+):(\s*)([^#\n]*?)(\s*#.*)?(\n?)$", line)
        if match and match.group(2) in values:
            indent, key, space, _, comment, newline = match.groups()
            lines[k] = f"{indent}{key}:{space or ' '}{values[key]}{comment or ''}{newline}"
            done.add(key)
    return "".join(lines) if done == set(values) else None


def _yaml_number(value):
    return ".nan" if math.isnan(value) else repr(float(value))


def write_calibration(rig_path, calibration, now=None):
    """Writes the calibration into the rig file, keeping the old file as a backup;
    returns the backup's path."""
    from fishdrake.hardware.rig import load_rig, save_rig

    rig_path = str(rig_path)
    stamp = (now or datetime.datetime.now(datetime.timezone.utc)).strftime("%Y%m%dT%H%M%SZ")
    backup = f"{rig_path}.{stamp}.bak"
    shutil.copy2(rig_path, backup)
    with open(rig_path) as f:
        text = f.read()
    values = {"offset_counts": _yaml_number(calibration.offset_counts),
              "counts_per_newton": _yaml_number(calibration.counts_per_newton),
              "residual_n": _yaml_number(calibration.residual_n)}
    new_text = _replace_load_cell_values(text, values)
    try:
        if new_text is not None:
            write_text_atomic(rig_path, new_text)
        else:  # a flow-style block: write the whole rig (the backup keeps the comments)
            rig = load_rig(rig_path)
            save_rig(dataclasses.replace(rig, load_cell=calibration.to_config(rig.load_cell)), rig_path)
        loaded = load_rig(rig_path).load_cell
        if not (loaded.offset_counts == calibration.offset_counts
                and loaded.counts_per_newton == calibration.counts_per_newton):
            raise ValueError("the rig file did not take the new values")
    except Exception:
        shutil.copy2(backup, rig_path)
        raise
    return backup


def run_calibration(rig_path, masses_g=None, samples=20, settle=3, max_noise_counts=500.0,
                    prompt=None, say=print, timeout_s=30.0):
    """The interactive calibration in the module docstring. Returns (calibration,
    points, backup path). ``prompt(text)`` waits for the operator (default ``input``)."""
    from fishdrake.hardware.loadcell import LoadCellCalibration
    from fishdrake.hardware.rig import load_rig

    prompt = prompt or input
    rig = load_rig(rig_path)
    cell = rig.load_cell
    if not cell.port:
        raise ValueError(f"rig config {rig_path}: load_cell.port is empty; give the Arduino's serial device")
    masses = [float(m) for m in (masses_g if masses_g is not None else cell.calibration_masses_g)]
    if not masses or any(not (math.isfinite(m) and m > 0) for m in masses) or len(set(masses)) != len(masses):
        raise ValueError(f"calibration masses {masses} g: give one or more different positive masses")
    if not (samples >= 2 and settle >= 0 and max_noise_counts > 0):
        raise ValueError("need --samples ≥ 2, --settle ≥ 0 and --max-noise-counts > 0")
    points = []
    with LoadCellReader(cell.port, cell.baud, keep=max(2000, 2 * (samples + settle))) as reader:
        say(f"load cell on {cell.port} @ {cell.baud} baud; {samples} samples per point")
        for mass in [0.0] + masses:
            prompt("Remove every mass from the load cell, then press Enter: " if mass == 0 else
                   f"Put the {mass:g} g mass on the load cell, then press Enter: ")
            point = measure_point(reader, mass, samples, settle, max_noise_counts, timeout_s)
            say(f"  {mass:5g} g: {point.mean_counts:12.1f} counts ± {point.spread_counts:.1f} "
                f"(spread of {point.samples} samples)")
            points.append(point)
    check_increasing(points)
    fit = calibrate([q.mass_g for q in points], [q.mean_counts for q in points], cell.thrust_sign)
    calibration = LoadCellCalibration(fit.offset_counts, fit.counts_per_newton, fit.residual_n, cell.thrust_sign)
    backup = write_calibration(rig_path, calibration)
    say(f"counts per newton: {calibration.counts_per_newton:.1f}; offset: {calibration.offset_counts:.1f} counts; "
        f"RMS residual: {calibration.residual_n * 1e3:.4f} mN ({calibration.residual_n / G * 1e6:.1f} mg)")
    say(f"written to {rig_path}; the previous file is kept as {backup}")
    return calibration, points, backup


def register(subparsers):
    """Adds ``calibrate-load-cell`` to the ``fishdrake`` subparsers."""
    parser = subparsers.add_parser(
        "calibrate-load-cell", help="calibrate the rig's load cell with known masses; writes the rig file",
        description="Tares the load cell, asks for each known mass, fits counts per newton and the offset "
                    "from averaged samples, and writes them into the rig file (the old file kept as "
                    "<rig>.<time>.bak). Refuses saturated, noisy or non-increasing readings.")
    parser.add_argument("--rig", default=None, help="rig YAML (default: the shipped hw/rig.yaml)")
    parser.add_argument("--masses", default=None,
                        help="known masses in g, comma-separated (default: the rig's calibration_masses_g)")
    parser.add_argument("--samples", type=int, default=20, help="samples averaged per point (default 20)")
    parser.add_argument("--settle", type=int, default=3, help="samples dropped after each prompt (default 3)")
    parser.add_argument("--max-noise-counts", type=float, default=500.0,
                        help="largest spread (standard deviation) of a point's samples [counts] (default 500)")
    parser.set_defaults(func=_run)


def _run(args):
    from fishdrake.hardware.rig import DEFAULT_RIG_FILE
    masses = None
    if args.masses is not None:
        try:
            masses = [float(m) for m in args.masses.split(",") if m.strip()]
        except ValueError:
            raise ValueError(f"--masses {args.masses!r}: give masses in g separated by commas, e.g. 4,6.5") from None
    try:
        run_calibration(args.rig or DEFAULT_RIG_FILE, masses, args.samples, args.settle, args.max_noise_counts)
    except CalibrationRefused as refused:
        raise ValueError(f"calibration refused, rig file unchanged: {refused}") from None
    return 0
