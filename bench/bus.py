#!/usr/bin/env python3
"""Control-loop rate against the emulated bus at 57600 and 1 000 000 baud.

    python bench/bus.py [--seconds 3]

Each cycle is what HardwareTailInterface does per period: one GroupSyncWrite of 3 goal
positions and one GroupSyncRead of the 10-byte present block of 3 servos (plus a
Hardware Error Status read every 10th cycle), through the real dynamixel_sdk, back to
back with no sleep. The emulator delays each reply by its wire time at the baud rate and
the Return Delay Time (0, as in hw/rig.yaml), optionally plus a USB latency (a U2D2's
FTDI latency timer is 16 ms by default on Linux). It prints the achieved rate, the wire
time per cycle from the byte count, and so what limits the loop.
"""

import argparse
import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from fishdrake.hardware.device import TailBus  # noqa: E402
from fishdrake.hardware.emulator import ServoBusEmulator  # noqa: E402
from fishdrake.hardware.rig import RigConfig, estimated_cycle_time_s  # noqa: E402


def measure(baud, seconds, usb_latency_s=0.0):
    rig = RigConfig(baud=baud, control_period_s=0.1, bus_watchdog_s=1.0)
    with ServoBusEmulator(ids=rig.ids, baud=baud, usb_latency_s=usb_latency_s) as emu:
        bus = TailBus.from_rig(rig, port_name=emu.device_path, log=None).open()
        try:
            durations = []
            t_end = time.perf_counter() + seconds
            k = 0
            while time.perf_counter() < t_end:
                q = 0.3 * np.sin(2 * np.pi * 0.75 * k * 0.01 + np.array([0.0, -0.6, -0.5]))
                t0 = time.perf_counter()
                bus.cycle(q)
                durations.append(time.perf_counter() - t0)
                k += 1
            failed = bus.failed_cycles
        finally:
            bus.close()
    durations = np.array(durations)
    return {"baud": baud, "usb_latency_ms": usb_latency_s * 1e3, "cycles": len(durations),
            "rate_hz": len(durations) / durations.sum(), "mean_ms": durations.mean() * 1e3,
            "p95_ms": np.percentile(durations, 95) * 1e3,
            "wire_ms": estimated_cycle_time_s(rig) * 1e3, "failed": failed}


def main(argv=None):
    parser = argparse.ArgumentParser(description="control-loop rate against the emulated bus")
    parser.add_argument("--seconds", type=float, default=3.0)
    args = parser.parse_args(argv)
    print(f"{'baud':>8} {'USB lat':>8} {'rate':>9} {'mean':>8} {'p95':>8} {'wire':>8} {'host+pty':>9}  limited by")
    for baud, latency in ((57600, 0.0), (1_000_000, 0.0), (57600, 0.016), (1_000_000, 0.016)):
        r = measure(baud, args.seconds, latency)
        overhead = r["mean_ms"] - r["wire_ms"] - latency * 1e3
        limit = ("USB latency timer" if latency else
                 "wire time (bytes × 10 bit / baud)" if r["wire_ms"] > overhead else
                 "host: Python SDK + pty round trips")
        print(f"{baud:>8} {r['usb_latency_ms']:>6.0f}ms {r['rate_hz']:>7.1f}Hz {r['mean_ms']:>6.2f}ms "
              f"{r['p95_ms']:>6.2f}ms {r['wire_ms']:>6.2f}ms {overhead:>7.2f}ms  {limit}"
              + (f"  ({r['failed']} failed cycles)" if r["failed"] else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
