"""Free swimming (issue 18): the tail on a swimming forebody in the MultibodyPlant, the
water's loads on both from one evaluation per step, converged like the tethered core, and
the same loads as the tethered rig."""

import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from fishdrake.forces import SwimmingTailHydrodynamics, TailHydrodynamics
from fishdrake.scenario import load_scenario
from fishdrake.simulate import commensurate_scenario, run
from fishdrake.station import MakeSwimDiagram, drag_panels, swim_params_from, tail_design_from
from fishdrake.tail_design import TOTAL_MASS_KG
from fishdrake.tail_model import link_name


def _free(text=""):
    return load_scenario(scenario_name="trevally_free", scenario_text="{" + text + "}")


def _hydro_args(scenario):
    design = tail_design_from(scenario)
    panels = drag_panels(design, scenario.hydro)
    names = [link_name(i) for i in range(design.num_links)]
    return design, (design.link_lengths_m, panels, [names.index(p.body_name) for p in panels], 0.3)


@pytest.mark.parametrize("form,reading", [("thesis", "material"), ("large_amplitude", "eulerian")])
def test_swimming_loads_are_the_tethered_loads_in_the_body_flow(form, reading):
    """SwimmingTailHydrodynamics only changes where the flow and the turn rate come from:
    with the base joint's state its tail loads equal TailHydrodynamics' fed the flow past
    the tail's base (u, v − x_g r) and r, and its base force is the tail's resultant turned
    into W and moved to G plus the forebody's drag and damping (written out here)."""
    scenario = _free()
    _, args = _hydro_args(scenario)
    params = swim_params_from(scenario)
    swimming = SwimmingTailHydrodynamics(*args, params, 0.005, form=form, reading=reading)
    plain = TailHydrodynamics(*args, form=form, reading=reading)
    state = np.array([0.2, -0.3, 0.5, 0.4, -1.0, 2.0])
    psi, world_velocity, r = 0.2, np.array([0.15, -0.05]), 0.4
    rotation = np.array([[math.cos(psi), -math.sin(psi)], [math.sin(psi), math.cos(psi)]])
    u, v = rotation.T @ world_velocity
    contexts = []
    for system in (swimming, plain):
        context = system.CreateDefaultContext()
        system.GetInputPort("state").FixValue(context, state)
        contexts.append(context)
    swimming.GetInputPort("body_state").FixValue(contexts[0], [1.0, 2.0, psi, *world_velocity, r])
    x_g = params.center_of_mass_ahead_m
    plain.GetInputPort("flow_velocity").FixValue(contexts[1], [u, v - x_g * r])
    plain.GetInputPort("yaw_rate").FixValue(contexts[1], [r])
    loads = [s.GetOutputPort("loads").Eval(c) for s, c in zip((swimming, plain), contexts)]
    n = plain.layout()["net_force"].stop
    np.testing.assert_allclose(loads[0][:n], loads[1], rtol=1e-14, atol=1e-15)
    layout = swimming.layout()
    np.testing.assert_allclose(loads[0][layout["swim_state"]], [1.0, 2.0, psi, u, v, r], rtol=1e-14)
    fx, fy, mz = loads[1][plain.layout()["net_force"]]
    tail_w = -rotation @ [fx, fy]  # the rig's axes are the body's turned by π
    joint_1 = rotation @ [-x_g, 0.0]
    y_v, y_vv, n_r, n_rr = params.damping_coefficients
    excess = params.Y_am_kg - params.X_am_kg
    body = [-params.drag_factor * u * abs(u) - excess * v * r, -(y_v + y_vv * abs(v)) * v]
    expected = [*(tail_w + rotation @ body),
                mz + joint_1[0] * tail_w[1] - joint_1[1] * tail_w[0] + excess * u * v - (n_r + n_rr * abs(r)) * r]
    np.testing.assert_allclose(loads[0][layout["base_force"]], expected, rtol=1e-12)


@pytest.mark.parametrize("kernel", ["compiled", "python"])
def test_one_load_evaluation_per_step(monkeypatch, kernel):
    """The water's loads on the tail and on the body come from one evaluation per plant
    step, compiled or in Python."""
    import types

    import fishdrake.forces as forces

    calls = []
    if kernel == "python":
        original = forces.tail_loads
        monkeypatch.setattr(forces, "tail_loads", lambda *a, **k: calls.append(1) or original(*a, **k))
    else:
        module = forces.loads_kernel_module()
        counted = types.SimpleNamespace(**{name: getattr(module, name) for name in dir(module)})
        # the diagram's hot path: the kernel on the step history's output
        counted.swimming_loads_from_history = lambda *a: calls.append(1) or module.swimming_loads_from_history(*a)
        monkeypatch.setattr(forces, "loads_kernel_module", lambda: counted)
    scenario = _free("duration_s: 2.0, hydro: {loads_kernel: %s}" % kernel)
    result = run(scenario, window_periods=0)
    steps = round(scenario.duration_s / result.summary.time_step_s)  # the step that ran
    assert steps <= len(calls) <= steps + 2
    assert np.all(np.isfinite(result.logs["swim_state"]))


