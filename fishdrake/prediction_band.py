"""The band a prediction carries: the same run under each calibration and each model choice
the thesis leaves open, one at a time, and the envelope of what they give.

A figure the model predicts (a free speed and its Strouhal number, a tethered mean thrust
away from the fitted drives, the speed eq. 28 gives from it) rests on the added-mass
coefficient's calibration and on choices the thesis does not make. ``prediction_band``
reruns the scenario with

- **calibration** (``CALIBRATION_SOURCES``): the joint fit, each species' own fit applied
  to this run, and eq. (21)'s first-principles C_m = 1 — when the scenario sets no m;
- **model** (``model_variants``): the link shells' normal C_D at 0.6 and 2.0 (a rounded
  shell to a flat plate broadside; shipped 1.2), the other thrust form, the other reading
  of ∂h/∂t — each with C_m of the scenario's calibration refitted for that model (the
  shipped table, ``calibration_table``), so the band is what the choice changes once the
  tethered datum is matched again;
- **body** (``BODY_INPUTS``, lateral runs only): the forebody's mass, yaw inertia, centre of
  mass and sway added mass, each halved and doubled (the thesis gives none of them for a free
  swimmer).

The band of a quantity is [min, max] over the run itself and every variant. It is wide:
the calibration alone spans the species' fits, 17× apart. That width is the answer's
uncertainty, not a defect of the band.
"""

import dataclasses

import numpy as np

from fishdrake.calibration_table import CALIBRATIONS, coefficient_for, eq21_mass_per_coefficient, load_table, model_of
from fishdrake.species import SPECIES_NAMES

#: The quantities a band is given for (``RunSummary`` fields, SI).
TETHERED_QUANTITIES = ("mean_thrust_n", "steady_speed_m_s", "strouhal_number")
FREE_QUANTITIES = ("steady_speed_m_s", "strouhal_number", "speed_oscillation_m_s")
#: The link shells' normal C_D the band runs beside the scenario's.
LINK_NORMAL_CD_RANGE = (0.6, 2.0)
#: Factors on the forebody's unmeasured inputs in a lateral run (``BODY_INPUTS``).
BODY_FACTORS = (0.5, 2.0)
#: The forebody's inputs a lateral run's recoil rests on and the thesis does not give for a
#: free swimmer (``SwimConfig``): its mass, yaw inertia, where its centre of mass sits ahead
#: of joint 1, and its sway added mass (Table 3.4's Y_am is the rig's).
BODY_INPUTS = (("body_mass_kg", "forebody mass"), ("J_bz_kg_m2", "forebody yaw inertia"),
               ("center_of_mass_ahead_m", "forebody centre of mass ahead of joint 1"),
               ("Y_am_kg", "sway added mass Y_am"))
EQ21_SOURCE = "eq. (21), C_m = 1"
OTHER_FORM = {"thesis": "large_amplitude", "large_amplitude": "thesis", "full_w": "thesis"}
OTHER_READING = {"material": "eulerian", "eulerian": "material"}


@dataclasses.dataclass
class Variant:
    """One run of a prediction's band: what was changed (in words), its kind (calibration, model or
    body) and the scenario that runs it."""
    source: str  # what was changed, in words
    kind: str  # "calibration", "model" or "body"
    scenario: object


def _with_hydro(scenario, **changes):
    return dataclasses.replace(scenario, hydro=dataclasses.replace(scenario.hydro, **changes))


def calibration_variants(scenario):
    """The scenario under each calibration it does not use itself (none when it sets m)."""
    hydro = scenario.hydro
    if hydro.virtual_mass_kg_m is not None:
        return []
    unit = eq21_mass_per_coefficient(scenario.tail.fin_width_m, hydro.water_density_kg_m3)
    out = []
    if hydro.calibration != "joint":
        out.append(Variant("joint fit of the three species", "calibration", _with_hydro(scenario, calibration="joint")))
    for species in SPECIES_NAMES:
        if hydro.calibration == "per_species" and species == scenario.species:
            continue
        coefficient, _ = coefficient_for(hydro, species, "per_species")
        out.append(Variant(f"{species}'s own fit (C_m {coefficient:.3g})", "calibration",
                           _with_hydro(scenario, virtual_mass_kg_m=float(coefficient * unit))))
    if hydro.calibration != "eq21":
        out.append(Variant(EQ21_SOURCE, "calibration", _with_hydro(scenario, calibration="eq21", beta=1.0)))
    return out


def model_changes(thrust_form, dh_dt_reading, link_normal_cd):
    """(source, {HydroConfig field: value}) for each model choice the band changes alone
    from the model (thrust form, ∂h/∂t reading, link C_D): the link shells' C_D across
    ``LINK_NORMAL_CD_RANGE``, the other thrust form, the other reading. The calibration table
    holds a fit of each for its shipped models (``calibration.TABLE_MODELS``). No Drake."""
    changes = [(f"link shells' C_D {cd:g}", {"link_normal_cd": cd}) for cd in LINK_NORMAL_CD_RANGE
               if not np.isclose(cd, link_normal_cd)]
    changes.append((f"thrust form {OTHER_FORM[thrust_form]}", {"thrust_form": OTHER_FORM[thrust_form]}))
    changes.append((f"∂h/∂t read {OTHER_READING[dh_dt_reading]}", {"dh_dt_reading": OTHER_READING[dh_dt_reading]}))
    return changes


