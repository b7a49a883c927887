"""A rig run: drive the rig's tail with a species' motion in real time and log every sample.

The logic of ``hw/run_tail.py``, which parses the arguments and calls ``main``::

    python hw/run_tail.py --species trevally --rig hw/rig.yaml              # the rig
    python hw/run_tail.py --species boxfish --duration 5 --dry-run          # no hardware
    python hw/run_tail.py --species trevally --port /dev/pts/3 --load-cell-port /dev/pts/4
                                         # the emulators `fishdrake emulate-bus --load-cell` started

The diagram is WaveTrajectorySource(species drive) → HardwareTailInterface, run at
real-time rate 1. Before any motion the rig configuration is validated and the drive
(with its start-up ramp) is checked against the joint limits and the servo speed.

Before a run folder is made (and before a dry run's emulators start), everything that
can be checked is: the arguments (``--duration`` at most ``MAX_DURATION_S``; ``--port
''`` and ``--dry-run`` with ``--port`` are refused), the ports must exist and be free (a
missing servo port or load-cell port is refused naming which of the two it is; a port
another process holds is refused naming that process: ``portlock``), and the output
folder must be writable with room for the whole log (``check_output``). Each refusal is
one line, exit 2. ``--load-cell-port`` overrides the rig file's load-cell device;
``--no-load-cell`` runs without one (thrust logged as NaN). A load cell must send a
reading within ``FIRST_READING_S`` of its port opening, before torque goes on.

Each run writes a folder ``<out>/<UTC time>_<species>[_dry]/``:
  metadata.json  written first: arguments, rig, drive, versions, CSV columns, and
                 ``emulated``: whether the servo bus and the load cell were emulators
                 (a dry run's own, or a pseudo-terminal such as ``fishdrake emulate-bus``
                 opens; a real U2D2 or Arduino is a USB serial device);
  samples.csv    one row per control period, written as it is measured (one write
                 per row; a write that fails is cut back to the last whole row), so
                 Ctrl-C or a fault loses nothing already measured (nothing is kept in
                 memory: the summary is computed from this file afterwards). Besides
                 the joints' columns: ``cell_age_s``, the load-cell reading's age, and
                 ``flags``, the faults seen in that cycle (``;``-separated: ``limp:<joint>``,
                 ``hwerror:<joint>``, ``watchdog:<joint>``, ``comm``, ``port``, and the load
                 cell's ``cell_stall``, ``cell_disconnected``, ``cell_saturated``,
                 ``cell_jump``, ``cell_bad_line``, ``cell_lost``, ``cell_downgrade``; and,
                 added when the run ends, ``suspect`` on the rows between the last
                 read-back that found a faulty servo holding and the row that found it);
  summary.json   at the end (also printed): how the run ended (``status``, ``message``,
                 ``exit_code``; a port that exists but cannot be opened is "refused"
                 here, with nothing moved), ``emulated`` as above, whether torque-off was
                 acknowledged, ``faults`` (the fault that ended the run: kind, joint, when,
                 and for a limp servo since when it may have been limp; rows per flag),
                 ``load_cell`` (its health counts), ``bus`` (retries, give-up bound), the
                 achieved control rate, the count of overrun periods and lateness behind
                 real time,
                 measured mean thrust, the semi-empirical Lighthill thrust (thesis
                 eq. 20–21, §5.1) from the measured tip motion, and the joint tracking
                 errors.

Stopping: SIGINT (Ctrl-C), SIGTERM and SIGHUP all stop the run the same way: torque off
(each servo's write acknowledged, or named as not), ports closed, samples.csv complete
up to the stop, summary.json written. Further signals during that shutdown are ignored.

Real time: every control update measures how far it runs behind the drive's clock. Past
the rig's ``realtime_tolerance_s`` the run stops (``realtime_action: stop``, status
"late") or finishes marked "degraded" (``flag``). The summary gives the achieved rate
and the overrun periods: updates that began more than ``OVERRUN_FRACTION`` of a period
later than one period after the previous one.

Disk faults: an output folder that is read-only, not permitted, not a folder, or too
small for the whole log is refused before anything starts. A write that fails
mid-run (ENOSPC, EIO, a file size limit) ends the run as a "fault": torque off, the
rows already written intact, and summary.json written where it can be — in the run
folder, else in the temporary folder, as stdout then says — and always printed.

The Lighthill estimate uses the tip's lateral position computed from the measured joint
angles through the planar chain (the thesis used the laser for the same quantity;
``fishdrake.hardware.laser`` imports that CSV), differentiated in time, over the whole
drive periods after the ramp.

``--dry-run`` starts the servo-bus and load-cell emulators itself and points the rig at
them. The emulated load cell reads the instantaneous reactive thrust (m/2)·v_tip² of
the emulated servos' tip motion, plus noise — a stand-in so the pipeline can be tested,
not a prediction. ``--inject KIND[:ARG]@T`` (dry run only) injects a fault at T seconds:
drop (2 replies lost), corrupt (1 bad CRC), late (the next reply 0.6 s late, past
the reply timeout), silent:ID, hwerror:ID (overload), vanish, reboot:ID (a brown-out:
RAM to defaults, torque off), limp:ID (Torque Enable := 0), and for the load cell
cellstall[:SECONDS] (default 8 s), celldisconnect, celljoin (two lines joined by lost
bytes), cellsaturate (one saturation code), celldowngrade (the old line format from
then on). A dry run waits up to 0.5 s for a reply,
sets the bus watchdog to 2 s, tolerates 5 s of lateness behind real time
(``DRY_RUN_REALTIME_TOLERANCE_S``) and calls the load cell stalled after 5 s without a
reading (``DRY_RUN_CELL_STALL_S``), the rig file's values if longer: the emulated servos
and load cell are threads of this process that share the host's CPU, and a shared host
stops a thread for a second now and then.

A dry run's bus runs at ``--dry-run-baud`` (default ``DRY_RUN_BAUD``, 1 Mbaud, the
fastest XM430 rate the emulator and the SDK share well; 0 keeps the rig file's): at the
shipped 57600 baud one cycle is 19 ms of the 25 ms period on the wire, and the emulated
servos, a thread of this process, fell to 36–38 Hz of 40 on a 2-core host with two busy
processes beside it. The dry run tests the pipeline at the rig's control period;
bench/bus.py measures the wire timing at the rig's baud. The choice is printed.

Exit status: 0 completed in real time, 1 interrupted (SIGINT, SIGTERM, SIGHUP),
2 refused (bad configuration, nothing moved), 3 fault (bus, servo, load cell or disk),
4 not kept in real time (stopped "late" or finished "degraded").
"""


