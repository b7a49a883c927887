"""The virtual-mass calibration as a study (thesis Table 5.1, eq. 20–21).

Eq. (21) with the fin's 188.6 mm width gives m = 27.85 kg/m and thrusts about 100× the
rig's. ``fit_virtual_mass`` finds, for one scenario, the m whose simulated mean load-cell
thrust equals the species' measured mean; ``calibration_study`` does it for every species
and for variations of the two model inputs the thesis does not give and that the fit
leans on — the drag coefficients (the link shells' normal C_D) and the servo's
derivative time unit — on the one executor (``fishdrake.executor``).

What it shows (measured here, see ``fishdrake table``): no single m fits the three species.
The fitted m absorbs the link shells' mean drag (small since the fin's normal force is
the reactive term alone: +0.93 mN of the trevally's 29.8, −1.79 of the butterfish's 19.81;
it depends on C_D and on the tracking phase) and whatever the thesis's elongated-body
thrust misses for each gait; the boxfish's one-joint drive has no mean link drag by
symmetry, so its fit is the Lighthill term's alone. So the tool fits and
ships one m per species (``fishdrake/scenarios/species.yaml``) and recommends none for all.
"""

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from fishdrake.scenario import Scenario, tethered_twin
from fishdrake.species import get_species

DRAG_COEFFICIENTS = (0.8, 1.2, 1.6, 2.0)  # normal C_D of the link shells, the study's range
DERIVATIVE_UNITS_S = (0.5e-3, 1e-3, 2e-3)  # the servo's ė time unit (fishdrake.servo)
SETTLING_PERIODS = 2  # whole periods between the ramp and a fit's analysis window


def _with_mass(scenario, m):
    return dataclasses.replace(scenario, hydro=dataclasses.replace(scenario.hydro, virtual_mass_kg_m=float(m)))


def fit_virtual_mass(scenario, iterations=8, tolerance=1e-4):
    """The m [kg/m] that reproduces the scenario's species' measured mean thrust.

    Tethered, the Lighthill term is ∝ m while the links' drag and inertial reactions are
    not — but the thrust loads the servos, so the tail's motion shifts with m. Each
    iteration re-linearizes T_cell(m) ≈ m·t_L + D from a run at the current m and solves
    again, until m moves by less than ``tolerance`` (relative). A species whose drag alone
    exceeds its measured thrust gets m = 0. Returns a dict (JSON-able): m, the m the
    Lighthill term alone would need (target / t_L), t_L [N per kg/m], D [N], the mean
    thrust reached [N], the runs it took."""
    from fishdrake.simulate import minimum_duration_s, run
    from fishdrake.station import desired_trajectory, virtual_mass_from

    target = get_species(scenario.species).reference.mean_thrust_mN * 1e-3
    # Two settling periods after the ramp before the summary's window: the mean thrust is
    # then the periodic state's (the first period after the ramp still carries start-up).
    period = desired_trajectory(scenario).period_s
    scenario = dataclasses.replace(scenario, duration_s=minimum_duration_s(scenario) + SETTLING_PERIODS * period)
    m = virtual_mass_from(scenario) if scenario.hydro.virtual_mass_kg_m is None else scenario.hydro.virtual_mass_kg_m
    runs = 0
    for _ in range(iterations):
        summary = run(_with_mass(scenario, m)).summary
        runs += 1
        t_unit = summary.mean_lighthill_thrust_n / summary.virtual_mass_kg_m if summary.virtual_mass_kg_m else np.nan
        rest = summary.mean_thrust_n - summary.mean_lighthill_thrust_n
        m_new = max((target - rest) / t_unit, 0.0)
        converged = abs(m_new - m) <= tolerance * max(m, 1e-9)
        m = m_new
        if converged or m == 0.0:
            break
    return {"species": scenario.species, "m_kg_m": float(m), "m_lighthill_only_kg_m": float(target / t_unit),
            "lighthill_per_mass_n_per_kg_m": float(t_unit), "drag_and_inertia_n": float(rest),
            "mean_thrust_n": float(summary.mean_thrust_n), "target_thrust_n": target, "runs": runs}


def _fit_from_text(scenario_text):
    from pydrake.common.yaml import yaml_load_typed

    return fit_virtual_mass(yaml_load_typed(schema=Scenario, data=scenario_text, defaults=Scenario()))


