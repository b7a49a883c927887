"""The builder switch: a HardwareTail driver puts the rig in the tail station's place of
the same swim diagram (through the real dynamixel_sdk, against the emulated bus)."""

import numpy as np
import pytest
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator, SimulatorConfig
from pydrake.systems.framework import LeafSystem

from fishdrake import ports
from fishdrake.hardware.interface import HardwareTailInterface
from fishdrake.hardware.rig import save_rig
from fishdrake.scenario import HardwareTail, load_scenario
from fishdrake.station import MakeSwimDiagram
from hw_support import FAST_BAUD, ServoBusEmulator, make_rig


def test_hardware_driver_swaps_the_rig_into_the_swim_diagram(tmp_path):
    with ServoBusEmulator(ids=(1, 2, 3), baud=FAST_BAUD) as emu:
        rig_file = tmp_path / "rig.yaml"
        save_rig(make_rig(emu.device_path), rig_file)
        scenario = load_scenario(scenario_name="trevally", scenario_text=f"""{{
            duration_s: 1.0, ramp_s: 0.2,
            driver: !HardwareTail {{rig_config: "{rig_file}", control_period_s: 0.01}}}}""")
        assert isinstance(scenario.driver, HardwareTail)
        swim = MakeSwimDiagram(scenario)
        try:
            assert isinstance(swim.station, HardwareTailInterface)
            # start-up ran (limits written); torque waits for the first control cycle
            assert [emu.table(i, "min_position_limit") for i in (1, 2, 3)] == [1366] * 3
            assert [emu.table(i, "torque_enable") for i in (1, 2, 3)] == [0, 0, 0]
            simulator = Simulator(swim.diagram)
            ApplySimulatorConfig(SimulatorConfig(integration_scheme="runge_kutta2", max_step_size=0.01,
                                                 use_error_control=False, target_realtime_rate=1.0), simulator)
            simulator.AdvanceTo(scenario.duration_s)
            context = simulator.get_context()
            commanded = swim.loggers[ports.POSITION_COMMANDED].FindLog(context).data()
            measured = swim.loggers[ports.POSITION_MEASURED].FindLog(context).data()
            speed = swim.loggers["swim_state"].FindLog(context).data()[3]
        finally:
            swim.close()
        assert [emu.table(i, "torque_enable") for i in (1, 2, 3)] == [0, 0, 0]  # close: torque off
    # The emulated servos followed the trevally's drive; with no load cell the thrust is
    # NaN and the swim estimate stays at rest instead of turning NaN.
    assert np.max(np.abs(commanded[2])) > np.deg2rad(10)
    assert np.max(np.abs(measured[2])) > np.deg2rad(5)
    assert np.all(speed == 0.0)


class _ContractOnly(LeafSystem):
    """Exports the station contract and nothing else (no ``sim.`` ports), like the rig."""

    def __init__(self, n=3):
        super().__init__()
        self.DeclareVectorInputPort(ports.POSITION, n)
        self.DeclareVectorInputPort(ports.FLOW_VELOCITY, 2)
        for name in ports.STATION_OUTPUTS:
            self.DeclareVectorOutputPort(name, 1 if name == ports.THRUST_MEASURED else n,
                                         lambda context, output: output.SetFromVector(np.zeros(output.size())))


def test_lighthill_thrust_source_needs_the_simulated_tail():
    scenario = load_scenario(scenario_text="{thrust_source: lighthill}")
    with pytest.raises(ValueError, match="thrust_source 'lighthill' needs the simulated tail"):
        MakeSwimDiagram(scenario, station=_ContractOnly())
    # With the load cell as the thrust source the same station builds.
    MakeSwimDiagram(load_scenario(), station=_ContractOnly())