import dataclasses
import datetime
import errno
import math
import os
import pathlib
import shutil
import signal
import sys
import tempfile

import numpy as np

from fishdrake.atomic_io import write_json_atomic
from fishdrake.report import lock_output_folder
from fishdrake.hardware.dry_run import (CELL_FAULTS, DRY_RUN_BAUD, _arm_faults, _start_emulators, emulation_record,
                                       parse_fault)
from fishdrake.hardware.run_log import SampleLog, _print_summary, _say, _write_summary, flag_suspect_rows, summarize

RAMP_S = 1.0  # smooth-step fade-in of the drive, so the servos do not start with a jump
# The swim diagram's drive spline is built for the whole run (station.drive_trajectory:
# 64 knots per drive period): measured ~0.3 GiB of memory per hour at trevally's
# 0.75 Hz. One hour bounds it (and one run's tank time).
MAX_DURATION_S = 3600.0
ROW_BYTES_MAX = 24  # bytes per samples.csv value, at most (the log-size bound of check_output)
FIRST_READING_S = 5.0  # the load cell's first reading must come this soon after its port opens (Uno reset: 1–2 s)
EXIT_CODES = {"completed": 0, "interrupted": 1, "refused": 2, "fault": 3, "late": 4, "degraded": 4}


def _versions():
    out = {}
    for name in ("dynamixel_sdk", "pydrake", "numpy", "serial"):
        try:
            module = __import__(name)
            out[name] = getattr(module, "__version__", "unknown")
        except Exception:
            out[name] = None
    try:
        from importlib.metadata import version
        out["dynamixel_sdk"] = version("dynamixel-sdk")
        out["drake"] = version("drake")
    except Exception:
        pass
    return out


