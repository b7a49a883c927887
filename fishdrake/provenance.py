"""What ran: the package version and, when the package is imported from a git checkout,
the commit and whether the work tree had changes. ``--version`` prints it and every run
folder records it (``run.json`` of ``fishdrake simulate``, ``results.run.json`` of a sweep),
so two checkouts of version 0.1.0 are told apart.

Nothing here imports Drake."""

import datetime
import json
import os
import pathlib
import subprocess
import sys

#: How long a ``git`` query may take before the commit is reported as unknown [s].
GIT_TIMEOUT_S = 5.0


def package_version():
    """The installed fishdrake distribution's version, or ``"(not installed)"`` for a checkout on
    ``sys.path``."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("fishdrake")
    except PackageNotFoundError:  # a checkout on sys.path, not installed
        return "(not installed)"


def checkout_root():
    """The git work tree the package is imported from, or None (an installed wheel)."""
    root = pathlib.Path(__file__).resolve().parent.parent
    return root if (root / ".git").exists() else None


def checkout_commit():
    """{"commit": full hash, "modified": bool, "checkout": path} of the checkout the
    package runs from, or None when it is not a checkout (or git cannot say)."""
    root = checkout_root()
    if root is None:
        return None
    try:
        def git(*args):
            return subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True,
                                  timeout=GIT_TIMEOUT_S, check=True).stdout

        commit = git("rev-parse", "HEAD").strip()
        modified = bool(git("status", "--porcelain", "--untracked-files=no").strip())
    except (OSError, subprocess.SubprocessError):
        return None
    return {"commit": commit, "modified": modified, "checkout": str(root)}


def describe():
    """``0.1.0`` for an installed wheel; ``0.1.0 (checkout 1a2b3c4d5e6f, modified)`` from a checkout."""
    text = package_version()
    commit = checkout_commit()
    if commit is not None:
        text += f" (checkout {commit['commit'][:12]}{', modified' if commit['modified'] else ''})"
    return text


def run_record(command=None):
    """What a run folder records about the software that made it: the package version, the
    checkout's commit (or null), Python, Drake, the calibration table read (the shipped one or
    ``$FISHDRAKE_CALIBRATION_TABLE``), the command line and the start time."""
    from importlib.metadata import PackageNotFoundError, version

    from fishdrake.calibration_table import default_path

    try:
        drake = version("drake")
    except PackageNotFoundError:
        drake = "not installed"
    return {"fishdrake": package_version(), "checkout": checkout_commit(), "drake": drake,
            "python": sys.version.split()[0], "calibration_table": _calibration_table(default_path),
            "command": list(sys.argv if command is None else command), "cwd": os.getcwd(),
            "started": datetime.datetime.now().astimezone().isoformat(timespec="seconds")}


def _calibration_table(default_path):
    try:
        return default_path()
    except ValueError as error:  # a run cannot start with it; the record says why
        return f"unreadable: {error}"


def write_record_text(path, text):
    """Writes a run folder's record file (scenario, run.json, notes) whole: the old file or
    the new one (``atomic_io.write_text_atomic``)."""
    from fishdrake.atomic_io import write_text_atomic

    write_text_atomic(path, text)
    return pathlib.Path(path)


def write_record_json(path, obj, **json_kwargs):
    """``write_record_text`` of ``obj`` as JSON."""
    return write_record_text(path, json.dumps(obj, **json_kwargs) + "\n")
