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
    from fishdrake.provenance import describe  # the version, and the commit when run from a checkout

    return describe()


def make_parser():
    """The ``fishdrake`` argument parser: ``--version`` and one subcommand per ``register`` of each
    installed command module."""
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


#: Exit status of a command stopped by a signal: 128 + the signal's number, as a shell
#: reports it (130 for Ctrl-C, 143 for SIGTERM, 129 for SIGHUP).
def _signal_status(stop):
    return 128 + int(getattr(stop, "signum", 2))


def _start_up():
    """Imports Drake with the stop signals held back: a Ctrl-C or SIGTERM inside pydrake's
    own initialisation would leave it half-initialised ("Could not initialize pydrake") and
    trip its exit handlers; held, the signal is delivered once the import is done."""
    from fishdrake.hardware.shutdown import deferred_signals

    with deferred_signals():
        try:
            import pydrake.systems.framework  # noqa: F401  (what every simulating command loads first)
        except ImportError:
            pass  # a command that needs Drake says so itself


def main(argv=None):
    """Runs one command. Ctrl-C, SIGTERM (a batch system's time limit) and SIGHUP stop it the
    same way (``hardware.shutdown.StopSignals``): the command keeps what it computed and
    says so; a second signal while it writes that is ignored. Exit status 2: refused; 3: the
    run failed (diverged); 128 + the signal's number: stopped by a signal."""
    from fishdrake.hardware.shutdown import StopSignals
    from fishdrake.plausibility import RunDiverged

    parser = make_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    args.command_line = ["fishdrake", *(sys.argv[1:] if argv is None else argv)]  # what run folders record
    signals = StopSignals(note=lambda text: print(f"fishdrake {args.command}: {text}", file=sys.stderr))
    try:
        with signals:
            _start_up()
            code = args.func(args) or 0
    except ValueError as error:
        print(f"fishdrake {args.command}: error: {error}", file=sys.stderr)
        return 2
    except RunDiverged as error:
        print(f"fishdrake {args.command}: failed: {error}", file=sys.stderr)
        return 3
    except KeyboardInterrupt as stop:  # a command that keeps its partial results says so itself and returns 130
        name = getattr(stop, "name", "SIGINT")
        print(f"fishdrake {args.command}: interrupted ({'Ctrl-C' if name == 'SIGINT' else name})", file=sys.stderr)
        return _signal_status(stop)
    if code == 130 and signals.received:  # stopped by the first signal it received
        return 128 + int(signals.received[0])
    return code


if __name__ == "__main__":
    sys.exit(main())