def main(args, restore_signals=True):
    """Runs the rig with the parsed arguments of ``hw/run_tail.py`` (``args``, an
    ``argparse.Namespace``); returns the exit status. ``restore_signals=False`` (the
    command line) keeps ignoring stop signals after the run, until the process has
    exited."""
    from fishdrake.hardware.shutdown import StopRequested, StopSignals
    stop = StopSignals(note=lambda text: _say(f"run_tail: {text}", err=True), restore=restore_signals)
    with stop:
        try:
            return run(args, stop)
        except StopRequested as signal_:
            _say(f"run_tail: {signal_.name} before the run started: nothing moved", err=True)
            return EXIT_CODES["interrupted"]


def validate(args):
    """Everything checked before anything opens: (rig, species, source, faults)."""
    from fishdrake.hardware import control_table as ct
    from fishdrake.hardware.rig import check_joint_trajectory, load_rig, validate_rig
    from fishdrake.species import get_species
    from fishdrake.trajectory_source import WaveTrajectorySource

    species = get_species(args.species)
    if not (args.duration > 0 and math.isfinite(args.duration)):
        raise ValueError(f"--duration {args.duration} must be a positive number of seconds")
    if args.duration > MAX_DURATION_S:
        raise ValueError(f"--duration {args.duration:g} s is too long; allowed: up to {MAX_DURATION_S:g} s "
                         f"(the drive spline is built for the whole run: ~0.3 GiB of memory per hour)")
    if args.port is not None and not args.port:
        raise ValueError("--port is empty; give the servo bus device (e.g. /dev/ttyUSB0), or leave --port out "
                         "to use the rig file's port")
    if args.port and args.dry_run:
        raise ValueError(f"--port {args.port}: a dry run starts its own servo-bus emulator and drives no "
                         "port; leave --port out (or drop --dry-run to drive that port)")
    dry_baud = getattr(args, "dry_run_baud", DRY_RUN_BAUD)
    if dry_baud != DRY_RUN_BAUD and not args.dry_run:
        raise ValueError(f"--dry-run-baud {dry_baud}: only for --dry-run (the rig file sets the rig's baud)")
    if dry_baud and dry_baud not in ct.SUPPORTED_BAUDS:
        raise ValueError(f"--dry-run-baud {dry_baud} is not supported; allowed: 0 (the rig file's) or "
                         f"{', '.join(str(b) for b in ct.SUPPORTED_BAUDS)}")
    rig = load_rig(args.rig)
    if args.port:
        try:
            rig = validate_rig(dataclasses.replace(rig, port=args.port))
        except ValueError as error:
            raise ValueError(f"--port {args.port}: {error}") from None
    if args.inject and not args.dry_run:
        raise ValueError("--inject is for --dry-run only")
    if args.load_cell_port is not None:
        if args.dry_run:
            raise ValueError(f"--load-cell-port {args.load_cell_port}: a dry run starts its own load-cell "
                             "emulator; leave --load-cell-port out (or use --no-load-cell)")
        if not args.load_cell_port:
            raise ValueError("--load-cell-port is empty; give the device, or use --no-load-cell")
        try:
            rig = validate_rig(dataclasses.replace(
                rig, load_cell=dataclasses.replace(rig.load_cell, port=args.load_cell_port)))
        except ValueError as error:
            raise ValueError(f"--load-cell-port {args.load_cell_port}: {error}") from None
    if args.no_load_cell:
        rig = dataclasses.replace(rig, load_cell=dataclasses.replace(rig.load_cell, port=""))
    if not args.dry_run:
        check_ports_exist(rig, args)
    faults = [parse_fault(text, rig.ids) for text in args.inject]
    if args.no_load_cell and any(kind in CELL_FAULTS for kind, _, _ in faults):
        raise ValueError("--inject: a load-cell fault needs the load cell; leave --no-load-cell out")
    source = WaveTrajectorySource(species.drive, ramp_s=RAMP_S)
    if species.drive.num_joints != len(rig.joints):
        raise ValueError(f"species {species.name!r} drives {species.drive.num_joints} joints; "
                         f"the rig has {len(rig.joints)}")
    times = np.arange(0.0, RAMP_S + species.drive.period_s, 1e-3)
    states = np.array([source.state_at(t) for t in times])
    n = species.drive.num_joints
    check_joint_trajectory(states[:, :n], states[:, n:], rig)
    if not args.dry_run:
        check_ports_free(rig)
    check_output(args.out, args.duration, rig)
    return rig, species, source, faults