def _coast(lateral):
    """The trevally free swimmer with the tail held straight and no water on it, started
    at 0.3 m/s: only eq. (28)'s drag on the body acts."""
    return _free("duration_s: 6.0, amplitude_scale: 0.0, swim: {initial_speed_m_s: 0.3, lateral_dynamics: %s}, "
                 "hydro: {enable_thrust: false, enable_drag: false}" % str(lateral).lower())


@pytest.mark.parametrize("lateral", [False, True])
def test_a_coasting_swimmer_carries_its_tail(lateral):
    """Closed form: (m_b − X_am + m_tail) u̇ = −k u|u| gives u(t) = U₀ / (1 + k U₀ t / M), with
    the tail's whole mass (Table 4.1's 1.1876 kg: its links and base in the URDF) carried
    by the body. Within 0.1 % (the plant's step against the closed form), on a straight
    course."""
    scenario = _coast(lateral)
    params = swim_params_from(scenario)
    result = run(scenario, window_periods=0)
    t, swim = result.logs.time_s, result.logs["swim_state"]
    mass = params.surge_mass + TOTAL_MASS_KG
    expected = 0.3 / (1 + params.drag_factor * 0.3 * t / mass)
    np.testing.assert_allclose(swim[:, 3], expected, rtol=1e-3)
    np.testing.assert_allclose(swim[:, [1, 2, 4, 5]], 0.0, atol=1e-9)
    carried_not = 0.3 / (1 + params.drag_factor * 0.3 * t[-1] / params.surge_mass)
    assert abs(swim[-1, 3] - carried_not) > 20 * 1e-3 * swim[-1, 3]  # the test tells the two apart


def _centre_of_mass_run(steps_per_period):
    """(largest drift of the whole swimmer's centre of mass [m], peak-to-peak travel of the
    forebody (x, y) [m]) over 3 s of the trevally's drive with no water loads."""
    scenario = commensurate_scenario(_free(
        f"duration_s: 3.0, driver: !SimulatedTail {{min_steps_per_period: {steps_per_period}}}, "
        "swim: {drag_coefficient: 1.0e-12, lateral_dynamics: true, cross_flow_cd: 0.0, Y_am_kg: -0.0621}, "
        "hydro: {enable_thrust: false, enable_drag: false}"))
    swim = MakeSwimDiagram(scenario)
    simulator = Simulator(swim.diagram)
    simulator.Initialize()
    plant = swim.station_parts.plant
    context = plant.GetMyContextFromRoot(simulator.get_context())
    start = plant.CalcCenterOfMassPositionInWorld(context)
    body = plant.GetBodyByName("forebody")
    forebody, drift = [], 0.0
    for k in range(60):
        simulator.AdvanceTo((k + 1) * scenario.duration_s / 60)
        forebody.append(plant.EvalBodyPoseInWorld(context, body).translation()[:2])
        drift = max(drift, np.abs(plant.CalcCenterOfMassPositionInWorld(context)[:2] - start[:2]).max())
    return drift, np.ptp(np.array(forebody), axis=0)


def test_the_tail_moves_the_body_but_not_the_swimmers_centre_of_mass():
    """Momentum: with no water loads (the body's drag made negligible, its added mass
    isotropic so that the rigid forebody carries all of it), the servos' torques are
    internal, so the whole swimmer's centre of mass stays where it started, up to the
    discrete step's first-order error (it halves with the step; under 1 mm in 3 s at the
    default 400 steps per period), while the tail's swing pushes the forebody to and fro
    by millimetres (the recoil)."""
    drift, recoil = _centre_of_mass_run(400)
    finer, _ = _centre_of_mass_run(800)
    assert drift < 1e-3
    assert finer == pytest.approx(drift / 2, rel=0.15)
    assert recoil.min() > 3 * drift and recoil.max() > 3e-3


@pytest.mark.parametrize("drive", ["swim: {initial_speed_m_s: 0.1}",
                                   "amplitude_scale: 1.3, swim: {initial_speed_m_s: 0.1}",
                                   "swim: {initial_speed_m_s: 0.04, lateral_dynamics: true}"])
