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


def shipped_virtual_mass(scenario_name, filename=None):
    """The virtual mass m [kg/m] that the scenario ``scenario_name`` of a scenario file
    (default: the shipped one) sets in ``hydro.virtual_mass_kg_m`` — for a species, the
    value fitted to Table 5.1's measured mean thrust — or None when it sets none (eq. 21
    then applies) or there is no such scenario. Read without importing Drake."""
    import yaml

    with open(filename or default_path()) as f:
        root = yaml.compose(f)

    def child(node, key):
        if isinstance(node, yaml.MappingNode):
            for k, v in node.value:
                if k.value == key:
                    return v
        return None

    value = child(child(child(root, scenario_name), "hydro"), "virtual_mass_kg_m")
    if value is None or value.value in ("", "null", "~"):
        return None
    return float(value.value)


def lighthill_virtual_mass(species, fin_width_m, virtual_mass_kg_m=None, rho=997.0, beta=1.0):
    """(m [kg/m], where it came from) for Lighthill's thrust outside ``simulate``: the rig's
    semi-empirical analysis (``analysis``, ``hw/run_tail.py``) and the link study.

    Given: that value. Else the species' shipped scenario value (``shipped_virtual_mass``),
    fitted to Table 5.1's measured mean thrust, so every path reads thrust with the m
    ``fishdrake simulate`` uses; else eq. (21) with the fin's width, water density ``rho``
    and added-mass coefficient ``beta``. Eq. (21) with the built fin's 188.6 mm gives
    27.85 kg/m and thrusts about 100× the rig's measured ones (see species.yaml), which is
    why it is not the default when a fitted value exists."""
    import math

    if virtual_mass_kg_m is not None:
        from fishdrake.plausibility import check_virtual_mass

        value = float(virtual_mass_kg_m)
        if not math.isfinite(value) or value < 0:
            raise ValueError(f"virtual mass {virtual_mass_kg_m!r} kg/m must be finite and ≥ 0")
        return check_virtual_mass(value, fin_width_m, rho, name="virtual mass"), "given"
    fitted = shipped_virtual_mass(species) if species else None
    if fitted is not None:
        return fitted, f"the shipped {species} scenario (fitted to Table 5.1's mean thrust)"
    from fishdrake.hydrodynamics import virtual_mass_per_length

    return (float(virtual_mass_per_length(fin_width_m, rho, beta)),
            f"eq. (21) with the fin's {fin_width_m * 1e3:.1f} mm width")