def check_output(out, duration_s, rig):
    """Refuses (ValueError, one line) an output folder that cannot take the run: not a
    folder, not creatable, not writable (read-only file system, permissions), or with
    less free space than the whole log can take. Creates ``out`` if needed."""
    path = pathlib.Path(out)
    if path.exists() and not path.is_dir():
        raise ValueError(f"--out {out}: is a file, not a folder; give a folder for the run folders")
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path, prefix=".fishdrake-probe-") as probe:  # unnamed (O_TMPFILE) on Linux
            probe.write(b"x" * 4096)
            probe.flush()
            os.fsync(probe.fileno())
    except OSError as error:
        reason = {errno.EROFS: "is on a read-only file system", errno.EACCES: "is not writable (permission denied)",
                  errno.EPERM: "is not writable (not permitted)", errno.ENOSPC: "has no space left",
                  errno.ENOTDIR: "has a file where a folder should be"}.get(error.errno, f"cannot be written: {error}")
        raise ValueError(f"--out {out}: {reason}; give a writable folder") from None
    columns = 4 + 5 * len(rig.joints) + 3
    needed = duration_s / rig.control_period_s * columns * ROW_BYTES_MAX + 2 ** 20
    free = shutil.disk_usage(path).free
    if needed > free:
        raise ValueError(f"--out {out}: {free / 2 ** 20:.1f} MiB free, but a {duration_s:g} s log at "
                         f"{1 / rig.control_period_s:g} Hz can take up to {needed / 2 ** 20:.1f} MiB; free some "
                         f"space, shorten --duration or choose another folder")


def _missing_device(port):
    """True for a device path that is not there (a name that is not a path, such as
    Windows' COM3, is left to the port's own open)."""
    return port.startswith("/") and not os.path.exists(port)


def check_ports_exist(rig, args):
    """Refuses a servo or load-cell port that does not exist, naming which it is and
    where it came from, before a run folder is made."""
    if _missing_device(rig.port):
        where = "--port" if args.port else f"port in {args.rig}"
        raise ValueError(f"servo port {rig.port!r} ({where}) does not exist; give the U2D2's device "
                         "(ls /dev/ttyUSB*) or the servo-bus path that `fishdrake emulate-bus` prints")
    port = rig.load_cell.port
    if port and _missing_device(port):
        where = "--load-cell-port" if args.load_cell_port else f"load_cell.port in {args.rig}"
        raise ValueError(f"load-cell port {port!r} ({where}) does not exist; give the Arduino's device "
                         "(ls /dev/ttyACM*) or the load-cell path that `fishdrake emulate-bus --load-cell` "
                         "prints with --load-cell-port DEVICE, or run without one with --no-load-cell")


def check_ports_free(rig):
    """Refuses a servo or load-cell port another process holds, naming it (``portlock``;
    the device layer's own lock guards the run itself)."""
    from fishdrake.hardware.portlock import check_free
    check_free(rig.port, "servo port")
    if rig.load_cell.port:
        check_free(rig.load_cell.port, "load-cell port")


def run(args, stop):
    """One rig run from parsed arguments: validates the rig and the drive before any motion, drives
    the tail in real time while logging every sample, and on any way out turns the torque off and
    writes ``summary.json``. ``stop``: the run's ``StopSignals`` (Ctrl-C, SIGTERM, SIGHUP).
    Returns the exit status (``EXIT_CODES``)."""
    try:
        rig, species, source, faults = validate(args)
    except ValueError as error:
        _say(f"run_tail: refused before any motion: {error}", err=True)
        return EXIT_CODES["refused"]
    emulators = []
    held = []  # the run folder's lock, released however the run ends
    try:
        if args.dry_run:
            rig = _start_emulators(rig, emulators, faults, with_load_cell=not args.no_load_cell,
                                   species_name=species.name, baud=getattr(args, "dry_run_baud", DRY_RUN_BAUD))
        return _run_validated(args, rig, species, source, emulators, stop, held)
    finally:
        for fd in held:
            os.close(fd)
        for emulator in reversed(emulators):
            emulator.stop()


