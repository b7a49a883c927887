"""A dry run's emulated rig and injected faults: the servo-bus and load-cell emulators a
``--dry-run`` starts in this process (at ``DRY_RUN_BAUD``, with the reply, watchdog,
lateness and stall allowances a shared host needs), ``--inject`` parsed and armed on
timers, and whether a run's devices were emulators (``emulation_record``). The module
docstring of ``fishdrake.hardware.run`` says what each fault does."""

import dataclasses
import math
import os
import threading

SERVO_FAULTS = ("drop", "corrupt", "late", "silent", "hwerror", "vanish", "reboot", "limp")
CELL_FAULTS = ("cellstall", "celldisconnect", "celljoin", "cellsaturate", "celldowngrade")
FAULT_KINDS = SERVO_FAULTS + CELL_FAULTS
NEEDS_ID = ("silent", "hwerror", "reboot", "limp")
CELL_STALL_DEFAULT_S = 8.0  # --inject cellstall@T without a length: past DRY_RUN_CELL_STALL_S
DRY_RUN_REPLY_TIMEOUT_S = 0.5  # the emulated servos share the host's CPU (see _start_emulators)
DRY_RUN_WATCHDOG_S = 2.0  # > (max_retries + 1) × DRY_RUN_REPLY_TIMEOUT_S
DRY_RUN_BAUD = 1_000_000  # the dry run's emulated bus (module docstring); 0 = the rig file's
DRY_RUN_EMULATOR_WAKE_S = 0.005  # the dry run's emulator thread wakes 200×/s, not 1000×/s, when idle
# A shared host stops a process now and then: with two busy processes and other jobs
# (load average ≈ 6 on 2 cores) a plain 25 ms sleep overslept by up to 0.56 s, and dry
# runs stopped "late" after one 1–1.9 s gap although they ran at 40 Hz otherwise. A dry
# run tolerates this much lateness (the rig file's value if larger); its summary still
# reports every lateness figure.
DRY_RUN_REALTIME_TOLERANCE_S = 5.0
# The emulated load cell is a thread too: with two busy processes beside the test suite a
# plain dry run once read no line for 1.03 s and stopped on a "stall" of the host's making.
DRY_RUN_CELL_STALL_S = 5.0
LATE_REPLY_S = 0.6  # --inject late: one reply this late, past the dry run's reply timeout


def parse_fault(text, ids):
    """'silent:3@1.5' → ('silent', 3, 1.5); 'cellstall:2@4' → ('cellstall', 2.0, 4.0);
    ValueError naming what is allowed."""
    try:
        what, at = text.split("@")
        kind, _, arg = what.partition(":")
        at = float(at)
        if kind == "cellstall":
            arg = float(arg) if arg else CELL_STALL_DEFAULT_S
            if not (math.isfinite(arg) and arg > 0):
                raise ValueError
        else:
            arg = int(arg) if arg else None
    except ValueError:
        raise ValueError(f"--inject {text!r}: use KIND[:ID]@SECONDS, e.g. silent:3@1.5 "
                         f"(cellstall[:SECONDS]@T for the load cell)") from None
    if kind not in FAULT_KINDS:
        raise ValueError(f"--inject {text!r}: fault kind {kind!r} unknown; allowed: {', '.join(FAULT_KINDS)}")
    if not (math.isfinite(at) and at >= 0):
        raise ValueError(f"--inject {text!r}: the time {at} must be a finite number of seconds ≥ 0")
    if kind in SERVO_FAULTS:
        if arg is not None and arg not in ids:
            raise ValueError(f"--inject {text!r}: ID {arg} is not on the bus; IDs: {ids}")
        if kind in NEEDS_ID and arg is None:
            raise ValueError(f"--inject {text!r}: {kind} needs a servo ID, e.g. {kind}:{ids[-1]}@{at}")
    elif kind != "cellstall" and arg is not None:
        raise ValueError(f"--inject {text!r}: {kind} takes no argument")
    return kind, arg, at


def _is_pseudo_terminal(port):
    """A pty (/dev/pts/N, or a link to one): what the emulators open; a U2D2 or an
    Arduino Uno is a USB serial device (/dev/ttyUSB*, /dev/ttyACM*)."""
    if not port:
        return False
    real = os.path.realpath(port)
    return real.startswith("/dev/pts/") or real.startswith("/dev/ttys") or real == "/dev/ptmx"


def emulation_record(rig, dry_run):
    """metadata/summary ``emulated``: which devices were emulators, and how that is known."""
    if dry_run:
        return {"servo_bus": True, "load_cell": bool(rig.load_cell.port),
                "how": "run_tail.py --dry-run started its own emulators"}
    bus, cell = _is_pseudo_terminal(rig.port), _is_pseudo_terminal(rig.load_cell.port)
    ptys = [f"{what} {port}" for what, port, flag in (("servo bus", rig.port, bus),
                                                       ("load cell", rig.load_cell.port, cell)) if flag]
    how = (f"{' and '.join(ptys)} {'is a pseudo-terminal' if len(ptys) == 1 else 'are pseudo-terminals'}, "
           "as the emulators of fishdrake emulate-bus open" if ptys else "serial devices, not pseudo-terminals")
    return {"servo_bus": bus, "load_cell": cell, "how": how}


