#!/usr/bin/env python3
"""Control-loop rate and real-time lateness against the emulated bus.

    python bench/bus.py [--seconds 3] [--loop-seconds 10] [--json out.json]

Two measurements, both through the real dynamixel_sdk on a pseudo-terminal:

1. Back to back: what HardwareTailInterface does per period (one GroupSyncWrite of 3
   goal positions and one sync read of the present block of 3 servos, plus a Hardware
   Error Status read every 10th cycle) with no sleep, at 57600 and 1 000 000 baud, with
   and without a 16 ms USB latency (a U2D2's FTDI latency timer on Linux). It prints the
   achieved rate, the wire time per cycle from the byte count, and so what limits it.
2. The control loop as run_tail runs it: HardwareTailInterface driven by a harmonic
   WaveTrajectorySource in a Drake Simulator at real-time rate 1, at the rig's control
   period (57600 baud, 25 ms, as hw/rig.yaml) and at 1 Mbps / 10 ms (the tests' rig).
   Each update's lateness is its host time minus (host time at t = 0 + simulated time):
   how far the rig runs behind the trajectory's clock. It prints the achieved rate and
   the lateness distribution.
3. Giving up on a silent bus (``--only give-up`` runs just this): the shipped rig
   (hw/rig.yaml, 57600 baud) cycling, then every servo silent; the time until the
   BusFault and until the torque-off writes were tried, and the requests sent, against
   the bound ``rig.give_up_time_s``, at the shipped 34 ms reply timeout and at 0.5 s
   (which ``load_rig`` refuses: its bound exceeds ``give_up_max_s``).

Run it with the machine loaded (e.g. two ``python3 -c 'while True: pass'``) to see what
a busy rig PC does; the numbers vary from run to run.
"""

import argparse
import pathlib
import signal
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from fishdrake.hardware.device import BusFault, TailBus  # noqa: E402
from fishdrake.hardware.emulator import ServoBusEmulator  # noqa: E402
from fishdrake.hardware.rig import RigConfig, estimated_cycle_time_s, give_up_time_s, load_rig  # noqa: E402


def _terminate_as_interrupt(signum, frame):
    raise KeyboardInterrupt(f"signal {signum}")


def measure_back_to_back(baud, seconds, usb_latency_s=0.0):
    rig = RigConfig(baud=baud, control_period_s=0.1, bus_watchdog_s=1.0)
    with ServoBusEmulator(ids=rig.ids, baud=baud, usb_latency_s=usb_latency_s) as emu:
        bus = TailBus.from_rig(rig, port_name=emu.device_path, log=None)
        try:
            bus.open()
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


def measure_control_loop(baud, period_s, seconds):
    """The real-time diagram loop: achieved rate and per-update lateness."""
    from pydrake.systems.framework import DiagramBuilder

    from fishdrake import ports
    from fishdrake.hardware.interface import HardwareTailInterface, MakeRealtimeSimulator
    from fishdrake.species import get_species
    from fishdrake.trajectory_source import WaveTrajectorySource

    rig = RigConfig(baud=baud, control_period_s=period_s)
    samples = []
    with ServoBusEmulator(ids=rig.ids, baud=baud) as emu:
        bus = TailBus.from_rig(rig, port_name=emu.device_path, log=None)
        try:
            bus.open()  # torque (and the armed watchdog) once the diagram is built
            builder = DiagramBuilder()
            hw = builder.AddSystem(HardwareTailInterface(bus, period_s=period_s,
                                                         sample_listener=samples.append))
            source = builder.AddSystem(WaveTrajectorySource(get_species("trevally").drive, ramp_s=1.0))
            builder.Connect(source.GetOutputPort("position"), hw.GetInputPort(ports.POSITION))
            simulator = MakeRealtimeSimulator(builder.Build())
            bus.enable_torque()
            simulator.Initialize()
            simulator.AdvanceTo(seconds)
            failed = bus.failed_cycles
        finally:
            bus.close()
    t = np.array([s["t"] for s in samples])
    host = np.array([s["host_time"] for s in samples])
    lateness = (host - host[0]) - (t - t[0])
    elapsed = host[-1] - host[0]
    return {"baud": baud, "period_ms": period_s * 1e3, "updates": len(samples),
            "target_hz": 1.0 / period_s, "rate_hz": (len(samples) - 1) / elapsed,
            "realtime_factor": (t[-1] - t[0]) / elapsed,
            "lateness_ms": {q: float(np.percentile(lateness, q) * 1e3) for q in (50, 95, 99)}
            | {"max": float(lateness.max() * 1e3), "final": float(lateness[-1] * 1e3)},
            "late_over_one_period": int((lateness > period_s).sum()), "failed": failed}


