#!/usr/bin/env python3
"""Drive the rig's tail with a species' motion in real time and log every sample.

    python hw/run_tail.py --species trevally --rig hw/rig.yaml              # the rig
    python hw/run_tail.py --species boxfish --duration 5 --dry-run          # no hardware
    python hw/run_tail.py --species trevally --port /dev/pts/3 --load-cell-port /dev/pts/4
                                         # the emulators `fishdrake emulate-bus --load-cell` started

This script only parses the arguments; the run itself (validation, the run folder and
its files, the emulators of a dry run, faults, shutdown, summary, exit status) is
``fishdrake.hardware.run``, whose docstring documents it.
"""

import argparse
import os
import pathlib
import sys

HERE = pathlib.Path(__file__).resolve().parent
try:
    import fishdrake  # noqa: F401  (installed)
except ImportError:  # run from a checkout
    sys.path.insert(0, str(HERE.parent))

try:
    from fishdrake.hardware import dry_run, run as rig_run  # noqa: E402
except ImportError as missing:  # run with a Python that does not have fishdrake's dependencies
    sys.exit(f"run_tail.py: {missing}: run it with the Python fishdrake is installed in (after "
             f"`. .venv/bin/activate`, or .venv/bin/python hw/run_tail.py ...); this is {sys.executable}")

RAMP_S = rig_run.RAMP_S


def parse_args(argv=None):
    from fishdrake.species import SPECIES_NAMES
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--species", required=True, help=f"one of {', '.join(SPECIES_NAMES)}")
    parser.add_argument("--duration", type=float, default=25.0,
                        help=f"seconds of motion (the thesis logged 25 s; at most {rig_run.MAX_DURATION_S:g} s)")
    parser.add_argument("--port", help="servo bus device (overrides the rig config; not with --dry-run)")
    parser.add_argument("--rig", default=str(HERE / "rig.yaml"), metavar="CONFIG",
                        help="rig YAML (default hw/rig.yaml)")
    parser.add_argument("--dry-run", action="store_true", help="run against the emulated bus and load cell")
    parser.add_argument("--dry-run-baud", type=int, default=dry_run.DRY_RUN_BAUD, metavar="BAUD",
                        help=f"dry run only: the emulated bus's baud rate (default {dry_run.DRY_RUN_BAUD}; "
                             "0 = the rig file's)")
    cell = parser.add_mutually_exclusive_group()
    cell.add_argument("--load-cell-port", metavar="DEVICE",
                      help="load-cell serial device (overrides the rig config's load_cell.port), e.g. the "
                           "one `fishdrake emulate-bus --load-cell` prints")
    cell.add_argument("--no-load-cell", action="store_true",
                      help="run without a load cell: thrust is logged as NaN")
    parser.add_argument("--out", default="runs", help="folder for run folders (default ./runs)")
    parser.add_argument("--inject", action="append", default=[], metavar="KIND[:ID]@T",
                        help=f"dry run only: inject a fault ({', '.join(dry_run.FAULT_KINDS)}) at T s")
    return parser.parse_args(argv)


def main(argv=None, restore_signals=True):
    """Parses ``argv`` and runs the rig; returns the exit status."""
    return rig_run.main(parse_args(argv), restore_signals=restore_signals)


if __name__ == "__main__":
    code = main(restore_signals=False)
    # Exit at once: the interpreter's own teardown puts the default handlers back, and a
    # late Ctrl-C landing then would turn a clean stop into a −2 exit. Everything the
    # run opened is closed and flushed by now.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
