"""HardwareTailInterface: the station's non-cheat ports, and a short real-time run
against the emulated bus through the real dynamixel_sdk."""

import time

import numpy as np
import pytest
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from fishdrake import ports
from fishdrake.hardware.interface import HardwareTailInterface, MakeRealtimeSimulator

from hw_support import FAST_BAUD, ServoBusEmulator, start_bus


def test_ports_match_the_station_contract():
    with ServoBusEmulator(ids=(1, 2, 3), baud=FAST_BAUD) as emu:
        bus = start_bus(emu)
        try:
            system = HardwareTailInterface(bus, period_s=0.01)
            inputs, outputs = ports.non_cheat_ports(system)
        finally:
            bus.close()
    assert inputs == {ports.POSITION: 3, ports.FLOW_VELOCITY: 2}
    assert outputs == {ports.POSITION_COMMANDED: 3, ports.POSITION_MEASURED: 3,
                       ports.VELOCITY_MEASURED: 3, ports.CURRENT_MEASURED: 3,
                       ports.THRUST_MEASURED: 1}
    assert system.num_input_ports() == 2 and system.num_output_ports() == 5


def test_realtime_run_tracks_a_constant_command():
    samples = []
    goal = np.array([0.2, -0.1, 0.3])
    with ServoBusEmulator(ids=(1, 2, 3), baud=FAST_BAUD) as emu:
        bus = start_bus(emu)
        try:
            builder = DiagramBuilder()
            hw = builder.AddSystem(HardwareTailInterface(bus, period_s=0.01, sample_listener=samples.append))
            source = builder.AddSystem(ConstantVectorSource(goal))
            builder.Connect(source.get_output_port(), hw.GetInputPort(ports.POSITION))
            diagram = builder.Build()
            simulator = MakeRealtimeSimulator(diagram)
            before_initialize = time.monotonic()  # Drake's real-time clock starts after this
            simulator.Initialize()
            simulator.AdvanceTo(1.0)
            context = hw.GetMyContextFromRoot(simulator.get_context())
            measured = hw.GetOutputPort(ports.POSITION_MEASURED).Eval(context)
            commanded = hw.GetOutputPort(ports.POSITION_COMMANDED).Eval(context)
            thrust = hw.GetOutputPort(ports.THRUST_MEASURED).Eval(context)
        finally:
            bus.close()
    assert len(samples) == 100  # t = 0, 0.01, …, 0.99 (the t = 1.0 update belongs to the next step)
    assert [s["t"] for s in samples[:3]] == pytest.approx([0.0, 0.01, 0.02])
    # Paced to the wall clock: never ahead of it (Drake's real-time pacing), and each
    # sample's lateness is exactly how far behind the first update it ran (however
    # loaded the machine).
    for s in samples:
        assert s["host_time"] >= before_initialize + s["t"]
        host_elapsed, sim_elapsed = s["host_time"] - samples[0]["host_time"], s["t"] - samples[0]["t"]
        assert s["lateness"] == pytest.approx(host_elapsed - sim_elapsed, abs=1e-9)
    np.testing.assert_allclose(commanded, np.round(goal / (2 * np.pi / 4096)) * 2 * np.pi / 4096)
    np.testing.assert_allclose(measured, goal, atol=np.deg2rad(1.0))
    np.testing.assert_array_equal(measured, samples[-1]["position"])
    assert np.isnan(thrust[0])  # no load cell


def test_same_non_cheat_ports_as_the_simulated_station():
    from fishdrake.scenario import Scenario
    from fishdrake.station import MakeTailStation
    station, _ = MakeTailStation(Scenario())
    with ServoBusEmulator(ids=(1, 2, 3), baud=FAST_BAUD) as emu:
        bus = start_bus(emu)
        try:
            hardware = HardwareTailInterface(bus, period_s=0.01)
        finally:
            bus.close()
    assert ports.non_cheat_ports(hardware) == ports.non_cheat_ports(station)
