#!/usr/bin/env python3
"""Drive the rig's tail with a species' motion in real time and log every sample.

    python hw/run_tail.py --species trevally --rig hw/rig.yaml              # the rig
    python hw/run_tail.py --species boxfish --duration 5 --dry-run          # no hardware

The diagram is WaveTrajectorySource(species drive) → HardwareTailInterface, run at
real-time rate 1. Before any motion the rig configuration is validated and the drive
(with its start-up ramp) is checked against the joint limits and the servo speed.

Each run writes a folder ``<out>/<UTC time>_<species>[_dry]/``:
  metadata.json  written first: arguments, rig, drive, versions, CSV columns;
  samples.csv    one row per control period, flushed as it is measured, so Ctrl-C or a
                 fault loses nothing already measured;
  summary.json   at the end (also printed): how the run ended, measured mean thrust,
                 the semi-empirical Lighthill thrust (thesis eq. 20–21, §5.1) from the
                 measured tip motion, and the joint tracking errors.

The Lighthill estimate uses the tip's lateral position computed from the measured joint
angles through the planar chain (the thesis used the laser for the same quantity;
``fishdrake.hardware.laser`` imports that CSV), differentiated in time, over the whole
drive periods after the ramp.

``--dry-run`` starts the servo-bus and load-cell emulators itself and points the rig at
them. The emulated load cell reads the instantaneous reactive thrust (m/2)·v_tip² of
the emulated servos' tip motion, plus noise — a stand-in so the pipeline can be tested,
not a prediction. ``--inject KIND[:ID]@T`` (dry run only) injects a fault at T seconds:
drop (2 replies lost), corrupt (1 bad CRC), silent, hwerror (overload), vanish.

Exit status: 0 completed, 1 interrupted (Ctrl-C), 2 refused (bad configuration),
3 fatal bus fault.
"""

import argparse
import csv
import dataclasses
import datetime
import json
import math
import pathlib
import sys
import threading

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
try:
    import fishdrake  # noqa: F401  (installed)
except ImportError:  # run from a checkout
    sys.path.insert(0, str(HERE.parent))
DEFAULT_RIG = HERE / "rig.yaml"
RAMP_S = 1.0  # smooth-step fade-in of the drive, so the servos do not start with a jump
FAULT_KINDS = ("drop", "corrupt", "silent", "hwerror", "vanish")


def parse_args(argv=None):
    from fishdrake.species import SPECIES_NAMES
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--species", required=True, help=f"one of {', '.join(SPECIES_NAMES)}")
    parser.add_argument("--duration", type=float, default=25.0, help="seconds of motion (the thesis logged 25 s)")
    parser.add_argument("--port", help="servo bus device (overrides the rig config)")
    parser.add_argument("--rig", default=str(DEFAULT_RIG), metavar="CONFIG", help="rig YAML (default hw/rig.yaml)")
    parser.add_argument("--dry-run", action="store_true", help="run against the emulated bus and load cell")
    parser.add_argument("--out", default="runs", help="folder for run folders (default ./runs)")
    parser.add_argument("--inject", action="append", default=[], metavar="KIND[:ID]@T",
                        help=f"dry run only: inject a fault ({', '.join(FAULT_KINDS)}) at T s")
    return parser.parse_args(argv)


def parse_fault(text, ids):
    """'silent:3@1.5' → ('silent', 3, 1.5); ValueError naming what is allowed."""
    try:
        what, at = text.split("@")
        kind, _, dxl_id = what.partition(":")
        dxl_id = int(dxl_id) if dxl_id else None
        at = float(at)
    except ValueError:
        raise ValueError(f"--inject {text!r}: use KIND[:ID]@SECONDS, e.g. silent:3@1.5") from None
    if kind not in FAULT_KINDS:
        raise ValueError(f"--inject {text!r}: fault kind {kind!r} unknown; allowed: {', '.join(FAULT_KINDS)}")
    if dxl_id is not None and dxl_id not in ids:
        raise ValueError(f"--inject {text!r}: ID {dxl_id} is not on the bus; IDs: {ids}")
    if kind in ("silent", "hwerror") and dxl_id is None:
        raise ValueError(f"--inject {text!r}: {kind} needs a servo ID, e.g. {kind}:{ids[-1]}@{at}")
    return kind, dxl_id, at


