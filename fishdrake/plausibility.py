"""Physical plausibility: values that are well-formed but cannot describe this rig, and
runs whose numbers blew up. One place, used by every way in (``scenario.validate_scenario``
for the command line, ``simulate.run`` and every sweep point; ``scenarios.lighthill_virtual_mass``
for ``analyze``, ``hw/run_tail.py`` and the link study; the study's heading limit).

The usual cause is a unit: g/m typed for kg/m, g for kg, mm for m, radians for degrees.
Each bound below is a parameter with its reason; a refusal names the field, the value
with its unit, the bound, and the value the other unit would give. Nothing here imports
Drake, so the checks run before anything is built.

A run that passes these checks can still diverge (an explicit added-mass load on a stiff
tail is unstable past a point the bounds cannot place exactly): ``check_run_outcome``
stops it as a failure (``RunDiverged``) instead of summarising non-finite or absurd numbers.
"""

import math

import numpy as np

#: Largest added-mass coefficient β accepted in eq. (21), m = ρπb²β/4 ("close to unity").
MAX_BETA = 2.0
#: The virtual mass may be at most this multiple of eq. (21)'s β = 1 value at the larger of
#: the scenario's fin width and the built fin's 188.6 mm (27.85 kg/m): eq. (21) is the
#: first-principles value and every fit to the rig's thrusts is far below it (0.2–4 kg/m).
#: Measured (`fishdrake simulate --virtual-mass M --duration 20`): the trevally runs at
#: 41.8 kg/m (1.5×, 6.2 N) and diverges at 55.7 kg/m (2×) and 233.5 kg/m (g/m for kg/m).
MAX_VIRTUAL_MASS_FACTOR = 1.5
BUILT_FIN_WIDTH_M = 0.1886  # Table 4.1
WATER_DENSITY_KG_M3 = 997.0  # Table 3.4
#: Largest body mass [kg]: water filling a 505 mm × 200 mm × 200 mm box around the fish
#: (a neutrally buoyant body of the thesis's size cannot weigh more); the built tail is 1.19 kg.
MAX_BODY_MASS_KG = 20.0
#: Longest tail dimension a scenario may give (fin width, link height) [m]: the 505 mm fish.
MAX_TAIL_DIMENSION_M = 0.505
#: Range of the servo's derivative time unit [s]: the XM430 works in 1 ms; the calibration
#: study spans 0.5–2 ms. 0 would divide by zero; a value in ms typed for s is 1000× too long.
DERIVATIVE_UNIT_RANGE_S = (1e-5, 0.1)
#: A harmonic drive whose largest amplitude is below this [deg] is taken for radians
#: typed for degrees (Table 5.1's amplitudes are 10–45°; 0.52 rad is 30°).
MIN_DRIVE_AMPLITUDE_DEG = 2.0
#: Smallest heading limit of the link study [deg]: below it a value in radians is likely
#: (the default 75° is 1.31 rad), and no tail can swim within a few degrees of its axis.
MIN_HEADING_DEG = 5.0
#: A run whose load cell reads more than this [N] at any instant of its window has
#: diverged: ~1000× the largest shipped peak (the boxfish's ~0.1 N measured) and 10 kgf on
#: a rig whose servos stall at 4.1 N·m.
DIVERGENCE_FORCE_N = 100.0


class RunDiverged(RuntimeError):
    """A run whose state or figures became non-finite or absurd: a failure, not a result.
    ``logs``: what the run logged (``simulate.RunLogs``), when it got that far."""

    logs = None


def max_virtual_mass_kg_m(fin_width_m=BUILT_FIN_WIDTH_M, rho=WATER_DENSITY_KG_M3):
    """The largest virtual mass accepted [kg/m]: ``MAX_VIRTUAL_MASS_FACTOR`` × eq. (21) with
    β = 1 at the larger of ``fin_width_m`` and the built fin."""
    width = max(float(fin_width_m), BUILT_FIN_WIDTH_M) if np.isfinite(fin_width_m) else BUILT_FIN_WIDTH_M
    return MAX_VIRTUAL_MASS_FACTOR * math.pi * rho * width**2 / 4.0


