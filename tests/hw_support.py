"""Shared set-up for the hardware tests: a 1 Mbps emulated bus and a rig pointing at it."""

import dataclasses

from dynamixel_sdk import PortHandler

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
    Replies get 0.5 s beyond their wire time (the rig's default is the SDK's 34 ms), so
    a loaded machine's scheduling delay is not mistaken for a lost reply: a reply the
    tests drop costs 0.5 s, and the bus watchdog is 2 s so that the retries after one do
    not trip it. Those 0.5 s waits make giving up on a silent bus take up to ~11 s
    (``rig.give_up_time_s``), so the ceiling ``give_up_max_s`` is raised to 20 s."""
    rig = RigConfig(port=port, baud=FAST_BAUD, control_period_s=0.01, error_budget_s=0.15,
                    health_check_every=2, realtime_action="flag", reply_timeout_s=0.5,
                    bus_watchdog_s=2.0, give_up_max_s=20.0)
    return dataclasses.replace(rig, **changes)


def start_bus(emu, messages=None, **changes):
    rig = make_rig(emu.device_path, **changes)
    log = messages.append if messages is not None else (lambda m: None)
    return TailBus.from_rig(rig, log=log).open(torque=True)



__all__ = ["FAST_BAUD", "PatientPortHandler", "ServoBusEmulator", "start_bus", "make_rig"]