@dataclass
class CalibrationStudy:
    fits: dict  # species → fit_virtual_mass() at the scenario's settings
    drag: dict = field(default_factory=dict)  # species → {C_D: m}
    derivative: dict = field(default_factory=dict)  # species → {unit [s]: m}

    @property
    def spread(self):
        """max m / min m over the species at the scenarios' settings."""
        values = [f["m_kg_m"] for f in self.fits.values() if f["m_kg_m"] > 0]
        return max(values) / min(values) if values else float("nan")


def calibration_study(scenarios, drag_coefficients=DRAG_COEFFICIENTS, derivative_units_s=DERIVATIVE_UNITS_S,
                      workers=None, scheduler=None, progress=True, store=None):
    """Fits m for each scenario, then again with the link shells' normal C_D set to
    each of ``drag_coefficients`` and the servo's derivative unit to each of
    ``derivative_units_s`` (empty tuples: just the fits), every fit one task on the
    executor. ``store``: a JSON-lines file (``executor.ResultStore``) each finished fit is
    written to at once; a later call with the same file runs only the fits it lacks (a
    fit's key holds a hash of its scenario, so a changed model is fitted afresh)."""
    import hashlib

    from pydrake.common.yaml import yaml_dump_typed

    from fishdrake.executor import map_items

    items, keys = [], []
    for scenario in scenarios:
        items.append(scenario)
        keys.append((scenario.species, "base", 0.0))
        for cd in drag_coefficients:
            # The links' shells only: the fin's normal force is the reactive term (its eq. 19
            # normal coefficient stays the scenario's, 0 by default).
            items.append(dataclasses.replace(scenario, hydro=dataclasses.replace(scenario.hydro, link_normal_cd=cd)))
            keys.append((scenario.species, "drag", cd))
        for unit in derivative_units_s:
            items.append(dataclasses.replace(scenario, servo=dataclasses.replace(
                scenario.servo, derivative_time_unit_s=unit)))
            keys.append((scenario.species, "derivative", unit))
    texts = [yaml_dump_typed(item, schema=Scenario) for item in items]
    names = [f"{s}-{kind}-{value:g}-{hashlib.sha256(text.encode()).hexdigest()[:12]}"
             for (s, kind, value), text in zip(keys, texts)]
    outcomes = map_items(_fit_from_text, texts, names, workers=workers, scheduler=scheduler,
                         progress=progress and "calibrating the virtual mass", unit="fit", store=store)
    study = CalibrationStudy({})
    for (species, kind, value), outcome in zip(keys, outcomes):
        result = _outcome_value(outcome)
        if kind == "base":
            study.fits[species] = result
        else:
            getattr(study, kind).setdefault(species, {})[value] = result["m_kg_m"]
    return study


def _outcome_value(outcome):
    if not outcome.ok:
        raise RuntimeError(f"the calibration fit {outcome.key} failed: {outcome.error}")
    return outcome.result


def plot_study(study, path, dpi=110):
    """The fitted m per species against the drag coefficient and the derivative unit,
    with the Lighthill-only m and eq. (21)'s first-principles value for scale."""
    from fishdrake.hydrodynamics import virtual_mass_per_length
    from fishdrake.plotting import _new_figure

    fig = _new_figure(11, 4.2)
    axes = fig.subplots(1, 2)
    first_principles = virtual_mass_per_length()
    for species, fit in study.fits.items():
        line = None
        if species in study.drag:
            cds = sorted(study.drag[species])
            (line,) = axes[0].plot(cds, [study.drag[species][c] for c in cds], "o-", label=f"{species}: fitted m")
            axes[0].axhline(fit["m_lighthill_only_kg_m"], color=line.get_color(), ls=":", lw=1,
                            label=f"{species}: Lighthill term alone")
        if species in study.derivative:
            units = sorted(study.derivative[species])
            axes[1].plot(np.array(units) * 1e3, [study.derivative[species][u] for u in units], "o-",
                         color=None if line is None else line.get_color(), label=species)
    for ax in axes:
        ax.axhline(first_principles, color="k", ls="--", lw=1, label=f"eq. (21): {first_principles:.1f} kg/m")
        ax.set_yscale("log")
        ax.set_ylabel("virtual mass m (kg/m)")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_xlabel("normal drag coefficient C_D of the link shells")
    axes[0].set_title("m fitted to Table 5.1's mean thrust vs C_D")
    axes[1].set_xlabel("servo derivative time unit (ms)")
    axes[1].set_title("m fitted vs the servo's derivative unit")
    axes[0].legend(fontsize=7, loc="best")
    axes[1].legend(fontsize=7, loc="best")
    fig.savefig(path, dpi=dpi)
    return path