def check_virtual_mass(value, fin_width_m=BUILT_FIN_WIDTH_M, rho=WATER_DENSITY_KG_M3,
                       name="hydro.virtual_mass_kg_m"):
    """Refuses a virtual mass [kg/m] that is not finite, negative or above
    ``max_virtual_mass_kg_m``; returns it as a float."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ValueError(f"{name} = {value!r} must be a number of kg/m")
    value = float(value)
    if not math.isfinite(value) or value < 0:
        raise ValueError(f"{name} = {value!r} must be a finite number ≥ 0 kg/m")
    limit = max_virtual_mass_kg_m(fin_width_m, rho)
    if value > limit:
        raise ValueError(f"{name} = {value:g} kg/m is more than {MAX_VIRTUAL_MASS_FACTOR:g}× eq. (21)'s first-principles "
                         f"value for this fin ({limit:.1f} kg/m at most; the shipped fits are 0.2–4 kg/m): "
                         f"the value is in kg/m, and {value:g} g/m would be {value / 1000:g} kg/m")
    return value


def check_heading_limit_deg(value_deg, name="--max-heading"):
    """Refuses a heading limit outside [``MIN_HEADING_DEG``, 90) degrees; returns it."""
    if not np.isfinite(value_deg) or not 0 < value_deg < 90:
        raise ValueError(f"{name} {value_deg!r}: must be in (0, 90) degrees")
    if value_deg < MIN_HEADING_DEG:
        raise ValueError(f"{name} {value_deg:g}° is below {MIN_HEADING_DEG:g}°: the limit is in degrees "
                         f"({value_deg:g} rad would be {math.degrees(value_deg):.1f}°), and no tail swims within "
                         f"±{value_deg:g}° of its axis")
    return value_deg


def check_scenario(scenario):
    """Refuses a scenario (``fishdrake.scenario.Scenario``) whose values are well-formed but
    not this rig's, naming the field, the value with its unit and the bound. Returns it."""
    hydro, tail, swim = scenario.hydro, scenario.tail, scenario.swim
    if hydro.beta > MAX_BETA:
        raise ValueError(f"hydro.beta = {hydro.beta:g} is more than {MAX_BETA:g}: eq. (21)'s added-mass coefficient "
                         "is close to unity")
    check_virtual_mass(hydro.virtual_mass_kg_m, tail.fin_width_m, hydro.water_density_kg_m3)
    if swim.body_mass_kg > MAX_BODY_MASS_KG:
        raise ValueError(f"swim.body_mass_kg = {swim.body_mass_kg:g} kg is more than {MAX_BODY_MASS_KG:g} kg (water "
                         f"filling a box around the 505 mm fish): the mass is in kg, and {swim.body_mass_kg:g} g "
                         f"would be {swim.body_mass_kg / 1000:g} kg")
    for name in ("fin_width_m", "link_height_m"):
        value = getattr(tail, name)
        if value > MAX_TAIL_DIMENSION_M:
            raise ValueError(f"tail.{name} = {value:g} m is larger than the {MAX_TAIL_DIMENSION_M * 1e3:.0f} mm fish: "
                             f"lengths are in metres, and {value:g} mm would be {value / 1000:g} m")
    low, high = DERIVATIVE_UNIT_RANGE_S
    unit = scenario.servo.derivative_time_unit_s
    if not (np.isfinite(unit) and low <= unit <= high):
        raise ValueError(f"servo.derivative_time_unit_s = {unit!r} s must be in {low:g}…{high:g} s (the XM430's "
                         "derivative works in 1 ms = 0.001 s)")
    drive = scenario.drive
    if drive is not None and drive.amplitudes_deg:
        largest = max(abs(a) for a in drive.amplitudes_deg)
        if 0 < largest < MIN_DRIVE_AMPLITUDE_DEG:
            raise ValueError(f"drive.amplitudes_deg = {list(drive.amplitudes_deg)}: the largest is {largest:g}°, below "
                             f"{MIN_DRIVE_AMPLITUDE_DEG:g}°; amplitudes are in degrees, and {largest:g} rad would be "
                             f"{math.degrees(largest):.1f}°")
    return scenario


def _finite(value):
    values = np.asarray(value, dtype=float)
    return bool(np.all(np.isfinite(values)))


def check_run_outcome(summary, logs=None, force_limit_n=DIVERGENCE_FORCE_N):
    """Raises ``RunDiverged`` for a run (``simulate.RunSummary`` and its ``RunLogs``) whose
    logged signals hold a non-finite sample, whose thrust or speed figures are not finite,
    or whose load cell exceeds ``force_limit_n`` in its window, naming what and where."""
    if logs is not None:
        for name, data in logs.signals.items():
            bad = ~np.isfinite(np.asarray(data, dtype=float))
            if bad.any():
                first = int(np.argmax(bad.any(axis=1)))
                raise RunDiverged(f"the run diverged: {name} is not finite from t = {logs.time_s[first]:.3f} s; "
                                  "nothing is summarised (a virtual mass, gain or step outside the model's range)")
    for name in ("mean_thrust_n", "max_thrust_n", "min_thrust_n", "steady_speed_m_s"):
        if not _finite(getattr(summary, name)):
            raise RunDiverged(f"the run diverged: its {name} is {getattr(summary, name)}; nothing is summarised "
                              "(a virtual mass, gain or step outside the model's range)")
    peak = max(abs(summary.max_thrust_n), abs(summary.min_thrust_n))
    if peak > force_limit_n:
        raise RunDiverged(f"the run diverged: the load cell reached {peak:.3g} N in its window, more than "
                          f"{force_limit_n:g} N (fishdrake.plausibility.DIVERGENCE_FORCE_N, 10 kgf on servos that "
                          f"stall at 4.1 N·m); nothing is summarised (virtual mass m = "
                          f"{summary.virtual_mass_kg_m:g} kg/m: a value outside the model's range)")
    return summary
