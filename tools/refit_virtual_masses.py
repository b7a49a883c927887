"""Refits the shipped virtual masses with the current model and writes them into
``fishdrake/scenarios/species.yaml`` (one command, so a refit is reproducible):

    python tools/refit_virtual_masses.py [--dry-run]

For each species, ``calibration.fit_virtual_mass`` finds the m [kg/m] whose simulated
tethered mean load-cell thrust equals Table 5.1's measured mean (trevally 29.8 mN,
butterfish 19.81 mN, boxfish 6.46 mN), at the shipped scenario's settings. The scenarios
that share a species' drive and model (``trevally_wave``, ``trevally_free``) take that
species' value. The provenance line in the YAML (date, commit) is rewritten too.
"""

import argparse
import datetime
import pathlib
import re
import subprocess

from fishdrake.calibration import fit_virtual_mass
from fishdrake.scenario import load_scenario
from fishdrake.species import SPECIES_NAMES

SHARES = {"trevally_wave": "trevally", "trevally_free": "trevally"}  # scenario → the species whose m it takes


def replace_mass(text, scenario_name, mass):
    """``text`` with the first ``virtual_mass_kg_m:`` inside the top-level block ``scenario_name`` set to ``mass``."""
    block = re.search(rf"^{re.escape(scenario_name)}:\n((?:[ #].*\n|\n)*)", text, flags=re.M)
    if block is None:
        raise ValueError(f"species.yaml has no scenario {scenario_name!r}")
    body, count = re.subn(r"(virtual_mass_kg_m:\s*)[-+0-9.eE]+", rf"\g<1>{mass:.4g}", block.group(1), count=1)
    if count != 1:
        raise ValueError(f"scenario {scenario_name!r} sets no virtual_mass_kg_m")
    return text[:block.start(1)] + body + text[block.end(1):]


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dry-run", action="store_true", help="print the fits, write nothing")
    args = parser.parse_args()
    path = pathlib.Path(__file__).resolve().parents[1] / "fishdrake" / "scenarios" / "species.yaml"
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
        text = replace_mass(text, name, fits[species])
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=path.parent, capture_output=True,
                            text=True).stdout.strip() or "unknown"
    text, count = re.subn(r"measured \d{4}-\d{2}-\d{2}(?: at [0-9a-f]+)?",
                          f"measured {datetime.date.today().isoformat()} at {commit}", text, count=1)
    if args.dry_run:
        return
    path.write_text(text)
    print(f"wrote {path}{'' if count else ' (no provenance line found to date)'}")


if __name__ == "__main__":
    main()
