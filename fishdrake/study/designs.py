"""What the study returns: one optimum (``OptimalDesign``: its objective, drive, fine check,
binding constraints and solver status) and one species × N row (``DesignResult``), with the
warning that names every solve that ended without a solution status."""

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from fishdrake.study.measures import DesignCheck
from fishdrake.study.problem import CONSTRAINT_TORQUE_FRACTION
from fishdrake.waves import HarmonicDrive

#: Below this S_sum [m²] (0.1 mm²) a chain matches its wave but for the idle joints' 1e-6 rad.
MATCH_S_SUM_M2 = 1e-7


def check_flags(check):
    """A DesignCheck's flags: the servos cannot drive it, or its net thrust (the load cell's
    mean) is not positive, so the tail would not swim forward."""
    flags = [] if check.feasible else ["CANNOT DRIVE"]
    if not check.net_thrust_n > 0:
        flags.append(f"NET THRUST {check.net_thrust_n * 1e3:.3g} mN ≤ 0")
    return flags


@dataclass
class OptimalDesign:
    """One optimum of the design question: its objective, bound and the constraints that bind."""

    objective: str  # "S_sum" (min), "thrust" (max Lighthill mean), "speed" (max eq. 28 speed)
    s_sum_bound_m2: float  # ε of the ε-constraint S_sum ≤ ε (inf: none)
    drive: HarmonicDrive
    check: DesignCheck  # the fine check (CHECK_OVERSAMPLING × samples)
    binding: tuple  # the active constraints at the solution (see ``binding_constraints``)
    solver_status: str = ""
    solver_success: bool = True
    validation: object = None  # a Validation once run in the swim diagram
    links_on_wave: tuple = ()  # links whose period-mean error area is ≈ 0 (1-based)
    line_bound: float = CONSTRAINT_TORQUE_FRACTION  # the sampled motor line's bound in the last solve
    command: HarmonicDrive = None  # the goal positions sent to the servos (None: the motion itself, no servo model)
    gains: tuple = ()  # (P, I, D) per joint the command is for (Dynamixel units)
    command_residual: np.ndarray = None  # per joint: the effort's harmonics the one-harmonic command leaves out
    line_margin: float = 0.0  # the share of the motor line the design was held off (ServoLimits.line_margin)
    perturbation: str = ""  # a sensitivity re-solve: what was changed ("" for the study's own optima)
    band_thrust_n: np.ndarray = None  # Lighthill's mean thrust under each calibration (DesignResult.band_labels)
    band_speed_m_s: np.ndarray = None  # the speed under each calibration, the motion held fixed

    @property
    def sent(self):
        """What the servos receive: the command, or the motion where the study has no servo model."""
        return self.drive if self.command is None else self.command

    @property
    def lengths_m(self):
        return self.check.lengths_m

    @property
    def frequency_hz(self):
        return float(self.drive.frequency_hz[0])

    @property
    def flags(self):
        """What keeps this optimum from being buildable as it stands ([] when nothing does)."""
        return ([] if self.solver_success else [f"WARNING {self.solver_status}"]) + check_flags(self.check)

    @property
    def verdict(self):
        """"ok", or its flags joined by "; "."""
        return "; ".join(self.flags) or "ok"

    @property
    def label(self):
        if self.objective == "S_sum":
            return "min S_sum"
        if self.objective == "speed":
            return "max speed"
        return "max thrust" + ("" if not np.isfinite(self.s_sum_bound_m2) else
                               f", S_sum ≤ {self.s_sum_bound_m2 * 1e6:.0f} mm²")


@dataclass
class DesignResult:
    """The study's result for one species and N: the wave-following chain, the S_sum optimum under
    the servos, the thrust front and the fastest design, each with its fine check."""
    species: str
    num_links: int
    frequency_hz: float
    kinematic: DesignCheck = None  # the thesis's wave-following optimum
    drivable: DesignCheck = None  # the S_sum optimum at the species' frequency under the servos
    drive: HarmonicDrive = None  # its joint drive
    solver: str = ""
    solver_status: str = ""
    wall_time_s: float = 0.0
    infeasible_reason: str = ""  # N links do not fit in the tail
    base: str = "pinned"  # the one base convention both designs are scored with
    lower_bounds_m: np.ndarray = None  # per-link minimum lengths [m]
    solver_success: bool = True  # False: the solver ended without a solution status
    s_sum_design: OptimalDesign = None  # the drivable optimum with its binding constraints
    front: list = dataclasses.field(default_factory=list)  # max thrust for S_sum ≤ ε, ε ascending
    speed_design: OptimalDesign = None  # max eq. (28) speed
    frequency_bounds_hz: tuple = ()
    virtual_mass_kg_m: float = math.nan  # the Lighthill m the thrust and torques used
    virtual_mass_source: str = ""  # study_virtual_mass: given, the species' fitted value, or eq. (21)
    s_sum_budget_m2: float = math.inf  # the biomimicry budget: the front's point at budget × the S_sum optimum's
    s_sum_budget_factor: float = math.nan  # that budget over the S_sum optimum's S_sum
    min_pitch_m: float = math.nan  # the minimum joint pitch the links were held to [m]
    line_margin: float = math.nan  # the share of the motor line every design leaves unused
    sensitivity: list = dataclasses.field(default_factory=list)  # the budget point re-solved with a bound moved
    band_labels: tuple = ()  # the calibrations of the designs' bands (band_thrust_n, band_speed_m_s)
    band_virtual_masses_kg_m: np.ndarray = None  # their virtual masses m [kg/m]
    fitted_tip_rms_m_s: float = math.nan  # the tip's RMS lateral velocity of the drive the species' fit is on
    seeded: list = dataclasses.field(default_factory=list)  # designs replaced by a solve from the N − 1 optimum

    @property
    def budget_design(self):
        """The front's point at the S_sum budget (the unbounded end when the budget does not bind; None
        without a front)."""
        if not self.front:
            return None
        if np.isfinite(self.s_sum_budget_m2):
            for d in self.front:
                if abs(d.s_sum_bound_m2 - self.s_sum_budget_m2) <= 1e-9 * self.s_sum_budget_m2:
                    return d
        return self.front[-1]

    @property
    def fits(self):
        return not self.infeasible_reason

    @property
    def designs(self):
        """Every optimum of this row: the S_sum optimum, the thrust front, the speed optimum."""
        return [d for d in [self.s_sum_design, *self.front, self.speed_design] if d is not None]

    @property
    def warning(self):
        """One line naming every solve that ended without a solution status, else ""."""
        parts = []
        if not self.solver_success:
            why = ""
            if self.drivable is not None and self.drivable.s_sum_m2 < MATCH_S_SUM_M2:
                why = " (the chain matches the wave, S_sum ≈ 0)"
            parts.append(f"the S_sum optimum ended with {self.solver_status}, not a solution{why}; the drivable "
                         f"design is the best of its last iterate and its start")
        for d in [*self.front, self.speed_design]:
            if d is not None and not d.solver_success:
                why = ""
                if d.links_on_wave:
                    why = f" (link {', '.join(map(str, d.links_on_wave))} lies on the wave)"
                parts.append(f"'{d.label}' ended with {d.solver_status}, not a solution{why}; shown: the best "
                             f"within its bound of its last iterate and its neighbours on the front")
        if not parts:
            return ""
        return f"{self.species}, N = {self.num_links}: {self.solver}: " + "; ".join(parts)
