"""The tail model, the station's ports, the swim diagram and its shipped scenarios."""

import pathlib
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant

from fishdrake import ports
from fishdrake.controllers import ServoPid
from fishdrake.kinematics import discretize
from fishdrake.scenario import Scenario, load_scenario, scenario_names
from fishdrake.servo import THESIS_GAINS
from fishdrake.simulate import run, window_mean
from fishdrake.species import SPECIES_NAMES, get_species
from fishdrake.station import MakeTailStation
from fishdrake.tail_model import TailDesign, default_urdf_path, make_tail_urdf
from fishdrake.trajectory_source import WaveTrajectorySource, wave_joint_table

REPO = pathlib.Path(__file__).resolve().parent.parent


def _load(urdf_text):
    plant = MultibodyPlant(0.0)
    Parser(plant).AddModelsFromString(urdf_text, "urdf")
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("tail_base"))
    plant.Finalize()
    return plant


def test_committed_urdf_is_the_generators_output():
    assert (REPO / "urdf" / "fish_tail.urdf").read_text() == make_tail_urdf(TailDesign())


def test_shipped_urdf_resolves_and_describes_the_built_tail():
    path = pathlib.Path(default_urdf_path())
    assert path.is_file()
    plant = MultibodyPlant(0.0)
    Parser(plant).AddModels(str(path))
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("tail_base"))
    plant.Finalize()
    assert plant.num_positions() == 3 and plant.num_actuators() == 3
    total = sum(plant.get_body(i).default_mass() for i in plant.GetBodyIndices(plant.GetModelInstanceByName("fish_tail")))
    assert total == pytest.approx(1.1876, abs=1e-9)  # Table 4.1
    for name, length in zip(("joint_2", "joint_3"), (0.10752, 0.07756)):
        joint = plant.GetJointByName(name)
        np.testing.assert_allclose(joint.frame_on_parent().GetFixedPoseInBodyFrame().translation(), [length, 0, 0])
    for actuator in (plant.get_joint_actuator(i) for i in plant.GetJointActuatorIndices()):
        assert actuator.effort_limit() == pytest.approx(4.1)
    joint = plant.GetJointByName("joint_1")
    assert joint.velocity_upper_limits()[0] == pytest.approx(46 * 2 * np.pi / 60, rel=1e-5)
    # The fin is 188.6 mm tall.
    fin = [v for v in ET.parse(path).getroot().iter("visual") if v.find("material").get("name") == "fin"]
    assert fin[0].find("geometry/box").get("size").split()[2] == "0.1886"


@pytest.mark.parametrize("lengths", [(0.25,), (0.1, 0.08), (0.06, 0.05, 0.05, 0.05, 0.04)])
def test_urdf_for_any_link_count(lengths):
    plant = _load(make_tail_urdf(TailDesign(link_lengths_m=lengths, fin_chord_m=0.03)))
    assert plant.num_positions() == len(lengths)
    with pytest.raises(ValueError, match="link 2"):
        TailDesign(link_lengths_m=(0.1, -0.1))


def _port_table(system):
    inputs = {system.get_input_port(i).get_name(): system.get_input_port(i).size()
              for i in range(system.num_input_ports())}
    outputs = {system.get_output_port(i).get_name(): system.get_output_port(i).size()
               for i in range(system.num_output_ports()) if system.get_output_port(i).get_data_type().name == "kVectorValued"}
    return inputs, outputs


def test_station_exports_the_port_contract():
    station, _ = MakeTailStation(load_scenario())
    inputs, outputs = ports.non_cheat_ports(station)
    assert inputs == {ports.POSITION: 3, ports.FLOW_VELOCITY: 2}
    assert outputs == {ports.POSITION_COMMANDED: 3, ports.POSITION_MEASURED: 3, ports.VELOCITY_MEASURED: 3,
                       ports.CURRENT_MEASURED: 3, ports.THRUST_MEASURED: 1}
    cheat = {station.get_output_port(i).get_name() for i in range(station.num_output_ports())} - set(outputs)
    assert cheat == {"sim.state", "sim.lighthill_thrust", "sim.tip_state", "sim.drag", "sim.drag_power",
                     "sim.pwm", "sim.body_poses", "sim.lateral_force", "sim.yaw_moment", "sim.hydrodynamics",
                     "sim.step_history"}
    cheat_inputs = {station.get_input_port(i).get_name() for i in range(station.num_input_ports())} - set(inputs)
    assert cheat_inputs == {"sim.yaw_rate"}
    assert station.GetOutputPort("sim.drag").size() == 3 * 4  # three link shells and the fin


def test_leaf_system_ports():
    source = WaveTrajectorySource(get_species("trevally").drive)
    assert _port_table(source) == ({}, {"desired_state": 6, "position": 3})
    pid = ServoPid(THESIS_GAINS)
    assert _port_table(pid) == ({"estimated_state": 6, "desired_state": 6}, {"control": 3, "pwm": 3, "current": 3})


