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


#: The servos' motion matches the predicted response within these (amplitude ratio − 1, lag).
MOTION_TOLERANCE = 0.02
MOTION_LAG_TOLERANCE_DEG = 2.0
#: Within this relative difference the study's prediction counts as confirmed.
VALIDATION_TOLERANCE = 0.05


@dataclass
class Validation:
    """An optimum run in the swim diagram (``simulate.run``) against the study's prediction.

    ``tracked_*`` re-evaluates the study's model on the joint motion the simulated servos
    actually produced (their measured angles and rates over the analysis window), which
    separates the servos' tracking from the rest of the model; ``amplitude_ratio``,
    ``phase_lag_deg`` and ``harmonic_distortion`` describe that tracking per joint."""

    lighthill_thrust_n: float  # simulated mean of eq. (20) at the tip
    net_thrust_n: float  # simulated mean load-cell thrust
    speed_m_s: float  # simulated steady speed (eq. 22–28 driven by the load cell)
    predicted_lighthill_thrust_n: float
    predicted_net_thrust_n: float
    predicted_speed_m_s: float
    tracked_lighthill_thrust_n: float
    tracked_net_thrust_n: float
    amplitude_ratio: np.ndarray  # measured / predicted first-harmonic amplitude per joint (nan: idle joint)
    phase_lag_deg: np.ndarray  # per joint: the measured motion's lag behind the predicted one
    harmonic_distortion: np.ndarray  # RMS of the motion beyond its first harmonic / that harmonic's RMS
    wall_time_s: float
    # The free swim diagram (``free_validation_scenario``): its settled speed against the study's
    # swimming speed (DesignCheck.speed_m_s); nan where the run was not made.
    free_speed_m_s: float = math.nan
    predicted_free_speed_m_s: float = math.nan
    free_converged: bool = False  # settle_free_speed reached FREE_VALIDATION_TOLERANCE
    free_wall_time_s: float = math.nan

    @staticmethod
    def _difference(simulated, predicted):
        return (simulated - predicted) / abs(predicted) if predicted else math.nan

    @property
    def thrust_difference(self):
        return self._difference(self.lighthill_thrust_n, self.predicted_lighthill_thrust_n)

    @property
    def net_thrust_difference(self):
        return self._difference(self.net_thrust_n, self.predicted_net_thrust_n)

    @property
    def speed_difference(self):
        return self._difference(self.speed_m_s, self.predicted_speed_m_s)

    @property
    def tracked_thrust_difference(self):
        return self._difference(self.lighthill_thrust_n, self.tracked_lighthill_thrust_n)

    @property
    def free_speed_difference(self):
        return self._difference(self.free_speed_m_s, self.predicted_free_speed_m_s)

    @property
    def free_speed_error_percent(self):
        return self.free_speed_difference * 100

    @property
    def within_tolerance(self):
        """The tethered run: Lighthill's thrust and the rig's speed within VALIDATION_TOLERANCE."""
        return all(abs(d) <= VALIDATION_TOLERANCE for d in (self.thrust_difference, self.speed_difference))

    @property
    def free_within_tolerance(self):
        """The free run: the settled speed within VALIDATION_TOLERANCE of the study's."""
        return bool(abs(self.free_speed_difference) <= VALIDATION_TOLERANCE)

    @property
    def tracked_net_thrust_difference(self):
        return self._difference(self.net_thrust_n, self.tracked_net_thrust_n)

    def _tracking(self, moving):
        return ", ".join(f"joint {j + 1} {self.amplitude_ratio[j] * 100:.1f} %, lag {self.phase_lag_deg[j]:+.1f}°"
                         for j in moving)

    @property
    def reason(self):
        """Why the simulation differs from the study by more than VALIDATION_TOLERANCE ("" when
        it does not), by cause: the servos' motion (amplitude off by more than
        MOTION_TOLERANCE or lag beyond MOTION_LAG_TOLERANCE_DEG), else the water model on the
        motion they produced, else the net thrust's sensitivity to the motion's uncommanded
        harmonics, else the swim dynamics."""
        if self.within_tolerance:
            return ""
        moving = np.flatnonzero(np.isfinite(self.amplitude_ratio))
        if moving.size == 0:
            return "no joint moves"
        distorted = int(moving[np.argmax(self.harmonic_distortion[moving])])
        harmonics = (f"joint {distorted + 1} has {self.harmonic_distortion[distorted] * 100:.0f} % of its motion "
                     f"beyond the first harmonic")
        off = (np.abs(self.amplitude_ratio[moving] - 1) > MOTION_TOLERANCE) | \
            (np.abs(self.phase_lag_deg[moving]) > MOTION_LAG_TOLERANCE_DEG)
        if np.any(off):
            return (f"the servos' motion differs from the study's predicted response (amplitude reached, lag): "
                    f"{self._tracking(moving)}; {harmonics}")
        if abs(self.tracked_thrust_difference) > VALIDATION_TOLERANCE:
            return (f"the water model: the study's model on the simulated motion gives Lighthill's thrust "
                    f"{self.tracked_thrust_difference * 100:+.1f} % off the simulation's")
        if abs(self.net_thrust_difference) > abs(self.thrust_difference) + VALIDATION_TOLERANCE / 2:
            return (f"the net thrust is {self.net_thrust_difference * 100:+.1f} % off (Lighthill's "
                    f"{self.thrust_difference * 100:+.1f} %), and the speed follows it: the study's model on the "
                    f"simulated motion gives the net thrust within {abs(self.tracked_net_thrust_difference) * 100:.1f} "
                    f"%, so the panels' drag on the motion's uncommanded higher harmonics makes the difference "
                    f"(the motion: {self._tracking(moving)}; {harmonics})")
        return (f"the swim dynamics: thrust within {abs(self.thrust_difference) * 100:.1f} % and net thrust within "
                f"{abs(self.net_thrust_difference) * 100:.1f} %, speed {self.speed_difference * 100:+.1f} % (the "
                f"study's periodic surge against the simulated swim's)")
