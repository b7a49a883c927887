"""Shared set-up for the hardware tests: a 1 Mbps emulated bus and a rig pointing at it."""

import dataclasses

from fishdrake.hardware.device import TailBus
from fishdrake.hardware.emulator import ServoBusEmulator
from fishdrake.hardware.rig import RigConfig

FAST_BAUD = 1_000_000


def make_rig(port, **changes):
    """The default (thesis) rig on ``port`` at 1 Mbps, short error budget for tests."""
    rig = RigConfig(port=port, baud=FAST_BAUD, control_period_s=0.01, error_budget_s=0.15,
                    health_check_every=2)
    return dataclasses.replace(rig, **changes)


def start_bus(emu, messages=None, **changes):
    rig = make_rig(emu.device_path, **changes)
    log = messages.append if messages is not None else (lambda m: None)
    return TailBus.from_rig(rig, log=log).open()



__all__ = ["FAST_BAUD", "ServoBusEmulator", "start_bus", "make_rig"]
