"""Species presets: each fish's body wave, its robot drive and the thesis's results.

The three species of the thesis (§3.1.1, Table 5.1):
  trevally   (Caranx sexfasciatus, carangiform, eq. 4)
  butterfish (Pholis gunnellus, anguilliform, eq. 5)
  boxfish    (Ostracion cubicus, ostraciiform, eq. 6)

A user defines another species from the same pieces::

    Species("mackerel", "Scomber scombrus", "carangiform",
            wave=CarangiformWave(wave_number=0.95, frequency_hz=1.0),
            drive=HarmonicDrive.from_degrees([10, 15, 30], [0, -40, -80], 1.0))
"""

from dataclasses import dataclass

import numpy as np

from fishdrake.tail_design import DEFAULT_LINK_LENGTHS_M, DEFAULT_TAIL_START_M
from fishdrake.waves import (AnguilliformWave, BodyWave, CarangiformWave, HarmonicDrive,
                             OstraciiformWave)


@dataclass(frozen=True)
class ThesisResults:
    """Measured swimming performance of the built tail, thesis Table 5.1 (§5.2)."""

    mean_thrust_mN: float
    max_thrust_mN: float
    min_thrust_mN: float
    forward_speed_cm_s: float
    source: str = "thesis Table 5.1, §5.2 (load cell, 10 Hz; speed from eq. 22–28)"
    note: str = ""


@dataclass(frozen=True)
class Species:
    """A species preset: its name, scientific name and motion form, its body wave, the robot's drive
    (Table 5.1 for the presets), the thesis's measured results (``reference``) and where in the
    thesis they come from."""
    name: str
    scientific_name: str
    motion_form: str
    wave: BodyWave
    drive: HarmonicDrive  # the robot drive (Table 5.1 for the presets)
    reference: ThesisResults = None
    source: str = ""  # where in the thesis the wave and drive come from

    @property
    def num_joints(self):
        return self.drive.num_joints


def _trevally():
    return Species(
        name="trevally",
        scientific_name="Caranx sexfasciatus (bigeye trevally)",
        motion_form="carangiform",
        wave=CarangiformWave(frequency_hz=0.75),
        drive=HarmonicDrive.from_degrees([17.6, 17.0, 39.0], [-23.0, -35.0, -30.0], 0.75),
        reference=ThesisResults(29.8, 98.64, -49.41, 25.2),
        source="wave §3.1.1.1 eq. (4); drive and results Table 5.1",
    )


def _butterfish():
    return Species(
        name="butterfish",
        scientific_name="Pholis gunnellus (butterfish)",
        motion_form="anguilliform",
        wave=AnguilliformWave(frequency_hz=0.5),
        drive=HarmonicDrive.from_degrees([20.0, 30.0, 35.0], [-44.0, -44.0, -35.0], 0.5),
        reference=ThesisResults(19.81, 170.0, -173.0, 20.7),
        source="wave §3.1.1.2 eq. (5); drive and results Table 5.1",
    )


def _boxfish():
    peduncle = DEFAULT_TAIL_START_M + sum(DEFAULT_LINK_LENGTHS_M[:2])
    return Species(
        name="boxfish",
        scientific_name="Ostracion cubicus (boxfish)",
        motion_form="ostraciiform",
        wave=OstraciiformWave(peduncle_m=peduncle, amplitude_rad=np.deg2rad(20.0), frequency_hz=0.55),
        drive=HarmonicDrive.from_degrees([0.0, 0.0, 20.0], [0.0, 0.0, 0.0], 0.55),
        reference=ThesisResults(
            6.46, 30.3, 11.0, 10.2,
            note="Table 5.1 prints (11, 30.3) as max/min, which cannot bracket a mean of 6.46 mN; "
                 "kept as printed (stored as max 30.3, min 11.0) and not used in comparisons"),
        source="motion §3.1.1.3 eq. (6); drive and results Table 5.1",
    )


_PRESETS = {"trevally": _trevally, "butterfish": _butterfish, "boxfish": _boxfish}
SPECIES_NAMES = tuple(_PRESETS)
DEFAULT_SPECIES = "trevally"


def get_species(name):
    """The preset named ``name`` (one of SPECIES_NAMES)."""
    try:
        return _PRESETS[name]()
    except KeyError:
        raise ValueError(f"unknown species {name!r}; choose one of {', '.join(SPECIES_NAMES)}") from None