def test_trajectory_source_follows_the_drive_and_ramps_in():
    drive = get_species("butterfish").drive
    source = WaveTrajectorySource(drive, ramp_s=1.0)
    context = source.CreateDefaultContext()
    for t in (1.0, 1.37, 4.2):
        context.SetTime(t)
        np.testing.assert_allclose(source.GetOutputPort("desired_state").Eval(context),
                                   np.concatenate([drive.positions(t), drive.velocities(t)]))
        np.testing.assert_allclose(source.GetOutputPort("position").Eval(context), drive.positions(t))
    context.SetTime(0.0)
    np.testing.assert_allclose(source.GetOutputPort("desired_state").Eval(context), 0.0, atol=1e-15)
    # During the ramp the velocity output is the derivative of the position output.
    eps = 1e-6
    values = []
    for t in (0.4 - eps, 0.4, 0.4 + eps):
        context.SetTime(t)
        values.append(source.GetOutputPort("desired_state").Eval(context).copy())
    np.testing.assert_allclose((values[2][:3] - values[0][:3]) / (2 * eps), values[1][3:], rtol=1e-6)


def test_wave_table_interpolates_the_discretization():
    species = get_species("trevally")
    lengths = (0.10752, 0.07756, 0.06746)
    table = wave_joint_table(species.wave, lengths, samples=200)
    t = np.array([0.0123, 0.5, 1.111, 2.9])  # off the sample grid, beyond one period too
    exact = discretize(species.wave, lengths, t)
    for ti, theta, theta_dot in zip(t, exact.theta, exact.theta_dot):
        np.testing.assert_allclose(table.positions(ti), theta, atol=1e-6)
        np.testing.assert_allclose(table.velocities(ti), theta_dot, atol=1e-3)


@pytest.mark.parametrize("name", scenario_names())
def test_every_shipped_scenario_runs(name):
    scenario = load_scenario(scenario_name=name, scenario_text="{duration_s: 0.0625, log_period_s: 0.005}")
    result = run(scenario, window_periods=0)  # Drake's 0.0625 s smoke run: no summary window
    assert np.all(np.isfinite(result.logs[ports.THRUST_MEASURED]))
    assert result.logs.time_s[-1] == pytest.approx(0.0625, abs=0.005)


def test_bad_scenarios_are_refused_before_building():
    with pytest.raises(ValueError, match="species = 'tuna'"):
        load_scenario(scenario_text="{species: tuna}")
    with pytest.raises(ValueError, match="coupling"):
        load_scenario(scenario_text="{coupling: towed}")
    with pytest.raises(ValueError, match="time_step_s"):
        load_scenario(scenario_text="{driver: !SimulatedTail {time_step_s: 0.05}}")
    with pytest.raises(ValueError, match="explicit servo loop; use ≤ 0.002 s"):
        load_scenario(scenario_text="{servo: {pd_in_plant: false}, driver: !SimulatedTail {time_step_s: 0.005}}")
    with pytest.raises(ValueError, match="p_gains has 2 values for 3 links"):
        load_scenario(scenario_text="{servo: {p_gains: [800, 800]}}")
    with pytest.raises(ValueError, match="duration_s"):
        load_scenario(scenario_text="{duration_s: -1}")


@pytest.fixture(scope="module")
def trevally_run():
    return run(load_scenario(scenario_name="trevally", scenario_text="{duration_s: 8.0}"))


def test_load_cell_mean_is_thrust_plus_drag(trevally_run):
    """Over whole periods the links' inertial reactions average out (the tail's momentum
    is periodic): the rig's mean forward force is the Lighthill thrust plus the forward
    (−x) component of the drag on the links and fin."""
    logs, summary = trevally_run.logs, trevally_run.summary
    t, (start, end) = logs.time_s, summary.window_s
    lighthill = window_mean(t, logs["sim.lighthill_thrust"][:, 0], start, end)
    # The summary's means come from the every-step log (simulate._means_from_every_step);
    # the 10 ms grid's differ from them by its aliasing alone.
    assert summary.mean_lighthill_thrust_n == pytest.approx(lighthill, rel=1e-4)
    drag_forward = -window_mean(t, logs["sim.drag"][:, 0::3].sum(axis=1), start, end)
    # No sign is asserted for the drag: with the fin's normal force the reactive term alone
    # (hydro.fin_normal_cd 0), what is left is the link shells' resistive drag, whose mean
    # over a travelling wave has a forward part (resistive thrust).
    assert summary.mean_thrust_n == pytest.approx(lighthill + drag_forward, rel=0.01)