class SampleLog:
    """samples.csv, one row per control update, flushed per row."""

    def __init__(self, path, joint_names):
        self.columns = (["t_s", "host_time_s", "fresh"]
                        + [f"{q}_{n}_{u}" for q, u in (("desired", "rad"), ("commanded", "rad"),
                                                       ("measured", "rad"), ("velocity", "rad_s"),
                                                       ("current", "a")) for n in joint_names]
                        + ["thrust_n"])
        self._file = open(path, "w", newline="")
        self._writer = csv.writer(self._file)
        self._writer.writerow(self.columns)
        self._file.flush()
        self.rows = []

    def __call__(self, s):
        row = ([f"{s['t']:.6f}", f"{s['host_time']:.6f}", int(s["fresh"])]
               + [f"{v:.6g}" for key in ("desired", "commanded", "position", "velocity", "current")
                  for v in s[key]]
               + [f"{s['thrust']:.6g}"])
        self._writer.writerow(row)
        self._file.flush()
        self.rows.append(s)

    def close(self):
        self._file.close()


def summarize(rows, rig, drive_period_s, ramp_s, status, message):
    """Measured mean thrust, Lighthill thrust from the measured tip motion, tracking errors."""
    from fishdrake.hydrodynamics import lighthill_mean_thrust, virtual_mass_per_length
    from fishdrake.kinematics import planar_chain_points
    summary = {"status": status, "message": message, "samples": len(rows)}
    if not rows:
        return summary
    t = np.array([r["t"] for r in rows])
    desired = np.array([r["desired"] for r in rows])
    measured = np.array([r["position"] for r in rows])
    fresh = np.array([r["fresh"] for r in rows])
    thrust = np.array([r["thrust"] for r in rows])
    summary["duration_s"] = float(t[-1] - t[0])
    summary["fresh_fraction"] = float(fresh.mean())
    summary["host_elapsed_s"] = float(rows[-1]["host_time"] - rows[0]["host_time"])
    # Whole drive periods after the ramp.
    start = ramp_s
    periods = math.floor((t[-1] - start) / drive_period_s) if t[-1] > start else 0
    window = (t >= start) & (t < start + periods * drive_period_s) if periods else (t >= start)
    summary["periods_used"] = int(periods)
    finite = window & np.isfinite(thrust)
    summary["measured_mean_thrust_n"] = float(thrust[finite].mean()) if finite.any() else None
    if window.sum() >= 3:
        tip_y = planar_chain_points(measured[window], rig.link_lengths_m)[:, -1, 1]
        tip_v = np.gradient(tip_y, t[window])
        m = virtual_mass_per_length(rig.fin_width_m)
        summary["lighthill_mean_thrust_n"] = lighthill_mean_thrust(tip_v, m)
        summary["virtual_mass_per_length_kg_m"] = float(m)
        summary["tip_amplitude_m"] = float((tip_y.max() - tip_y.min()) / 2)
    else:
        summary["lighthill_mean_thrust_n"] = None
    error = desired[window] - measured[window] if window.any() else desired - measured
    summary["tracking_error"] = {
        name: {"rms_deg": float(np.degrees(np.sqrt(np.mean(error[:, k] ** 2)))),
               "max_deg": float(np.degrees(np.abs(error[:, k]).max()))}
        for k, name in enumerate(rig.joint_names)}
    return summary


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


def main(argv=None):
    args = parse_args(argv)
    try:
        return run(args)
    except ValueError as error:
        print(f"run_tail: refused before any motion: {error}", file=sys.stderr)
        return 2