def _start_emulators(rig, emulators, faults, with_load_cell=True, species_name="", baud=DRY_RUN_BAUD):
    from fishdrake.scenarios import lighthill_virtual_mass
    from fishdrake.hardware.emulator import ServoBusEmulator
    from fishdrake.hardware.loadcell import LoadCellCalibration, LoadCellEmulator
    from fishdrake.hardware.rig import give_up_time_s
    from fishdrake.kinematics import planar_chain_velocities

    baud = baud or rig.baud
    bus_emulator = ServoBusEmulator(ids=rig.ids, baud=baud, wake_s=DRY_RUN_EMULATOR_WAKE_S).start()
    emulators.append(bus_emulator)
    # The emulated load cell reads the tip's reactive thrust (m/2)·ẏ² with the m the
    # summary and `fishdrake analyze` use, so a dry run's figures are on the rig's scale.
    m, _ = lighthill_virtual_mass(species_name, rig.fin_width_m)

    def reactive_thrust():
        v = planar_chain_velocities(bus_emulator.angles_rad(), bus_emulator.velocities_rad_s(),
                                    rig.link_lengths_m)[-1, 1]
        return 0.5 * m * v * v

    load_cell = rig.load_cell
    if with_load_cell:
        if not load_cell.counts_per_newton:
            load_cell = LoadCellCalibration(84000.0, 2.2e5, math.nan).to_config(load_cell)
        cell_emulator = LoadCellEmulator(reactive_thrust, load_cell.offset_counts,
                                         load_cell.counts_per_newton * load_cell.thrust_sign).start()
        emulators.append(cell_emulator)
        load_cell = dataclasses.replace(load_cell, port=cell_emulator.device_path,
                                        stall_s=max(load_cell.stall_s, DRY_RUN_CELL_STALL_S))
        cell_text = (f"load-cell emulator on {cell_emulator.device_path} (a stall past {load_cell.stall_s:g} s; the "
                     f"rig file's {rig.load_cell.stall_s:g} s)")
    else:
        load_cell = dataclasses.replace(load_cell, port="")
        cell_text = "no load cell (--no-load-cell)"
    bus_emulator.scheduled_faults = faults
    # The emulated servos are a thread of this process: on a busy host they answer when
    # they get the CPU, which a real servo does not need. Give them time, so that a
    # dry run's faults are the injected ones, not the host's load.
    # The bus watchdog then has to outlast those waits (the rig file's value if longer).
    reply_timeout_s = max(rig.reply_timeout_s, DRY_RUN_REPLY_TIMEOUT_S)
    watchdog_s = max(rig.bus_watchdog_s, DRY_RUN_WATCHDOG_S) if rig.bus_watchdog_s else 0.0
    tolerance_s = max(rig.realtime_tolerance_s, DRY_RUN_REALTIME_TOLERANCE_S)
    dry = dataclasses.replace(rig, port=bus_emulator.device_path, load_cell=load_cell, baud=baud,
                              reply_timeout_s=reply_timeout_s, bus_watchdog_s=watchdog_s,
                              realtime_tolerance_s=tolerance_s)
    baud_text = (f"{baud} baud (the rig file's {rig.baud} baud cycle is "
                 f"{_cycle_ms(rig):.0f} ms of the {rig.control_period_s * 1e3:g} ms period on the wire; "
                 f"--dry-run-baud 0 keeps it)" if baud != rig.baud else f"{baud} baud (the rig file's)")
    print(f"dry run: servo bus emulator on {bus_emulator.device_path} at {baud_text}, {cell_text}; "
          f"control period {rig.control_period_s * 1e3:g} ms; replies waited for up to {reply_timeout_s} s, "
          f"a silent bus given up within {give_up_time_s(dry):.1f} s; lateness behind real time tolerated up "
          f"to {tolerance_s:g} s (the rig file's {rig.realtime_tolerance_s:g} s: this host's CPU is shared)")
    return dry


def _cycle_ms(rig):
    from fishdrake.hardware.rig import estimated_cycle_time_s
    return estimated_cycle_time_s(rig) * 1e3


def _arm_faults(emulators, faults):
    bus_emulator = emulators[0]
    cell = emulators[1] if len(emulators) > 1 else None
    actions = {
        "drop": lambda i: bus_emulator.drop_replies(2, i),
        "corrupt": lambda i: bus_emulator.corrupt_replies(1, i),
        "late": lambda i: bus_emulator.delay_replies(1, LATE_REPLY_S, i),
        "silent": lambda i: bus_emulator.set_silent(i),
        "hwerror": lambda i: bus_emulator.inject_hardware_error(i),
        "vanish": lambda i: bus_emulator.vanish(),
        "reboot": lambda i: bus_emulator.reboot_servo(i),
        "limp": lambda i: bus_emulator.drop_torque(i),
        "cellstall": lambda seconds: cell.stall(seconds),
        "celldisconnect": lambda _: cell.disconnect(),
        "celljoin": lambda _: cell.join_next(),
        "cellsaturate": lambda _: cell.saturate(1),
        "celldowngrade": lambda _: cell.downgrade(),
    }
    timers = []
    for kind, arg, at in faults:
        timer = threading.Timer(at, actions[kind], args=(arg,))
        timer.daemon = True
        timer.start()
        timers.append(timer)
    return timers
