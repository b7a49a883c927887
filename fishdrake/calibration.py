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
    from fishdrake.station import virtual_mass_from

    target = get_species(scenario.species).reference.mean_thrust_mN * 1e-3
    scenario = fit_scenario(scenario)
    try:
        m = virtual_mass_from(scenario)
    except (ValueError, FileNotFoundError):  # a model the shipped table has no fit for yet: a typical start
        m = 0.3
    runs = 0
    for _ in range(iterations):
        thrust, t_unit, rest = _mean_thrust_linearized(scenario, m)
        runs += 1
        m_new = max((target - rest) / t_unit, 0.0)
        converged = abs(m_new - m) <= tolerance * max(m, 1e-9)
        m = m_new
        if converged or m == 0.0:
            break
    return {"species": scenario.species, "m_kg_m": float(m), "m_lighthill_only_kg_m": float(target / t_unit),
            "lighthill_per_mass_n_per_kg_m": float(t_unit), "drag_and_inertia_n": float(rest),
            "mean_thrust_n": float(thrust), "target_thrust_n": target, "runs": runs}


def fit_scenario(scenario):
    """``scenario`` as a fit runs it: long enough for two settling periods after the ramp
    before the summary's window (the mean thrust is then the periodic state's; the first
    period after the ramp still carries start-up)."""
    from fishdrake.simulate import minimum_duration_s
    from fishdrake.station import desired_trajectory

    period = desired_trajectory(scenario).period_s
    return dataclasses.replace(scenario, duration_s=minimum_duration_s(scenario) + SETTLING_PERIODS * period)


def _mean_thrust_linearized(scenario, m):
    """(T_cell, T_cell per unit m of the Lighthill term, the rest) [N, N/(kg/m), N] of a
    tethered run at m: T_cell(m') ≈ m'·t_L + D near m."""
    from fishdrake.simulate import run

    summary = run(_with_mass(scenario, m)).summary
    t_unit = summary.mean_lighthill_thrust_n / m if m > 0 else np.nan
    return summary.mean_thrust_n, t_unit, summary.mean_thrust_n - summary.mean_lighthill_thrust_n


def joint_loss(thrusts_n, targets_n):
    """Σ ln²(T_i / M_i): each species' misfit relative to its own measurement, symmetric in
    over- and under-prediction (a factor 2 too high costs what a factor 2 too low does), so
    a 6 mN measurement weighs what a 30 mN one does. A predicted T ≤ 0 (drag beats the
    reactive thrust) costs as a thousandfold miss."""
    t = np.maximum(np.asarray(thrusts_n, dtype=float), 1e-3 * np.asarray(targets_n, dtype=float))
    return float(np.sum(np.log(t / np.asarray(targets_n, dtype=float)) ** 2))


def fit_joint_virtual_mass(scenarios, start_m=None, iterations=8, tolerance=1e-4):
    """One m [kg/m] for every scenario of ``scenarios`` (one tethered scenario per species,
    one tail, one model): the m that minimises ``joint_loss`` of their mean load-cell
    thrusts against their species' Table 5.1 means. As ``fit_virtual_mass``, each iteration
    linearizes every species' T_cell(m) from a run at the current m and minimises the loss
    of the linear models over m (a bounded scalar search on ln m), until m moves by less
    than ``tolerance`` (relative). Returns a dict (JSON-able): m, the mean thrust each
    species reaches at it [N], its target [N] and residual [%], the loss, the runs."""
    from scipy.optimize import minimize_scalar

    scenarios = [fit_scenario(s) for s in scenarios]
    targets = np.array([get_species(s.species).reference.mean_thrust_mN * 1e-3 for s in scenarios])
    m = 0.3 if start_m is None else float(start_m)
    runs = 0
    for _ in range(iterations):
        lines = [_mean_thrust_linearized(s, m) for s in scenarios]
        runs += len(scenarios)
        units = np.array([unit for _, unit, _ in lines])
        rests = np.array([rest for _, _, rest in lines])
        best = minimize_scalar(lambda log_m: joint_loss(np.exp(log_m) * units + rests, targets),
                               bounds=(np.log(1e-4), np.log(1e3)), method="bounded", options={"xatol": 1e-7})
        m_new = float(np.exp(best.x))
        converged = abs(m_new - m) <= tolerance * m
        m = m_new
        if converged:
            break
    thrusts = np.array([_mean_thrust_linearized(s, m)[0] for s in scenarios])
    runs += len(scenarios)
    return {"m_kg_m": m, "species": [s.species for s in scenarios], "mean_thrust_n": thrusts.tolist(),
            "target_thrust_n": targets.tolist(), "residual_percent": (100 * (thrusts / targets - 1)).tolist(),
            "loss": joint_loss(thrusts, targets), "runs": runs}