def model_variants(scenario):
    """The scenario under each model choice changed alone (``model_changes``), C_m refitted
    for it where the scenario's m is calibrated (a model the table lacks is left out)."""
    hydro = scenario.hydro
    changes = model_changes(hydro.thrust_form, hydro.dh_dt_reading, hydro.link_normal_cd)
    out = []
    table = load_table()
    for source, change in changes:
        variant = _with_hydro(scenario, **change)
        if hydro.virtual_mass_kg_m is None and hydro.calibration != "eq21" and model_of(variant.hydro) not in table:
            continue
        out.append(Variant(source, "model", variant))
    return out


def body_variants(scenario):
    """A lateral run's forebody mass and yaw inertia scaled by ``BODY_FACTORS`` one at a time."""
    if scenario.coupling != "free" or not scenario.swim.lateral_dynamics:
        return []
    out = []
    for field, name in BODY_INPUTS:
        for factor in BODY_FACTORS:
            value = getattr(scenario.swim, field) * factor
            out.append(Variant(f"{name} ×{factor:g} ({value:.3g})", "body", dataclasses.replace(
                scenario, swim=dataclasses.replace(scenario.swim, **{field: value}))))
    return out


def band_variants(scenario):
    """Every variant of ``scenario``'s band: its calibrations, its model choices and (with sway and
    yaw free) the forebody's inputs."""
    return calibration_variants(scenario) + model_variants(scenario) + body_variants(scenario)


def quantities_of(scenario):
    """The summary quantities a band spans: the free swimmer's or the tethered rig's."""
    return FREE_QUANTITIES if scenario.coupling == "free" else TETHERED_QUANTITIES


def prediction_band(scenario, central, progress=False, runner=None):
    """The band of ``scenario``'s predicted figures around its run's ``central`` summary:
    a dict (JSON-able) {quantity: [low, high], "sources": [the variants' sources],
    "variants": [{source, kind, virtual_mass_kg_m, quantity: value…}], "failed": [...]}.
    A variant that fails (diverges, raises) is listed under "failed" and left out."""
    if runner is None:
        from fishdrake.simulate import run as runner
    variants = band_variants(scenario)
    names = quantities_of(scenario)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(variants), unit="run", leave=False, desc="prediction band")
    rows, failed = [], []
    for variant in variants:
        try:
            summary = runner(variant.scenario).summary
            values = {q: float(getattr(summary, q)) for q in names}
            if not all(np.isfinite(v) for v in values.values()):
                raise FloatingPointError("a figure is not finite")
            rows.append(dict(source=variant.source, kind=variant.kind,
                             virtual_mass_kg_m=float(summary.virtual_mass_kg_m), **values))
        except (FloatingPointError, RuntimeError, ValueError) as error:
            failed.append({"source": variant.source, "error": str(error)})
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    band = _envelope(central, rows, names)
    # The same envelope over the calibrated variants alone (eq. 21's first-principles C_m,
    # ~100× the fits, left out): what the data the model was fitted on leave open.
    band["calibrated"] = _envelope(central, [r for r in rows if not r["source"].startswith(EQ21_SOURCE)], names)
    band["sources"] = [row["source"] for row in rows]
    band["variants"] = rows
    band["failed"] = failed
    return band


def _envelope(central, rows, names):
    """{quantity: [min, max]} over the central run and ``rows``, non-finite values left out."""
    out = {}
    for q in names:
        values = [v for v in [float(getattr(central, q))] + [row[q] for row in rows] if np.isfinite(v)]
        out[q] = [min(values), max(values)] if values else [float("nan"), float("nan")]
    return out


def band_rows(band, central, scale=None):
    """(quantity, this run, low and high without eq. 21, low, high, lowest from, highest
    from) per quantity, in the
    display units of ``scale`` {quantity: (label, factor)}."""
    scale = scale or DISPLAY
    out = []
    for q, (label, factor) in scale.items():
        if q not in band:
            continue
        low, high = band[q]
        rows = band["variants"]
        value = float(getattr(central, q))
        lowest, highest = "", ""
        if rows:
            first, last = min(rows, key=lambda r: r[q]), max(rows, key=lambda r: r[q])
            lowest = "this run" if value <= first[q] else first["source"]
            highest = "this run" if value >= last[q] else last["source"]
        c_low, c_high = band["calibrated"][q]
        out.append((label, value * factor, c_low * factor, c_high * factor, low * factor, high * factor,
                    lowest, highest))
    return out


DISPLAY = {"mean_thrust_n": ("mean thrust (mN)", 1e3), "steady_speed_m_s": ("forward speed (cm/s)", 100.0),
           "strouhal_number": ("Strouhal number", 1.0), "speed_oscillation_m_s": ("speed swing (cm/s)", 100.0)}

assert set(CALIBRATIONS) == {"joint", "per_species", "eq21"}  # the variants above name each