def _torque_text(bus):
    if bus.torque_off_acknowledged:
        return f"torque off (acknowledged by servos {sorted(bus.torque_off_ids)}), port released"
    if not bus.torque_on and not bus.torque_off_ids and not bus.is_open and bus.cycles == 0 and bus.port is None:
        return "the bus never opened: torque was not switched on"
    return bus.torque_text() + ", port released"


def fault_record(error, bus=None):
    """The summary's ``faults.ended_by`` for the exception that ended a run."""
    from fishdrake.hardware.device import BusFault
    from fishdrake.hardware.loadcell import LoadCellFault
    if isinstance(error, BusFault):
        record = {"kind": error.kind, "servo_ids": list(error.servo_ids)}
        if bus is not None:
            record["joints"] = [bus.names[bus.ids.index(i)] for i in error.servo_ids if i in bus.ids]
    elif isinstance(error, LoadCellFault):
        record = {"kind": error.kind}
    elif isinstance(error, OSError):
        record = {"kind": "disk", "errno": errno.errorcode.get(error.errno, error.errno)}
    else:
        record = {"kind": type(error).__name__}
    for key in ("t_s", "verified_t_s"):
        if getattr(error, key, None) is not None:
            record[key] = float(getattr(error, key))
    return record


def _run_validated(args, rig, species, source, emulators, stop, held):
    """The run once everything checkable is checked: the run folder, the drive in real time
    (``_drive``), torque off and the ports closed on every way out (``_RigSession.shut_down``),
    then the summary (``_finish``). Returns the exit status."""
    from fishdrake.hardware.device import BusFault, TailBus
    from fishdrake.hardware.interface import RealtimeFault
    from fishdrake.hardware.loadcell import LoadCellFault
    from fishdrake.hardware.portlock import PortBusy
    from fishdrake.hardware.shutdown import StopRequested

    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y%m%dT%H%M%S.%fZ")
    folder = pathlib.Path(args.out) / f"{stamp}_{species.name}{'_dry' if args.dry_run else ''}"
    try:
        log, metadata = _make_run_folder(folder, args, rig, species, emulators, stamp, held)
    except OSError as error:
        _say(f"run_tail: refused before any motion: --out {args.out}: cannot write the run folder {folder}: "
             f"{error.strerror or error}", err=True)
        return EXIT_CODES["refused"]
    _say(f"run folder: {folder}")

    session = _RigSession(TailBus.from_rig(rig, log=_say), log, stop)
    status, message, ended_by = "completed", "", None

    def interrupted(signal_):
        who = "Ctrl-C: stopped by the user" if signal_.name == "SIGINT" else f"{signal_.name}: stopped by a signal"
        return "interrupted", who

    try:
        try:
            _drive(session, args, rig, species, emulators)
        except StopRequested as signal_:
            status, message = interrupted(signal_)
        except (BusFault, LoadCellFault) as fault:
            status, message, ended_by = "fault", str(fault), fault_record(fault, session.bus)
        except RealtimeFault as late:
            status, message = "late", str(late)
        except PortBusy as error:  # another process took the port since the check
            status, message = "refused", f"{error}; nothing moved"
        except OSError as error:  # the disk: samples.csv could not be written
            status = "fault"
            message = (f"writing {log.path} failed: {error.strerror or error}; the run was stopped "
                       f"({log.count} whole rows kept)")
            ended_by = fault_record(error)
        except ValueError as error:  # a port that exists but does not open, a refused baud: nothing moved
            status, message = "refused", f"{error}; nothing moved"
        except RuntimeError as error:  # a fault raised inside a Drake callback may arrive wrapped
            status, message = "fault", str(error)
        finally:
            session.shut_down()
    except StopRequested as signal_:  # the first signal landed as the shutdown began
        status, message = interrupted(signal_)
        session.shut_down()
    return _finish(session, rig, species, folder, stamp, metadata, status, message, ended_by)