def _fit_from_text(scenario_text):
    from pydrake.common.yaml import yaml_load_typed

    return fit_virtual_mass(yaml_load_typed(schema=Scenario, data=scenario_text, defaults=Scenario()))


@dataclass
class CalibrationStudy:
    """The virtual-mass fits of ``fishdrake table``: per species at the scenario's settings, and
    with ``--study`` per link C_D and per servo derivative unit."""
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


# --- The shipped calibration table (fishdrake/scenarios/calibration.yaml) -------------

#: The two shipped models the table is built around: the tethered species' thesis form and
#: the free swimmer's large-amplitude form, ∂h/∂t on the material tip, the link shells' C_D 1.2.
SHIPPED_MODELS = (("thesis", "material", 1.2), ("large_amplitude", "material", 1.2))


def _table_models():
    """Each shipped model and every one-at-a-time change the prediction band runs from it
    (``prediction_band.model_changes``), once each, in that order."""
    from fishdrake.prediction_band import model_changes

    models = []
    for model in SHIPPED_MODELS:
        keys = ("thrust_form", "dh_dt_reading", "link_normal_cd")
        for changed in [model] + [tuple(change.get(k, v) for k, v in zip(keys, model))
                                  for _, change in model_changes(*model)]:
            if changed not in models:
                models.append(changed)
    return tuple(models)


#: The models the table holds (8): the shipped ones and the band's changes from each (the
#: link shells' C_D from a rounded shell's 0.6 to a flat plate broadside's 2.0, the other
#: thrust form, the Eulerian reading of ∂h/∂t).
TABLE_MODELS = _table_models()


def species_fit_scenarios(model, species_names=None):
    """The tethered Table 5.1 scenario of each species under ``model`` = (thrust form,
    ∂h/∂t reading, link C_D): the shipped species scenario with those three changed."""
    from fishdrake.scenario import calibration_scenario
    from fishdrake.species import SPECIES_NAMES

    return [calibration_scenario(species, model) for species in species_names or SPECIES_NAMES]


def calibrate_model(model, progress=None):
    """The per-species fits and the joint fit of one model: a dict of the table's entry
    (coefficients C_m = m / (πρb²/4), the joint fit's residual per species) and the fits."""
    from fishdrake.calibration_table import eq21_mass_per_coefficient

    scenarios = species_fit_scenarios(model)
    per_species = {}
    for scenario in scenarios:
        per_species[scenario.species] = fit_virtual_mass(tethered_twin(scenario))
        if progress is not None:
            progress.update(1)
    ms = [fit["m_kg_m"] for fit in per_species.values() if fit["m_kg_m"] > 0]
    joint = fit_joint_virtual_mass(scenarios, start_m=float(np.exp(np.mean(np.log(ms)))) if ms else None)
    if progress is not None:
        progress.update(1)
    unit = eq21_mass_per_coefficient(scenarios[0].tail.fin_width_m, scenarios[0].hydro.water_density_kg_m3)
    entry = {
        "model": {"thrust_form": model[0], "dh_dt_reading": model[1], "link_normal_cd": float(model[2])},
        "joint": float(f"{joint['m_kg_m'] / unit:.5g}"),
        "per_species": {s: float(f"{fit['m_kg_m'] / unit:.5g}") for s, fit in per_species.items()},
        "joint_residual_percent": {s: round(r, 2) for s, r in zip(joint["species"], joint["residual_percent"])},
        "joint_mean_thrust_mN": {s: round(T * 1e3, 3) for s, T in zip(joint["species"], joint["mean_thrust_n"])},
    }
    return entry, per_species, joint


