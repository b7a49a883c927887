"""Tip displacement from the laser sensor (Baumer OM70, recorded through an oscilloscope
in the thesis, §4.2), imported from a CSV file.

The sensor maps its taught measuring range linearly to a voltage, so displacement is

    d = d_0 + (V − V_0)/(V_1 − V_0) · (d_1 − d_0)        [mm]

with the two calibration points (V_0, d_0), (V_1, d_1) of the rig (docs/hardware.md#the-laser; check
the OM70 variant's range and span on the rig). The CSV may carry header or metadata
cells (a Tektronix TDS 1002B export puts five columns per row, the time and the voltage
last); by default the last two numeric cells of each row are time [s] and voltage [V].
"""

import csv
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class LaserMap:
    """The laser sensor's analog output map: volts_0 → mm_0 and volts_1 → mm_1, linear between."""
    volts_0: float = 0.0  # output at the start of the range [V]
    volts_1: float = 10.0  # output at the end of the range [V]
    mm_0: float = 0.0  # displacement at volts_0 [mm]
    mm_1: float = 100.0  # displacement at volts_1 [mm]

    def __post_init__(self):
        if self.volts_1 == self.volts_0:
            raise ValueError(f"laser map needs two different voltages; got {self.volts_0} V twice")

    def millimetres(self, volts):
        """Displacement [mm] for output voltages ``volts`` [V]."""
        volts = np.asarray(volts, dtype=float)
        return self.mm_0 + (volts - self.volts_0) / (self.volts_1 - self.volts_0) * (self.mm_1 - self.mm_0)


def _number(cell):
    try:
        value = float(cell)
    except (TypeError, ValueError):
        return None
    return value if np.isfinite(value) else None


def load_tip_displacement_csv(path, laser_map=LaserMap(), time_column=None, volts_column=None,
                              centre=True):
    """(times [s], tip displacement [m]) from a CSV. Rows without two numbers are
    skipped (headers, metadata). ``centre`` subtracts the mean, leaving the lateral
    motion about the sensor's stand-off."""
    times, volts = [], []
    with open(path, newline="") as f:
        for row in csv.reader(f):
            if time_column is not None:
                t = _number(row[time_column]) if len(row) > max(time_column, volts_column) else None
                v = _number(row[volts_column]) if t is not None else None
            else:
                numbers = [x for x in (_number(c) for c in row) if x is not None]
                t, v = (numbers[-2], numbers[-1]) if len(numbers) >= 2 else (None, None)
            if t is None or v is None:
                continue
            times.append(t)
            volts.append(v)
    if len(times) < 2:
        raise ValueError(f"{path}: fewer than two (time, voltage) rows found")
    times = np.asarray(times)
    if np.any(np.diff(times) <= 0):
        raise ValueError(f"{path}: times are not strictly increasing; check time_column")
    d = laser_map.millimetres(volts) * 1e-3
    if centre:
        d = d - d.mean()
    return times, d