def test_free_mean_speed_is_converged_at_the_shipped_step(drive):
    """The shipped step (T/200) against the step → 0 limit extrapolated from T/400 and
    T/800 (first order: L ≈ 2·U(h/4) − U(h/2)): the mean speed of the last period within
    1 %, for the shipped drive, for the one scaled ×1.3, which drives the servos into their
    clamp and the fin past 90°, and with sway and yaw free (the body's velocity extrapolated
    to its position's instant: first order it was 1.3 % off at 5 ms). Started near cruise
    so 20 s is enough for every step to settle alike."""
    shipped = commensurate_scenario(_free(f"duration_s: 20.0, {drive}")).driver.time_step_s
    assert shipped == pytest.approx(1 / 0.75 / 200)  # the shipped floor of 200 steps per period
    speeds = {}
    for step in (shipped, shipped / 2, shipped / 4):  # exactly these steps, whatever the floor
        scenario = _free(f"duration_s: 20.0, {drive}, "
                         f"driver: !SimulatedTail {{time_step_s: {step!r}, commensurate_step: false}}")
        speeds[step] = run(scenario).summary.steady_speed_m_s
    limit = 2 * speeds[shipped / 4] - speeds[shipped / 2]
    assert speeds[shipped] == pytest.approx(limit, rel=0.01)


def test_a_larger_drive_swims_faster_but_less_than_in_proportion():
    """The shipped free model (Lighthill's large-amplitude form) at the drive ×1.3: the fin
    passes 90° and the servos clamp, and the swimmer goes faster than at ×1.0 but by less
    than 30 % (thrust ∝ amplitude² against drag ∝ U² would give exactly 30 % with no clamp
    and no drag of the links). The thesis's eq. (20) at the same drive is flagged: its
    slope term tan²γ diverges there (it once drove this swimmer backwards at 3 m/s)."""
    base, large = (run(_free(f"duration_s: 30.0, amplitude_scale: {scale}")).summary for scale in (1.0, 1.3))
    assert base.steady_speed_m_s < large.steady_speed_m_s < 1.3 * base.steady_speed_m_s
    assert not large.notes
    thesis = run(_free("duration_s: 3.0, amplitude_scale: 1.3, hydro: {thrust_form: thesis, virtual_mass_kg_m: 0.2335}"), window_periods=0)
    assert any("tan γ" in note and "large_amplitude" in note for note in thesis.summary.notes)


def _heading_run(offset_deg):
    drive = ("drive: {amplitudes_deg: [17.6, 17, 39], phases_deg: [-23, -35, -30], frequency_hz: 0.75, "
             f"offsets_deg: [{offset_deg}, 0, 0]}}")
    result = run(_free(f"duration_s: 60, swim: {{lateral_dynamics: true}}, {drive}"))
    return result.logs.time_s, result.logs["swim_state"]


def test_a_symmetric_drive_holds_its_heading_and_an_offset_drive_turns():
    """Sway and yaw on: over 60 s the symmetric drive keeps the trevally on course (its
    heading swings with the tail's recoil, within ±0.3 rad, about a mean within 0.01 rad of
    the start over the last 7 whole periods (a window of whole periods: over a fraction of
    one the swing itself would bias the mean); it ends within 5 cm of its line after more
    than a metre),
    while joint 1 offset by ±5° turns it onto a new course (measured ∓0.24 rad) — the
    mirror images of each other, as the planar physics is."""
    t, swim = _heading_run(0)
    whole_periods = t > t[-1] - 7 / 0.75 - 1e-9
    assert np.abs(swim[:, 2]).max() < 0.3
    assert abs(swim[whole_periods, 2].mean()) < 0.01
    assert abs(swim[-1, 1]) < 0.05 and swim[-1, 0] > 1.0
    courses = {}
    for offset in (5, -5):
        t, swim = _heading_run(offset)
        courses[offset] = swim[t > t[-1] - 7 / 0.75 - 1e-9, 2].mean()
    assert abs(courses[5]) > 0.2
    assert courses[-5] == pytest.approx(-courses[5], rel=0.05)


def test_the_tails_momentum_on_a_moving_base_is_the_plants():
    """``tail_model.moving_base_momentum`` (the whole tail, its base included, with joint 1
    moving and the rig turning) against MultibodyPlant's spatial momentum of the tail's
    bodies, in the rig's axes (the body's turned by π), for random planar states."""
    from fishdrake.station import MakeTailStation
    from fishdrake.simulate import _swimmer_base_motion
    from fishdrake.tail_model import moving_base_momentum

    scenario = commensurate_scenario(_free("swim: {lateral_dynamics: true}"))
    station, parts = MakeTailStation(scenario)
    plant, design = parts.plant, tail_design_from(scenario)
    tail = plant.GetBodyByName("tail_base").model_instance()
    context = plant.CreateDefaultContext()
    rng = np.random.default_rng(11)
    for _ in range(10):
        base = np.concatenate([rng.uniform(-1, 1, 2), rng.uniform(-np.pi, np.pi, 1), rng.uniform(-0.5, 0.5, 2),
                               rng.uniform(-2, 2, 1)])
        q, v = rng.uniform(-1, 1, 3), rng.uniform(-3, 3, 3)
        plant.SetPositionsAndVelocities(context, parts.swimmer, base)
        plant.SetPositionsAndVelocities(context, tail, np.concatenate([q, v]))
        world = plant.CalcSpatialMomentumInWorldAboutPoint(context, [tail], np.zeros(3)).translational()[:2]
        psi = base[2] + np.pi  # the rig's axes in W
        expected = [np.cos(psi) * world[0] + np.sin(psi) * world[1], -np.sin(psi) * world[0] + np.cos(psi) * world[1]]
        # One sample of the base's motion: the same state at both ends of a "step".
        velocity, rate = _swimmer_base_motion(np.vstack([base, base]), scenario)
        np.testing.assert_allclose(moving_base_momentum(design, q, v, velocity[0], rate[0]), expected,
                                   rtol=1e-7, atol=1e-9)


