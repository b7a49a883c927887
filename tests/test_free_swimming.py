"""Free swimming (issue 18): the swim state advanced at the plant's step from one
evaluation of the water's loads, converged like the tethered core, and the same loads as
the tethered rig."""

import numpy as np
import pytest

from fishdrake import ports
from fishdrake.forces import SwimmingTailHydrodynamics, TailHydrodynamics
from fishdrake.scenario import load_scenario
from fishdrake.simulate import run, window_mean
from fishdrake.station import drag_panels, link_inertials, swim_params_from, tail_design_from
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
    with its swim state (u, v, r) its loads equal TailHydrodynamics' fed the flow past the
    tail's base (u, v − x_g r) and r; its body force is the water's resultant minus the
    momentum's rate over the step."""
    scenario = _free()
    design, args = _hydro_args(scenario)
    params = swim_params_from(scenario)
    swimming = SwimmingTailHydrodynamics(*args, params, 0.005, link_inertials(design), form=form, reading=reading,
                                         initial_state=[0.0, 0.0, 0.2, 0.15, 0.03, 0.4])
    plain = TailHydrodynamics(*args, form=form, reading=reading)
    state = np.array([0.2, -0.3, 0.5, 0.4, -1.0, 2.0])
    contexts = []
    for system in (swimming, plain):
        context = system.CreateDefaultContext()
        system.GetInputPort("state").FixValue(context, state)
        contexts.append(context)
    plain.GetInputPort("flow_velocity").FixValue(contexts[1], [0.15, 0.03 - params.center_of_mass_ahead_m * 0.4])
    plain.GetInputPort("yaw_rate").FixValue(contexts[1], [0.4])
    loads = [s.GetOutputPort("loads").Eval(c) for s, c in zip((swimming, plain), contexts)]
    n = plain.layout()["net_force"].stop
    np.testing.assert_allclose(loads[0][:n], loads[1], rtol=1e-14, atol=1e-15)
    layout = swimming.layout()
    net, momentum = loads[0][layout["net_force"]], loads[0][layout["momentum"]]
    # The momentum state starts at zero (the tail at rest): the step's rate is Π/h.
    np.testing.assert_allclose(loads[0][layout["body_force"]],
                               [momentum[0] / 0.005 - net[0], momentum[1] / 0.005 - net[1],
                                net[2] - momentum[2] / 0.005], rtol=1e-12)


def test_one_load_evaluation_per_step(monkeypatch):
    """The swim state is discrete at the plant's step: the loads are evaluated once per
    step (a continuous swim state made the integrator evaluate them at every stage)."""
    import fishdrake.forces as forces

    calls = []
    original = forces.tail_loads
    monkeypatch.setattr(forces, "tail_loads", lambda *a, **k: calls.append(1) or original(*a, **k))
    scenario = _free("duration_s: 2.0")
    result = run(scenario)
    steps = round(scenario.duration_s / result.summary.time_step_s)  # the step that ran
    assert steps <= len(calls) <= steps + 2
    assert np.all(np.isfinite(result.logs["swim_state"]))


def test_free_body_force_is_the_load_cells_reading_over_whole_periods():
    """One force model for the rig and the free body: over whole periods the body's surge
    force (the water's resultant minus the tail's momentum rate) and the rig's load cell
    (the plant's weld reaction less the joint-torque loads) have the same mean."""
    result = run(_free("duration_s: 10.0, swim: {initial_speed_m_s: 0.1}"))
    t, (start, end) = result.logs.time_s, result.summary.window_s
    body = window_mean(t, result.logs["sim.body_force"][:, 0], start, end)
    cell = window_mean(t, result.logs[ports.THRUST_MEASURED][:, 0], start, end)
    swing = np.ptp(result.logs[ports.THRUST_MEASURED][:, 0])
    assert body == pytest.approx(cell, abs=2e-3 * swing)


def test_free_mean_speed_is_converged_at_the_default_step():
    """The 5 ms step against the step → 0 limit extrapolated from 2.5 and 1.25 ms (first
    order: L ≈ 2·U(h/4) − U(h/2)): the mean speed of the last period within 1 %. Started
    near its cruise so 20 s is enough for every step to settle alike."""
    speeds = {}
    for step in (5e-3, 2.5e-3, 1.25e-3):  # exactly these steps (not shortened to a fraction of the period)
        scenario = _free(f"duration_s: 20.0, swim: {{initial_speed_m_s: 0.1}}, "
                         f"driver: !SimulatedTail {{time_step_s: {step}, commensurate_step: false}}")
        speeds[step] = run(scenario).summary.steady_speed_m_s
    limit = 2 * speeds[1.25e-3] - speeds[2.5e-3]
    assert speeds[5e-3] == pytest.approx(limit, rel=0.01)


def _heading_run(offset_deg):
    drive = ("drive: {amplitudes_deg: [17.6, 17, 39], phases_deg: [-23, -35, -30], frequency_hz: 0.75, "
             f"offsets_deg: [{offset_deg}, 0, 0]}}")
    result = run(_free(f"duration_s: 60, swim: {{lateral_dynamics: true}}, {drive}"))
    return result.logs.time_s, result.logs["swim_state"][:, 2]


def test_a_symmetric_drive_holds_its_heading_and_an_offset_drive_turns():
    """Sway and yaw on (eq. 23–24 with the documented damping): over 60 s the trevally's
    symmetric drive keeps its heading within ±0.9 rad of the start (the body's recoil swings
    it ±0.8 rad within a beat, Table 3.4's body being light against its 1.1 kg tail; its
    mean over the last 10 s stays within 0.2 rad), while the same drive with joint 1
    offset by 5° turns the body through more than a whole turn."""
    t, heading = _heading_run(0)
    assert np.abs(heading).max() < 0.9
    assert abs(heading[t > 50].mean()) < 0.2
    t, heading = _heading_run(5)
    assert abs(heading[-1]) > 2 * np.pi