def test_species_tracking_errors_are_bounded_and_reported(capsys):
    for name in SPECIES_NAMES:
        result = run(load_scenario(scenario_name=name, scenario_text="{duration_s: 6.0}"), window_periods=0)
        s = result.summary
        moving = np.isfinite(s.amplitude_error_percent)
        print(name, "amplitude error %", np.round(s.amplitude_error_percent, 2), "lag deg",
              np.round(s.phase_lag_deg, 1))
        assert moving.sum() == (1 if name == "boxfish" else 3)
        assert np.all(s.amplitude_error_percent[moving] < 10.0)
        assert np.all(s.phase_lag_deg[moving] > 0)  # a servo lags its command
        if name == "boxfish":  # the ostraciiform drive leaves joints 1 and 2 still
            assert np.all(np.abs(result.logs[ports.POSITION_MEASURED][:, :2]) < np.deg2rad(0.5))


@pytest.mark.parametrize("pd_in_plant", [True, False])
def test_steady_speed_converges_with_the_time_step(pd_in_plant):
    """Halving the default step (5 ms implicit servo; 1 ms for the explicit law) moves the
    steady speed by less than 1 %."""
    base = Scenario().driver.time_step_s if pd_in_plant else 1e-3
    speeds = []
    for dt in (base, base / 2):
        scenario = load_scenario(scenario_name="trevally", scenario_text=f"""{{
            duration_s: 8.0, servo: {{pd_in_plant: {str(pd_in_plant).lower()}}},
            driver: !SimulatedTail {{time_step_s: {dt}}}}}""")
        speeds.append(run(scenario).summary.steady_speed_m_s)
    assert speeds[1] == pytest.approx(speeds[0], rel=0.01)


def test_urdf_resolves_from_the_installed_package(tmp_path):
    """Run from outside the checkout (isolated mode, so the working tree is not on
    sys.path): the URDF comes from wherever fishdrake is installed — inside the package
    for a wheel — and Drake parses it."""
    import subprocess
    import sys

    code = ("import fishdrake, pathlib; from fishdrake.tail_model import default_urdf_path; "
            "from pydrake.multibody.parsing import Parser; from pydrake.multibody.plant import MultibodyPlant; "
            "p = default_urdf_path(); plant = MultibodyPlant(0.0); Parser(plant).AddModels(p); "
            "print(pathlib.Path(fishdrake.__file__).parent); print(p)")
    out = subprocess.run([sys.executable, "-I", "-c", code], cwd=tmp_path, capture_output=True, text=True,
                         check=True).stdout.split("\n")
    package_dir, urdf = pathlib.Path(out[0]), pathlib.Path(out[1])
    assert urdf.is_file() and urdf.read_text() == make_tail_urdf(TailDesign())
    if REPO not in package_dir.parents and package_dir.parent != REPO:  # a real (wheel) install
        assert package_dir in urdf.parents


def test_the_water_costs_one_python_call_per_plant_step():
    # The hot loop's contract (issue 8): every hydrodynamic load of a step, for the plant
    # and for every logged output, comes from one Python call into the force systems.
    import sys

    from pydrake.systems.analysis import ApplySimulatorConfig, Simulator

    import fishdrake.forces
    from fishdrake.simulate import simulator_config
    from fishdrake.station import MakeSwimDiagram

    scenario = load_scenario(scenario_name="trevally")
    swim = MakeSwimDiagram(scenario)
    simulator = Simulator(swim.diagram)
    ApplySimulatorConfig(simulator_config(scenario), simulator)
    simulator.Initialize()
    entries = []  # Python frames entered from C++ in forces.py: (time, function)

    def profile(frame, event, arg):
        here = fishdrake.forces.__file__
        caller = frame.f_back
        if event == "call" and frame.f_code.co_filename == here and (caller is None or caller.f_code.co_filename != here):
            entries.append(frame.f_code.co_name)

    steps = 200
    sys.setprofile(profile)
    try:
        simulator.AdvanceTo(steps * scenario.driver.time_step_s)
    finally:
        sys.setprofile(None)
    assert set(entries) == {"_calc_loads"}, f"other Python callbacks per step: {set(entries)}"
    assert steps <= len(entries) <= steps + 1  # one per step (and one at the first publish)


def test_a_scenario_drive_replaces_the_species_drive():
    # eq. (3) with the scenario's own amplitudes, phases, offsets and frequency
    from fishdrake.station import desired_trajectory

    text = ("{drive: {amplitudes_deg: [5, 10, 20], phases_deg: [0, 45, 90], frequency_hz: 0.8, "
            "offsets_deg: [0, 0, 2]}, amplitude_scale: 0.5}")
    trajectory = desired_trajectory(load_scenario(scenario_name="trevally", scenario_text=text))
    t = np.linspace(0.0, 2.5, 11)
    expected = np.deg2rad([0, 0, 2]) + 0.5 * np.deg2rad([5, 10, 20]) * np.sin(
        2 * np.pi * 0.8 * t[:, None] + np.deg2rad([0, 45, 90]))
    np.testing.assert_allclose(trajectory.positions(t), expected, rtol=0, atol=1e-15)
    assert trajectory.period_s == pytest.approx(1 / 0.8)
