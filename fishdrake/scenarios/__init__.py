"""The shipped scenario files. ``names()`` lists the shipped scenarios without importing
Drake (the command line's help uses it)."""

from importlib import resources


def default_path():
    """The shipped species scenarios (``species.yaml``)."""
    return str(resources.files("fishdrake.scenarios").joinpath("species.yaml"))


def names(filename=None):
    """The top-level scenario names of a scenario file (default: the shipped one)."""
    import yaml

    with open(filename or default_path()) as f:
        root = yaml.compose(f)  # node tree: the top-level keys without resolving tags
    return [key.value for key, _ in root.value]


def lighthill_virtual_mass(species, fin_width_m, virtual_mass_kg_m=None, rho=997.0, beta=1.0, calibration="joint"):
    """(m [kg/m], where it came from) for Lighthill's thrust outside ``simulate``: the rig's
    semi-empirical analysis (``analysis``, ``hw/run_tail.py``) and the link study.

    Given: that value. Else m = C_m·πρb²/4 (eq. 21 with the fin's width b) with C_m of
    ``calibration`` for the shipped model (thesis form, ∂h/∂t on the material tip, link C_D
    1.2; ``calibration_table``): "joint" (default, one C_m for every species, as
    ``fishdrake simulate`` uses), "per_species" (the species' own fit) or "eq21" (C_m =
    ``beta``). Read without importing Drake."""
    import math

    from fishdrake.calibration_table import coefficient_for, eq21_mass_per_coefficient

    if virtual_mass_kg_m is not None:
        from fishdrake.plausibility import check_virtual_mass

        value = float(virtual_mass_kg_m)
        if not math.isfinite(value) or value < 0:
            raise ValueError(f"virtual mass {virtual_mass_kg_m!r} kg/m must be finite and ≥ 0")
        return check_virtual_mass(value, fin_width_m, rho, name="virtual mass"), "given"
    hydro = _ShippedModel(beta=float(beta), calibration=calibration)
    coefficient, _ = coefficient_for(hydro, species)
    unit = eq21_mass_per_coefficient(fin_width_m, rho)
    where = {"joint": "the joint fit of the three species (calibration.yaml)",
             "per_species": f"the {species}'s own fit (calibration.yaml)",
             "eq21": f"eq. (21) with β = {beta:g}"}[calibration]
    return float(coefficient * unit), f"{where}, C_m = {coefficient:.4g} on the fin's {fin_width_m * 1e3:.1f} mm width"


class _ShippedModel:
    """The shipped model's hydro fields ``calibration_table`` reads (no Drake import)."""

    thrust_form, dh_dt_reading = "thesis", "material"

    def __init__(self, beta, calibration):
        from fishdrake.calibration_table import SHIPPED_LINK_NORMAL_CD

        self.beta, self.calibration, self.link_normal_cd = beta, calibration, SHIPPED_LINK_NORMAL_CD
