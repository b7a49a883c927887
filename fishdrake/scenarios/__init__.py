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