def _make_run_folder(folder, args, rig, species, emulators, stamp, held):
    """Creates the run folder, takes its lock (held while the run writes: ``analyze`` tells
    a run in progress from one that died; appended to ``held``), opens samples.csv and writes
    metadata.json first. Returns (the sample log, the metadata). OSError when it cannot."""
    drive = species.drive
    folder.mkdir(parents=True, exist_ok=False)
    lock = lock_output_folder(folder, flag="run folder")
    if lock is not None:
        held.append(lock)
    log = SampleLog(folder / "samples.csv", rig.joint_names)
    metadata = {
        "species": species.name, "started_utc": stamp, "dry_run": args.dry_run,
        "emulated": emulation_record(rig, args.dry_run),
        "duration_s": args.duration, "ramp_s": RAMP_S, "argv": sys.argv,
        "injected_faults": [list(f) for f in getattr(emulators[0], "scheduled_faults", [])] if emulators else [],
        "drive": {"amplitudes_rad": drive.amplitudes_rad.tolist(), "phases_rad": drive.phases_rad.tolist(),
                  "frequency_hz": np.atleast_1d(drive.frequency_hz).tolist(),
                  "offsets_rad": drive.offsets_rad.tolist()},
        "rig": dataclasses.asdict(rig), "columns": log.columns, "versions": _versions(),
    }
    write_json_atomic(folder / "metadata.json", metadata, indent=2, default=str)
    return log, metadata


class _RigSession:
    """What a rig run holds open: the servo bus, the load cell's reader and monitor, the
    hardware interface and the sample log; ``shut_down`` closes them all (torque off first),
    whatever was opened by then."""

    def __init__(self, bus, log, stop):
        self.bus, self.log, self.stop = bus, log, stop
        self.reader = self.monitor = self.interface = None

    def shut_down(self):
        self.stop.stopping = True  # from here on a signal is noted, not raised
        self.bus.close()
        if self.reader is not None:
            self.reader.close()
        self.log.close()


def _open_load_cell(session, rig):
    """The load cell's reader (kept on ``session`` as soon as it is open, so a shutdown
    closes it) and its first reading within ``FIRST_READING_S``; then its monitor."""
    from fishdrake.hardware.loadcell import LoadCellCalibration, LoadCellMonitor, LoadCellReader

    calibration = LoadCellCalibration.from_config(rig.load_cell) if rig.load_cell.counts_per_newton else None
    if calibration is None:
        _say("load cell not calibrated: thrust is logged as NaN (run fishdrake calibrate-load-cell)")
    jump = rig.load_cell.max_jump_n * abs(rig.load_cell.counts_per_newton)
    session.reader = LoadCellReader(rig.load_cell.port, rig.load_cell.baud, calibration,
                                    max_jump_counts=jump, warn=lambda text: _say(f"warning: {text}")).open()
    try:
        session.reader.wait_for_samples(1, FIRST_READING_S)
    except ValueError as error:
        raise ValueError(f"{error}: is the Arduino running hx711_loadcell.ino?") from None
    session.monitor = LoadCellMonitor(session.reader, rig.load_cell.stall_s, rig.load_cell.stall_action)


