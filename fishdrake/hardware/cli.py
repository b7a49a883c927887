"""``fishdrake emulate-bus``: an emulated servo bus (and load cell) for dry runs;
``fishdrake calibrate-load-cell``: the load-cell calibration (``calibrate.py``)."""

import math
import time


def register(subparsers):
    """Adds ``emulate-bus`` and ``calibrate-load-cell`` to the ``fishdrake`` subparsers."""
    from fishdrake.hardware import calibrate
    calibrate.register(subparsers)
    parser = subparsers.add_parser(
        "emulate-bus",
        help="start an emulated XM430 servo bus (and HX711 load cell) on pseudo-terminals",
        description="Starts a Protocol 2.0 servo-bus emulator on a pty, prints its device "
                    "path, and runs until Ctrl-C. Point hw/run_tail.py --port (or the "
                    "Dynamixel Wizard) at it.")
    parser.add_argument("--ids", default="1,2,3", help="servo IDs, comma-separated (default 1,2,3)")
    parser.add_argument("--baud", type=int, default=57600, help="bus baud rate (default 57600)")
    parser.add_argument("--usb-latency-ms", type=float, default=0.0,
                        help="emulated USB adapter latency per reply [ms] (U2D2 default 16)")
    parser.add_argument("--load-cell", action="store_true", help="also emulate the Arduino/HX711 stream")
    parser.add_argument("--seconds", type=float, default=None, help="stop after this long (default: until Ctrl-C)")
    parser.set_defaults(func=run)


def run(args):
    """``fishdrake emulate-bus``: starts the servo-bus emulator (and with ``--load-cell`` the HX711
    emulator) on pseudo-terminals, prints their devices and serves them until Ctrl-C or
    ``--seconds``. Returns 0."""
    from fishdrake.hardware.emulator import ServoBusEmulator
    from fishdrake.hardware.loadcell import LoadCellEmulator
    try:
        ids = [int(i) for i in args.ids.split(",") if i.strip()]
    except ValueError:
        raise ValueError(f"--ids {args.ids!r}: give integers 0–252 separated by commas") from None
    bad = [i for i in ids if not 0 <= i <= 252]
    if bad or not ids:
        raise ValueError(f"--ids {args.ids!r}: IDs must be 0–252, at least one")
    if not (math.isfinite(args.usb_latency_ms) and args.usb_latency_ms >= 0):
        raise ValueError(f"--usb-latency-ms {args.usb_latency_ms}: must be a finite number of milliseconds ≥ 0")
    if args.seconds is not None and not (math.isfinite(args.seconds) and args.seconds > 0):
        raise ValueError(f"--seconds {args.seconds}: must be a finite number of seconds > 0 (or left out: "
                         "run until Ctrl-C)")
    emulators = [ServoBusEmulator(ids=ids, baud=args.baud, usb_latency_s=args.usb_latency_ms * 1e-3).start()]
    print(f"servo bus: {emulators[0].device_path}  (IDs {ids}, {args.baud} baud, XM430-W350 model 1020)",
          flush=True)
    if args.load_cell:
        emulators.append(LoadCellEmulator().start())
        print(f"load cell: {emulators[1].device_path}  (HX711,<seq>,<raw>,<CRC-8> lines at 10 Hz)", flush=True)
    try:
        deadline = None if args.seconds is None else time.monotonic() + args.seconds
        while deadline is None or time.monotonic() < deadline:
            time.sleep(0.1)
    except KeyboardInterrupt:
        pass
    finally:
        for emulator in emulators:
            emulator.stop()
        print("emulators stopped", flush=True)
    return 0