# --- Refitting the shipped masses (a checkout's species.yaml) -------------------------

# scenario → the species whose m it takes, when its thrust model (form, ∂h/∂t reading) is
# the species'; a scenario with another thrust model is fitted on its own (tethered).
SHARES = {"trevally_wave": "trevally", "trevally_free": "trevally"}


def replace_mass(text, scenario_name, mass):
    import re

    """``text`` with the first ``virtual_mass_kg_m:`` inside the top-level block ``scenario_name`` set to ``mass``."""
    block = re.search(rf"^{re.escape(scenario_name)}:\n((?:[ #].*\n|\n)*)", text, flags=re.M)
    if block is None:
        raise ValueError(f"species.yaml has no scenario {scenario_name!r}")
    body, count = re.subn(r"(virtual_mass_kg_m:\s*)[-+0-9.eE]+", rf"\g<1>{mass:.4g}", block.group(1), count=1)
    if count != 1:
        raise ValueError(f"scenario {scenario_name!r} sets no virtual_mass_kg_m")
    return text[:block.start(1)] + body + text[block.end(1):]


def refit_main():
    """``python -m fishdrake.calibration [--dry-run]``: refits the shipped virtual masses with
    the current model and writes them, with the provenance line (date, commit), into
    ``fishdrake/scenarios/species.yaml`` (a checkout's: the file the package ships). For each
    species ``fit_virtual_mass`` on its shipped scenario; ``trevally_wave`` and
    ``trevally_free`` take the trevally's value (``SHARES``) unless their thrust model
    differs (``trevally_free``'s large-amplitude form), then they are fitted tethered."""
    import argparse
    import datetime
    import pathlib
    import re
    import subprocess

    from fishdrake.scenario import load_scenario, thrust_model
    from fishdrake.species import SPECIES_NAMES

    parser = argparse.ArgumentParser(prog="python -m fishdrake.calibration",
                                     description="refit the shipped virtual masses into species.yaml")
    parser.add_argument("--dry-run", action="store_true", help="print the fits, write nothing")
    args = parser.parse_args()
    path = pathlib.Path(__file__).resolve().parent / "scenarios" / "species.yaml"
    text = path.read_text()
    fits = {}
    for species in SPECIES_NAMES:
        fit = fit_virtual_mass(load_scenario(scenario_name=species))
        fits[species] = fit["m_kg_m"]
        print(f"{species:10s} m = {fit['m_kg_m']:.4g} kg/m: tethered mean {fit['mean_thrust_n'] * 1e3:.3f} mN "
              f"(target {fit['target_thrust_n'] * 1e3:.2f}), Lighthill alone would need {fit['m_lighthill_only_kg_m']:.4g}, "
              f"drag + inertia mean {fit['drag_and_inertia_n'] * 1e3:+.2f} mN, {fit['runs']} runs")
        text = replace_mass(text, species, fit["m_kg_m"])
    for name, species in SHARES.items():
        scenario = load_scenario(scenario_name=name)
        model = thrust_model(scenario)
        if model == thrust_model(load_scenario(scenario_name=species)):
            text = replace_mass(text, name, fits[species])
            continue
        fit = fit_virtual_mass(tethered_twin(scenario))
        print(f"{name:10s} m = {fit['m_kg_m']:.4g} kg/m ({model[0]} form, {model[1]} reading, tethered): mean "
              f"{fit['mean_thrust_n'] * 1e3:.3f} mN (target {fit['target_thrust_n'] * 1e3:.2f}), {fit['runs']} runs")
        text = replace_mass(text, name, fit["m_kg_m"])
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=path.parent, capture_output=True,
                            text=True).stdout.strip() or "unknown"
    text, count = re.subn(r"measured \d{4}-\d{2}-\d{2}(?: at [0-9a-f]+)?",
                          f"measured {datetime.date.today().isoformat()} at {commit}", text, count=1)
    if args.dry_run:
        return
    path.write_text(text)
    print(f"wrote {path}{'' if count else ' (no provenance line found to date)'}")


if __name__ == "__main__":
    refit_main()
