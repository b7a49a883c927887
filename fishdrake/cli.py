"""The ``fishdrake`` command. Each group of subcommands lives in its own module and
registers itself here through a ``register(subparsers)`` function."""

import argparse
import importlib
import sys

# Modules that add subcommands; each defines register(subparsers).
_COMMAND_MODULES = (
    "fishdrake.commands.kinematics",  # waves, optimize-links
    "fishdrake.commands.simulation",  # simulate, table
    "fishdrake.hardware.cli",  # emulate-bus
    "fishdrake.commands.studies",  # sweep, study links, analyze
)


def _version():
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("fishdrake")
    except PackageNotFoundError:  # a checkout on sys.path, not installed
        return "(not installed)"


def make_parser():
    parser = argparse.ArgumentParser(
        prog="fishdrake",
        description="Model, simulate, optimize and drive a bio-inspired robotic fish tail with Drake.")
    parser.add_argument("--version", action="version", version=f"fishdrake {_version()}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in _COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as error:
            if error.name != name:
                raise
            continue  # that group is not installed in this build
        module.register(subparsers)
    return parser


def main(argv=None):
    parser = make_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return args.func(args) or 0
    except ValueError as error:
        print(f"fishdrake {args.command}: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # a command that keeps its partial results says so itself and returns 130
        print(f"fishdrake {args.command}: interrupted (Ctrl-C)", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