def run(args):
    from fishdrake.hardware.rig import check_joint_trajectory, load_rig
    from fishdrake.species import get_species
    from fishdrake.trajectory_source import WaveTrajectorySource

    # ---- validation: nothing moves until all of this passes -----------------------
    species = get_species(args.species)
    if not (args.duration > 0 and math.isfinite(args.duration)):
        raise ValueError(f"--duration {args.duration} must be a positive number of seconds")
    rig = load_rig(args.rig)
    if args.port:
        rig = dataclasses.replace(rig, port=args.port)
    if args.inject and not args.dry_run:
        raise ValueError("--inject is for --dry-run only")
    faults = [parse_fault(text, rig.ids) for text in args.inject]
    source = WaveTrajectorySource(species.drive, ramp_s=RAMP_S)
    if species.drive.num_joints != len(rig.joints):
        raise ValueError(f"species {species.name!r} drives {species.drive.num_joints} joints; "
                         f"the rig has {len(rig.joints)}")
    times = np.arange(0.0, RAMP_S + species.drive.period_s, 1e-3)
    states = np.array([source.state_at(t) for t in times])
    n = species.drive.num_joints
    check_joint_trajectory(states[:, :n], states[:, n:], rig)

    emulators = []
    try:
        if args.dry_run:
            rig = _start_emulators(rig, emulators, faults)
        return _run_validated(args, rig, species, source, emulators)
    finally:
        for emulator in reversed(emulators):
            emulator.stop()


def _start_emulators(rig, emulators, faults):
    from fishdrake.hardware.emulator import ServoBusEmulator
    from fishdrake.hardware.loadcell import LoadCellCalibration, LoadCellEmulator
    from fishdrake.hydrodynamics import virtual_mass_per_length
    from fishdrake.kinematics import planar_chain_velocities

    bus_emulator = ServoBusEmulator(ids=rig.ids, baud=rig.baud).start()
    emulators.append(bus_emulator)
    m = virtual_mass_per_length(rig.fin_width_m)

    def reactive_thrust():
        v = planar_chain_velocities(bus_emulator.angles_rad(), bus_emulator.velocities_rad_s(),
                                    rig.link_lengths_m)[-1, 1]
        return 0.5 * m * v * v

    load_cell = rig.load_cell
    if not load_cell.counts_per_newton:
        load_cell = LoadCellCalibration(84000.0, 2.2e5, math.nan).to_config(load_cell)
    cell_emulator = LoadCellEmulator(reactive_thrust, load_cell.offset_counts,
                                     load_cell.counts_per_newton * load_cell.thrust_sign).start()
    emulators.append(cell_emulator)
    load_cell = dataclasses.replace(load_cell, port=cell_emulator.device_path)
    bus_emulator.scheduled_faults = faults
    print(f"dry run: servo bus emulator on {bus_emulator.device_path}, "
          f"load-cell emulator on {cell_emulator.device_path}")
    return dataclasses.replace(rig, port=bus_emulator.device_path, load_cell=load_cell)


def _arm_faults(emulators, faults):
    bus_emulator = emulators[0]
    actions = {
        "drop": lambda i: bus_emulator.drop_replies(2, i),
        "corrupt": lambda i: bus_emulator.corrupt_replies(1, i),
        "silent": lambda i: bus_emulator.set_silent(i),
        "hwerror": lambda i: bus_emulator.inject_hardware_error(i),
        "vanish": lambda i: bus_emulator.vanish(),
    }
    timers = []
    for kind, dxl_id, at in faults:
        timer = threading.Timer(at, actions[kind], args=(dxl_id,))
        timer.daemon = True
        timer.start()
        timers.append(timer)
    return timers