def _weld_reaction_runs(step_s):
    """(time, the load cell derived from the every-step log, the plant's own weld reaction
    through ``RigLoadCell``) over 3 s of the trevally free in sway and yaw at ``step_s``."""
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import LogVectorOutput, TrajectorySource

    from fishdrake import ports
    from fishdrake.simulate import RunLogs, signals_from_raw
    from fishdrake.station import MakeTailStation, command_lead_s, drive_trajectory

    scenario = _free("duration_s: 3.0, swim: {initial_speed_m_s: 0.08, lateral_dynamics: true}, "
                     f"driver: !SimulatedTail {{time_step_s: {step_s}, commensurate_step: false}}")
    station, parts = MakeTailStation(scenario)
    builder = DiagramBuilder()
    tail = builder.AddSystem(station)
    source = builder.AddSystem(TrajectorySource(drive_trajectory(scenario, command_lead_s(scenario), 4.0)))
    builder.Connect(source.get_output_port(), tail.GetInputPort(ports.POSITION))
    names = (ports.POSITION_COMMANDED, "sim.state", "sim.hydrodynamics", "sim.swimmer_state", ports.THRUST_MEASURED)
    loggers = {name: LogVectorOutput(tail.GetOutputPort(name), builder, step_s) for name in names}
    diagram = builder.Build()
    simulator = Simulator(diagram)
    plant_context = parts.plant.GetMyMutableContextFromRoot(simulator.get_mutable_context())
    parts.plant.SetVelocities(plant_context, parts.swimmer, [0.08, 0.0, 0.0])
    parts.hydrodynamics.start_body_history(simulator.get_mutable_context(),
                                           parts.plant.GetPositionsAndVelocities(plant_context, parts.swimmer))
    simulator.AdvanceTo(scenario.duration_s)
    context = simulator.get_context()
    logs = {name: logger.FindLog(context) for name, logger in loggers.items()}
    raw = RunLogs(logs["sim.state"].sample_times(), {name: log.data().T for name, log in logs.items()})
    derived = signals_from_raw(scenario, raw, parts.hydrodynamics.layout())
    return derived.time_s, derived[ports.THRUST_MEASURED][:, 0], raw[ports.THRUST_MEASURED][1:-1, 0]


def test_the_free_load_cell_derived_from_the_momentum_is_the_plants_weld_reaction():
    """The every-step log's load cell (the tail's momentum on the moving, turning base,
    differenced across each step) against the plant's own weld reaction (``RigLoadCell``)
    on the swimmer free in sway and yaw: the plant's reaction is first order in the step,
    the derived one second, so they meet as the step shrinks — within 2 % of the swing at
    2 ms, and the gap at least halves at 1 ms."""
    gaps = {}
    for step in (2e-3, 1e-3):
        t, derived, plant = _weld_reaction_runs(step)
        late = t > 1.0
        gaps[step] = np.sqrt(np.mean((derived[late] - plant[late]) ** 2)) / np.ptp(plant[late])
    assert gaps[2e-3] < 0.02
    assert gaps[1e-3] < 0.6 * gaps[2e-3]


def test_a_settled_free_swimmers_mean_load_cell_is_its_body_drag():
    """Settled, the forebody's momentum repeats each period, so the load cell's mean (the
    tail's push on the body) is eq. (28)'s drag on it, ½ρC_D S_A·mean(u|u|) over the same
    window — an invariant the derived load cell must meet (within 1 %: the speed still
    creeps by a few 1e-5 m/s per period at 60 s)."""
    from fishdrake.simulate import window_mean

    scenario = _free()
    result = run(scenario)
    summary, logs = result.summary, result.logs
    u = logs["swim_state"][:, 3]
    drag = swim_params_from(scenario).drag_factor * window_mean(logs.time_s, u * np.abs(u), *summary.window_s)
    assert summary.mean_thrust_n == pytest.approx(drag, rel=0.01)