def table_text(entries, stamp):
    """The calibration file's text: a header that says what it is and how it was made, then
    the entries (YAML)."""
    import yaml

    header = f"""# The added-mass coefficient C_m of the reactive force, m = C_m·πρb²/4 (thesis eq. 21,
# b the fin's width), fitted to Table 5.1's measured mean thrusts (trevally 29.8, butterfish
# 19.81, boxfish 6.46 mN) on the rig (tethered) by fishdrake.calibration:
#   joint:        one C_m for the three species together, minimising Σ ln²(T_i / M_i)
#                 (calibration.joint_loss): the default of every scenario (hydro.calibration);
#   per_species:  C_m fitted on each species alone ("fitted per species": that species'
#                 mean reproduced by construction); hydro.calibration: per_species;
#   joint_residual_percent: how far the joint fit's simulated mean misses each species'.
# No single C_m fits all three: the one-joint boxfish drive needs ~17x the whole-tail drives'
# (docs/model.md, "One force model"). One entry per model choice the prediction band varies
# (thrust form, dh/dt reading, link shells' normal C_D); the lateral reactive force on.
# Refit after changing any model setting, with one command (rewrites this file):
#     python -m fishdrake.calibration
# Provenance: measured {stamp}.
"""
    return header + yaml.safe_dump({"fits": entries}, sort_keys=False, width=110)


def refit_target(out, checkout):
    """Where ``python -m fishdrake.calibration`` writes: ``out`` when given; else the shipped
    table of a checkout (``checkout``: its work tree). An installed package's table is never
    rewritten in place (it is every user's of that environment, and a reinstall would undo it
    silently): without ``out`` this raises ValueError saying how to write and use a table."""
    import pathlib

    from fishdrake.calibration_table import TABLE_ENV, shipped_path

    if out is not None:
        path = pathlib.Path(out).expanduser()
        if path.is_dir():
            raise ValueError(f"--out {out} is a folder; give the table file's path, e.g. {path / 'calibration.yaml'}")
        return path
    if checkout is None:
        raise ValueError(f"fishdrake is installed ({shipped_path()}), not run from a checkout: its shipped table "
                         "is not rewritten in place. Write your refit elsewhere and point runs at it: "
                         f"python -m fishdrake.calibration --out ~/calibration.yaml; export {TABLE_ENV}=~/calibration.yaml")
    return pathlib.Path(shipped_path())


def refit_main(argv=None):
    """``python -m fishdrake.calibration [--dry-run] [--out PATH]``: refits the calibration
    table for every model of ``TABLE_MODELS`` with the current code, prints each joint fit's
    residuals and writes the table (``refit_target``: the checkout's
    ``fishdrake/scenarios/calibration.yaml``, or ``--out``)."""
    import argparse
    import datetime
    import subprocess

    from tqdm import tqdm

    from fishdrake.calibration_table import TABLE_ENV, load_table
    from fishdrake.provenance import checkout_root

    parser = argparse.ArgumentParser(prog="python -m fishdrake.calibration",
                                     description="refit the calibration table (calibration.yaml)")
    parser.add_argument("--dry-run", action="store_true", help="print the fits, write nothing")
    parser.add_argument("--out", default=None, help="write the table here (default: the checkout's shipped "
                        f"table; required for an installed package; use it with {TABLE_ENV}=PATH)")
    args = parser.parse_args(argv)
    checkout = checkout_root()
    try:
        path = None if args.dry_run else refit_target(args.out, checkout)
    except ValueError as error:
        parser.error(str(error))
    entries = []
    with tqdm(total=4 * len(TABLE_MODELS), unit="fit", desc="calibrating") as bar:
        for model in TABLE_MODELS:
            entry, per_species, joint = calibrate_model(model, bar)
            entries.append(entry)
            residuals = ", ".join(f"{s} {r:+.1f} %" for s, r in entry["joint_residual_percent"].items())
            tqdm.write(f"{model[0]:15s} {model[1]:8s} C_D {model[2]:.1f}: joint C_m {entry['joint']:.4g} "
                       f"(m {joint['m_kg_m']:.4g} kg/m; {residuals}); per species "
                       + ", ".join(f"{s} {c:.4g}" for s, c in entry["per_species"].items()))
    commit = "unknown"
    if checkout is not None:
        commit = subprocess.run(["git", "-C", str(checkout), "rev-parse", "--short", "HEAD"], capture_output=True,
                                text=True).stdout.strip() or "unknown"
    text = table_text(entries, f"{datetime.date.today().isoformat()} at {commit}")
    if args.dry_run:
        print(text)
        return
    from fishdrake.atomic_io import write_text_atomic

    write_text_atomic(path, text)
    load_table.cache_clear()
    print(f"wrote {path}")


if __name__ == "__main__":
    refit_main()