def _drive(session, args, rig, species, emulators):
    """The load cell opened, the bus started (torque off), the swim diagram with the rig in
    the tail station's place built, torque on, then the drive in real time to
    ``args.duration``; raises whatever ends it early (the caller shuts down)."""
    from fishdrake.hardware.interface import HardwareTailInterface, MakeRealtimeSimulator
    from pydrake.systems.analysis import ApplySimulatorConfig, SimulatorConfig

    from fishdrake.scenario import HardwareTail, Scenario
    from fishdrake.station import MakeSwimDiagram

    if rig.load_cell.port:
        _open_load_cell(session, rig)
    session.bus.open(torque=False)
    # The same swim diagram as in simulation, with the rig in the tail station's place:
    # the swim dynamics turn the load cell's thrust into a forward-speed estimate.
    scenario = Scenario(species=species.name, trajectory="harmonic", duration_s=args.duration,
                        ramp_s=RAMP_S, driver=HardwareTail(control_period_s=rig.control_period_s))
    session.interface = HardwareTailInterface(session.bus, session.monitor, rig.control_period_s, session.log,
                                              rig.realtime_tolerance_s, rig.realtime_action)
    swim = MakeSwimDiagram(scenario, station=session.interface)
    simulator = MakeRealtimeSimulator(swim.diagram)
    # Fixed steps at the control period for the swim state: the load cell's thrust
    # arrives as a staircase, which an error-controlled integrator would chase.
    ApplySimulatorConfig(SimulatorConfig(integration_scheme="runge_kutta2", max_step_size=rig.control_period_s,
                                         use_error_control=False, target_realtime_rate=1.0), simulator)
    # Watchdog armed, then torque on; the first control update follows at once.
    session.bus.enable_torque()
    simulator.Initialize()  # real-time pacing counts from here
    if emulators:
        _arm_faults(emulators, emulators[0].scheduled_faults)
    # In one-second chunks, emptying the diagram's loggers after each: samples.csv
    # is the record, so memory stays flat however long the run.
    context = simulator.get_mutable_context()
    t = 0.0
    while t < args.duration:
        t = min(args.duration, t + 1.0)
        simulator.AdvanceTo(t)
        for logger in swim.loggers.values():
            logger.FindMutableLog(context).Clear()


def _finish(session, rig, species, folder, stamp, metadata, status, message, ended_by):
    """After the shutdown: a run that fell behind real time marked degraded, the suspect rows
    flagged, how it ended said, and the summary computed from samples.csv, written and
    printed. Returns the exit status."""
    from fishdrake.hardware.rig import give_up_time_s, servo_check_interval_s

    bus, log, interface = session.bus, session.log, session.interface
    if status == "completed" and interface is not None and interface.late_updates:
        status = "degraded"
        message = (f"{interface.late_updates} control updates ran more than {rig.realtime_tolerance_s} s "
                   f"behind real time (worst {interface.max_lateness_s:.3f} s): the rig was driven slower "
                   f"than the drive's frequency")
    torque = _torque_text(bus)
    suspect = None
    if ended_by and "verified_t_s" in ended_by and "t_s" in ended_by:
        suspect = [ended_by["verified_t_s"], ended_by["t_s"]]
        try:
            marked = flag_suspect_rows(log.path, *suspect)
            if marked:
                log.flag_rows["suspect"] = marked
        except OSError as error:  # the rows are on disk as written; the span is in the summary
            _say(f"run_tail: could not mark the suspect rows in {log.path}: {error.strerror or error}", err=True)
    if status != "completed":
        _say(f"run_tail: {status}: {message}; {torque}; {log.count} samples kept in "
             f"{folder / 'samples.csv'}", err=True)
    else:
        _say(f"run_tail: {torque}")
    try:
        summary = summarize(log.path, rig, species.drive.period_s, RAMP_S, status, message, species.name)
    except Exception as error:  # the samples are on disk; say why the figures are missing
        summary = {"status": status, "message": message, "samples": log.count,
                   "summary_error": f"{type(error).__name__}: {error}"}
        _say(f"run_tail: could not summarize {log.path}: {error}", err=True)
    summary["exit_code"] = EXIT_CODES[status]
    summary["emulated"] = metadata["emulated"]
    summary["torque_off"] = {"acknowledged_by": sorted(bus.torque_off_ids),
                             "all_acknowledged": bus.torque_off_acknowledged,
                             "states": {str(i): state for i, state in bus.torque_states().items()}}
    summary["faults"] = {"ended_by": ended_by, "rows_flagged": dict(log.flag_rows)}
    if suspect is not None:
        summary["faults"]["suspect_rows_t_s"] = suspect
    summary["load_cell"] = session.monitor.report() if session.monitor is not None else None
    summary["bus"] = {"cycles": bus.cycles, "failed_cycles": bus.failed_cycles, "retries": bus.retries,
                      "stale_replies_discarded": bus.stale_replies,
                      "servo_check_interval_s": servo_check_interval_s(rig),
                      "give_up_time_s": give_up_time_s(rig)}
    summary["signals_received"] = [signal.Signals(s).name for s in session.stop.received]
    summary["run_folder"] = str(folder)
    summary["summary_file"] = _write_summary(summary, folder, stamp)
    _print_summary(summary)
    return EXIT_CODES[status]


