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