def _run_validated(args, rig, species, source, emulators):

    from fishdrake.hardware.device import BusFault, TailBus
    from fishdrake.hardware.interface import HardwareTailInterface, MakeRealtimeSimulator
    from fishdrake.hardware.loadcell import LoadCellCalibration, LoadCellReader
    from pydrake.systems.analysis import ApplySimulatorConfig, SimulatorConfig

    from fishdrake.scenario import HardwareTail, Scenario
    from fishdrake.station import MakeSwimDiagram

    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y%m%dT%H%M%S.%fZ")
    folder = pathlib.Path(args.out) / f"{stamp}_{species.name}{'_dry' if args.dry_run else ''}"
    folder.mkdir(parents=True, exist_ok=False)
    log = SampleLog(folder / "samples.csv", rig.joint_names)
    drive = species.drive
    metadata = {
        "species": species.name, "started_utc": stamp, "dry_run": args.dry_run,
        "duration_s": args.duration, "ramp_s": RAMP_S, "argv": sys.argv,
        "injected_faults": [list(f) for f in getattr(emulators[0], "scheduled_faults", [])] if emulators else [],
        "drive": {"amplitudes_rad": drive.amplitudes_rad.tolist(), "phases_rad": drive.phases_rad.tolist(),
                  "frequency_hz": np.atleast_1d(drive.frequency_hz).tolist(),
                  "offsets_rad": drive.offsets_rad.tolist()},
        "rig": dataclasses.asdict(rig), "columns": log.columns, "versions": _versions(),
    }
    with open(folder / "metadata.json", "w") as f:
        json.dump(metadata, f, indent=2, default=str)
    print(f"run folder: {folder}")

    bus = TailBus.from_rig(rig, log=lambda text: print(text))
    reader = None
    status, message = "completed", ""
    try:
        if rig.load_cell.port:
            calibration = (LoadCellCalibration.from_config(rig.load_cell)
                           if rig.load_cell.counts_per_newton else None)
            if calibration is None:
                print("load cell not calibrated: thrust is logged as NaN (see loadcell.calibrate)")
            reader = LoadCellReader(rig.load_cell.port, rig.load_cell.baud, calibration).open()
        bus.open()
        # The same swim diagram as in simulation, with the rig in the tail station's place:
        # the swim dynamics turn the load cell's thrust into a forward-speed estimate.
        scenario = Scenario(species=species.name, trajectory="harmonic", duration_s=args.duration,
                            ramp_s=RAMP_S, driver=HardwareTail(control_period_s=rig.control_period_s))
        swim = MakeSwimDiagram(scenario, station=HardwareTailInterface(bus, reader, rig.control_period_s, log))
        simulator = MakeRealtimeSimulator(swim.diagram)
        # Fixed steps at the control period for the swim state: the load cell's thrust
        # arrives as a staircase, which an error-controlled integrator would chase.
        ApplySimulatorConfig(SimulatorConfig(integration_scheme="runge_kutta2", max_step_size=rig.control_period_s,
                                             use_error_control=False, target_realtime_rate=1.0), simulator)
        simulator.Initialize()
        if emulators:
            _arm_faults(emulators, emulators[0].scheduled_faults)
        simulator.AdvanceTo(args.duration)
    except KeyboardInterrupt:
        status, message = "interrupted", "Ctrl-C: stopped by the user"
    except BusFault as fault:
        status, message = "fault", str(fault)
    except RuntimeError as error:  # a BusFault raised inside a Drake callback may arrive wrapped
        status, message = "fault", str(error)
    finally:
        bus.close()
        if reader is not None:
            reader.close()
        log.close()
    if status != "completed":
        print(f"run_tail: {status}: {message}; torque off, port released; "
              f"{len(log.rows)} samples kept in {folder / 'samples.csv'}", file=sys.stderr)
    summary = summarize(log.rows, rig, drive.period_s, RAMP_S, status, message)
    summary["run_folder"] = str(folder)
    with open(folder / "summary.json", "w") as f:
        json.dump(summary, f, indent=2)
    _print_summary(summary)
    return {"completed": 0, "interrupted": 1, "fault": 3}[status]


def _print_summary(s):
    def mn(value):
        return "n/a" if value is None else f"{value * 1e3:.2f} mN"
    print(f"run {s['status']}: {s['samples']} samples"
          + (f" over {s['duration_s']:.2f} s, {s['periods_used']} whole periods" if s["samples"] else ""))
    if s["samples"]:
        print(f"  measured mean thrust:           {mn(s['measured_mean_thrust_n'])}")
        print(f"  Lighthill (measured tip motion): {mn(s['lighthill_mean_thrust_n'])}")
        for name, e in s["tracking_error"].items():
            print(f"  tracking error {name}: RMS {e['rms_deg']:.2f}°, max {e['max_deg']:.2f}°")


if __name__ == "__main__":
    sys.exit(main())