def measure_give_up(reply_timeout_s):
    """Every servo silent mid-run: seconds to the BusFault, to the end of close()."""
    import dataclasses
    rig = dataclasses.replace(load_rig(), reply_timeout_s=reply_timeout_s, bus_watchdog_s=2.0)
    with ServoBusEmulator(ids=rig.ids, baud=rig.baud) as emu:
        bus = TailBus.from_rig(rig, port_name=emu.device_path, log=None)
        try:
            bus.open()
            for _ in range(5):
                bus.cycle(np.zeros(len(rig.ids)))
                time.sleep(rig.control_period_s)
            for dxl_id in rig.ids:
                emu.set_silent(dxl_id)
            sent_before, start = len(emu.received), time.monotonic()
            try:
                while True:
                    bus.cycle(np.zeros(len(rig.ids)))
                    time.sleep(rig.control_period_s)
            except BusFault:
                fault_s = time.monotonic() - start
        finally:
            bus.close()
        closed_s = time.monotonic() - start
        sent = len(emu.received) - sent_before
    return {"reply_timeout_s": reply_timeout_s, "fault_s": fault_s, "given_up_s": closed_s,
            "requests": sent, "bound_s": give_up_time_s(rig), "ceiling_s": rig.give_up_max_s}


def main(argv=None):
    parser = argparse.ArgumentParser(description="control-loop rate and lateness against the emulated bus")
    parser.add_argument("--seconds", type=float, default=3.0, help="per back-to-back case [s]")
    parser.add_argument("--loop-seconds", type=float, default=10.0, help="per real-time loop case [s]")
    parser.add_argument("--json", help="also write the figures to this file")
    parser.add_argument("--only", choices=("give-up",), help="run only this measurement")
    args = parser.parse_args(argv)
    for signum in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(signum, _terminate_as_interrupt)  # finally: torque off, as on Ctrl-C
    results = {"back_to_back": [], "control_loop": [], "give_up": []}
    if args.only != "give-up":
        _loops(args, results)
    print("\ngiving up on a silent bus (the shipped rig at 57600 baud, every servo silent):")
    print(f"{'reply timeout':>13} {'fault after':>12} {'given up':>9} {'requests':>9} {'bound':>7} {'ceiling':>8}")
    for reply in (0.034, 0.5):
        r = measure_give_up(reply)
        results["give_up"].append(r)
        print(f"{reply * 1e3:>11.0f}ms {r['fault_s']:>10.2f} s {r['given_up_s']:>7.2f} s {r['requests']:>9} "
              f"{r['bound_s']:>5.2f} s {r['ceiling_s']:>6.1f} s"
              + ("  (load_rig refuses: bound > ceiling)" if r["bound_s"] > r["ceiling_s"] else ""))
    if args.json:
        from fishdrake.atomic_io import write_json_atomic
        write_json_atomic(pathlib.Path(args.json), results, indent=2)
    return 0


def _loops(args, results):
    print("back to back (no sleep):")
    print(f"{'baud':>8} {'USB lat':>8} {'rate':>9} {'mean':>8} {'p95':>8} {'wire':>8} {'host+pty':>9}  limited by")
    for baud, latency in ((57600, 0.0), (1_000_000, 0.0), (57600, 0.016), (1_000_000, 0.016)):
        try:
            r = measure_back_to_back(baud, args.seconds, latency)
        except BusFault as fault:  # reported, not hidden: a false fault under load is a finding
            results["back_to_back"].append({"baud": baud, "usb_latency_ms": latency * 1e3, "fault": str(fault)})
            print(f"{baud:>8} {latency * 1e3:>6.0f}ms  FAULT: {fault}")
            continue
        results["back_to_back"].append(r)
        overhead = r["mean_ms"] - r["wire_ms"] - latency * 1e3
        limit = ("USB latency timer" if latency else
                 "wire time (bytes × 10 bit / baud)" if r["wire_ms"] > overhead else
                 "host: Python SDK + pty round trips")
        print(f"{baud:>8} {r['usb_latency_ms']:>6.0f}ms {r['rate_hz']:>7.1f}Hz {r['mean_ms']:>6.2f}ms "
              f"{r['p95_ms']:>6.2f}ms {r['wire_ms']:>6.2f}ms {overhead:>7.2f}ms  {limit}"
              + (f"  ({r['failed']} failed cycles)" if r["failed"] else ""))
    print("\nreal-time control loop (HardwareTailInterface in a Simulator at rate 1):")
    print(f"{'baud':>8} {'period':>7} {'target':>8} {'achieved':>9} {'RT factor':>9} "
          f"{'late p50':>9} {'p95':>8} {'p99':>8} {'max':>8} {'final':>8} {'>1 period':>9}")
    for baud, period in ((57600, 0.025), (1_000_000, 0.010)):
        try:
            r = measure_control_loop(baud, period, args.loop_seconds)
        except (BusFault, RuntimeError) as fault:
            results["control_loop"].append({"baud": baud, "period_ms": period * 1e3, "fault": str(fault)})
            print(f"{baud:>8} {period * 1e3:>5.0f}ms  FAULT: {fault}")
            continue
        results["control_loop"].append(r)
        late = r["lateness_ms"]
        print(f"{baud:>8} {r['period_ms']:>5.0f}ms {r['target_hz']:>6.1f}Hz {r['rate_hz']:>7.2f}Hz "
              f"{r['realtime_factor']:>9.3f} {late[50]:>7.2f}ms {late[95]:>6.2f}ms {late[99]:>6.2f}ms "
              f"{late['max']:>6.2f}ms {late['final']:>6.2f}ms {r['late_over_one_period']:>5}/{r['updates']}"
              + (f"  ({r['failed']} failed cycles)" if r["failed"] else ""))


if __name__ == "__main__":
    sys.exit(main())
