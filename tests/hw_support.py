"""Shared set-up for the hardware tests: a 1 Mbps emulated bus and a rig pointing at it."""

import contextlib
import dataclasses
import time

from dynamixel_sdk import PacketHandler, PortHandler

from fishdrake.hardware.device import TailBus
from fishdrake.hardware.emulator import ServoBusEmulator
from fishdrake.hardware.rig import RigConfig

FAST_BAUD = 1_000_000


class PatientPortHandler(PortHandler):
    """The SDK's port with a longer reply allowance (as a larger USB latency timer
    would give), so a loaded test machine's scheduling delay is not a lost reply."""

    ALLOWANCE_MS = 500.0

    def setPacketTimeout(self, packet_length):
        super().setPacketTimeout(packet_length)
        self.packet_timeout += self.ALLOWANCE_MS


def make_rig(port, **changes):
    """The default (thesis) rig on ``port`` at 1 Mbps, short error budget for tests.
    Falling behind real time is flagged, not a stop: on a loaded test machine a 100 Hz
    loop may lag, and tests that are not about real time check the flag against the
    lateness logged instead (tests about real time set ``realtime_action="stop"``).
    Replies get 0.45 s beyond their wire time (the rig's default is the SDK's 34 ms), so
    a loaded machine's scheduling delay is not mistaken for a lost reply: a reply the
    tests drop costs 0.45 s, and the bus watchdog is 2 s so that the retries after one do
    not trip it. Those waits make giving up on a silent bus take up to 9.19 s
    (``rig.give_up_time_s``), so the ceiling ``give_up_max_s`` is raised to the hard
    ceiling, ``rig.GIVE_UP_CEILING_S`` = 10 s."""
    rig = RigConfig(port=port, baud=FAST_BAUD, control_period_s=0.01, error_budget_s=0.15,
                    health_check_every=2, realtime_action="flag", reply_timeout_s=0.45,
                    bus_watchdog_s=2.0, give_up_max_s=10.0)
    return dataclasses.replace(rig, **changes)


def start_bus(emu, messages=None, **changes):
    rig = make_rig(emu.device_path, **changes)
    log = messages.append if messages is not None else (lambda m: None)
    return TailBus.from_rig(rig, log=log).open(torque=True)



__all__ = ["FAST_BAUD", "PatientPortHandler", "ServoBusEmulator", "start_bus", "make_rig", "sdk_session",
           "wait_for", "run_into", "HANG_S"]


HANG_S = 120.0  # generous: only a real hang gets this far (no test leans on a wall-clock margin)


def wait_for(condition, what, timeout_s=HANG_S, process=None):
    """Polls ``condition`` until true; fails naming ``what`` on a hang, or at once if the
    ``run_tail`` ``process`` being watched exits first (with its output)."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if process is not None and process.poll() is not None:
            raise AssertionError(f"run_tail exited ({process.returncode}) while waiting for {what}:\n"
                                 f"{process.stdout.read()}\n{process.stderr.read()}")
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.01)


def run_into(run_tail, tmp_path, rig, *extra):
    """(exit code, run folders) of ``run_tail.main`` for the trevally with rig file ``rig``,
    writing under ``tmp_path / "runs"``."""
    out = tmp_path / "runs"
    code = run_tail.main(["--species", "trevally", "--rig", str(rig), "--out", str(out), *extra])
    folders = sorted(out.glob("*")) if out.exists() else []
    return code, folders


@contextlib.contextmanager
def sdk_session(ids=(1, 2, 3), baud=1_000_000):
    """(emulator, the real SDK's port on it, a Protocol 2.0 PacketHandler): the emulated
    bus as ROBOTIS's own code sees it, port closed on the way out."""
    with ServoBusEmulator(ids=ids, baud=baud) as emu:
        port = PatientPortHandler(emu.device_path)
        assert port.setBaudRate(baud)
        try:
            yield emu, port, PacketHandler(2.0)
        finally:
            port.closePort()
