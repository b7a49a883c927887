"""The shipped calibration of the reactive force's added mass: one coefficient for every
species (the joint fit), the per-species fits beside it, for each model choice the
prediction band varies (``fishdrake/scenarios/calibration.yaml``).

Lighthill's virtual mass per length at the trailing edge is geometric, eq. (21):
m = C_m · π ρ b² / 4, b the trailing edge's span (the caudal fin's width) and C_m the
added-mass coefficient (β in the thesis, "close to unity"). The table holds fitted values of
C_m, not of m, so a tail of another fin width takes its m from its own geometry with the same
coefficient. ``calibration.refit_main`` (``python -m fishdrake.calibration``) writes the
file; this module only reads it (no Drake import).

A model choice is the triple ``MODEL_KEYS`` (thrust form, ∂h/∂t reading, the link shells'
normal C_D); a scenario whose choice the table lacks takes the joint fit of its (form,
reading) at the shipped C_D, and says so (``coefficient_for``).
"""

import functools
import math
from importlib import resources

#: How the virtual mass of a scenario that sets no ``hydro.virtual_mass_kg_m`` is chosen:
#: "joint" (default: one C_m fitted on the three species' Table 5.1 means together),
#: "per_species" (C_m fitted on the scenario's species alone: its Table 5.1 mean reproduced
#: by construction, "fitted per species") or "eq21" (C_m = ``hydro.beta``, first principles).
CALIBRATIONS = ("joint", "per_species", "eq21")
MODEL_KEYS = ("thrust_form", "dh_dt_reading", "link_normal_cd")
#: The shipped model's link-shell C_D, the one every (form, reading) is fitted at.
SHIPPED_LINK_NORMAL_CD = 1.2


def default_path():
    """The shipped calibration table (``fishdrake/scenarios/calibration.yaml``)."""
    return str(resources.files("fishdrake.scenarios").joinpath("calibration.yaml"))


def eq21_mass_per_coefficient(fin_width_m, rho):
    """π ρ b² / 4 [kg/m]: eq. (21)'s m for C_m = 1."""
    return math.pi * rho * fin_width_m**2 / 4.0


def model_of(hydro):
    """The table key of a ``HydroConfig``: (thrust form, ∂h/∂t reading, link C_D)."""
    return hydro.thrust_form, hydro.dh_dt_reading, round(float(hydro.link_normal_cd), 6)


@functools.lru_cache(maxsize=4)
def load_table(path=None):
    """{model key: entry} of the calibration file; entry: ``joint`` C_m, ``per_species``
    {species: C_m}, ``joint_residual_percent`` {species: %}, ``targets_mN``."""
    import yaml

    with open(path or default_path()) as f:
        data = yaml.safe_load(f) or {}
    table = {}
    for entry in data.get("fits", []):
        model = entry["model"]
        key = (model["thrust_form"], model["dh_dt_reading"], round(float(model["link_normal_cd"]), 6))
        table[key] = entry
    return table


def coefficient_for(hydro, species, calibration=None, path=None):
    """(C_m, note): the added-mass coefficient the ``calibration`` (default the hydro's own)
    gives ``species`` under the model of ``hydro``, and a note ("" when the table holds this
    very model). "eq21" is ``hydro.beta``. Raises ValueError for a model the table has no
    (form, reading) for."""
    calibration = calibration or hydro.calibration
    if calibration == "eq21":
        return float(hydro.beta), ""
    if calibration not in CALIBRATIONS:
        raise ValueError(f"hydro.calibration = {calibration!r} is not allowed; choose one of {', '.join(CALIBRATIONS)}")
    table = load_table(path)
    key = model_of(hydro)
    note = ""
    if key not in table:
        fallback = (key[0], key[1], SHIPPED_LINK_NORMAL_CD)
        if fallback not in table:
            raise ValueError(f"no shipped calibration for thrust form {key[0]!r} with ∂h/∂t read {key[1]!r}; set "
                             "hydro.virtual_mass_kg_m, or hydro.calibration: eq21, or refit "
                             "(python -m fishdrake.calibration)")
        note = (f"C_m is the {calibration.replace('_', '-')} fit of link_normal_cd {SHIPPED_LINK_NORMAL_CD:g}, not "
                f"refitted for {key[2]:g}")
        key = fallback
    entry = table[key]
    if calibration == "joint":
        return float(entry["joint"]), note
    if species not in entry["per_species"]:
        raise ValueError(f"no per-species calibration of {species!r}; the table has {sorted(entry['per_species'])}")
    return float(entry["per_species"][species]), note


def joint_residuals(hydro, path=None):
    """{species: residual %} of the joint fit under ``hydro``'s model (None when the table
    lacks the model)."""
    entry = load_table(path).get(model_of(hydro))
    return None if entry is None else dict(entry["joint_residual_percent"])
