"""The simulation core against its own step → 0 limit, and the periodic path against
the full run (issue: "Simulation core: converged at its default step")."""

import numpy as np
import pytest
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable

from fishdrake.forces import LighthillThrust, LinkDrag, TailHydrodynamics
from fishdrake.scenario import HydroConfig, load_scenario
from fishdrake.simulate import run
from fishdrake.station import drag_panels
from fishdrake.tail_model import TailDesign, link_name, make_tail_urdf

# The shipped species scenarios carry the virtual masses fitted to Table 5.1's mean thrusts (species.yaml).
SPECIES = ("trevally", "butterfish", "boxfish")

# Drives nobody tuned the step for: the trevally's at 1.3× amplitude (the caudal servo at its clamp) and 1.6×
# frequency, a 2-link tail whose caudal joint swings 45°, a 5-link tail of 50 mm links.
TWO_LINK = ("tail: {link_lengths_m: [0.13, 0.12]}, servo: {p_gains: [800, 3000], i_gains: [0, 0], d_gains: [0, 250]}, "
            "drive: {amplitudes_deg: [20, 45], phases_deg: [0, -30], frequency_hz: 0.75}")
FIVE_LINK = ("tail: {link_lengths_m: [0.05, 0.05, 0.05, 0.05, 0.05], fin_chord_m: 0.03}, "
             "servo: {p_gains: [800, 800, 800, 800, 3000], i_gains: [0, 0, 0, 0, 0], d_gains: [0, 0, 0, 0, 250]}, "
             "drive: {amplitudes_deg: [8, 10, 12, 15, 25], phases_deg: [0, -20, -40, -60, -80], frequency_hz: 0.75}")
CASES = {**{species: (species, "") for species in SPECIES},
         "trevally_amplitude_1.3": ("trevally", "amplitude_scale: 1.3"),
         "trevally_frequency_1.6": ("trevally", "frequency_hz: 1.2"),
         "two_link_45deg": ("trevally", TWO_LINK), "five_link": ("trevally", FIVE_LINK)}


def _summary(species, extra, time_step_s=None, duration_s=20.0):
    step = "" if time_step_s is None else f"driver: !SimulatedTail {{time_step_s: {time_step_s}, min_steps_per_period: 0}}, "
    scenario = load_scenario(scenario_name=species, scenario_text=f"{{duration_s: {duration_s}, {step}{extra}}}")
    # The 1.6× frequency case asks the caudal servo for more than its no-load speed (the CLI
    # refuses it): the step's convergence on a saturating drive is the point, so that check is lifted.
    return run(scenario, max_joint_speed_rad_s=np.inf).summary


@pytest.mark.parametrize("case", sorted(CASES))
def test_shipped_step_is_within_one_percent_of_the_step_to_zero_limit(case):
    """The shipped step (5 ms, shortened to a whole fraction of the period with ≥ 400 steps
    per period) against the limit extrapolated from two finer steps with the order they
    show: mean load-cell thrust and Lighthill mean within 1 %, phase lags within 0.05°,
    amplitude errors within 0.05 points. Where the load cell's mean is a near-cancellation
    (under a tenth of the Lighthill mean: with the fin's old bluff-plate drag the 1.6×
    frequency drive gave −1 mN between Lighthill's +198 mN and the drag), its error is judged
    against the Lighthill mean it is the difference of. The estimated order is printed."""
    species, extra = CASES[case]
    shipped = _summary(species, extra)
    h = shipped.time_step_s
    half, quarter, eighth = (_summary(species, extra, h / k) for k in (2, 4, 8))
    for name in ("mean_thrust_n", "mean_lighthill_thrust_n"):
        f2, f4, f8 = (getattr(s, name) for s in (half, quarter, eighth))
        order = np.log2(abs(f2 - f4) / max(abs(f4 - f8), 1e-15))
        limit = f8 + (f8 - f4) / (2 ** max(order, 1.0) - 1)
        scale = abs(limit)
        if name == "mean_thrust_n" and abs(limit) < 0.1 * abs(eighth.mean_lighthill_thrust_n):
            scale = abs(eighth.mean_lighthill_thrust_n)
        error = getattr(shipped, name) - limit
        print(f"{case} {name}: h = {h * 1e3:.3f} ms, error {100 * error / scale:+.3f} % of {scale * 1e3:.2f} mN, "
              f"order {order:.2f}")
        assert abs(error) <= 0.01 * scale, name
    moving = np.isfinite(shipped.phase_lag_deg)
    lag_limit = 2 * eighth.phase_lag_deg - quarter.phase_lag_deg
    np.testing.assert_allclose(shipped.phase_lag_deg[moving], lag_limit[moving], atol=0.05)
    amp_limit = 2 * eighth.amplitude_error_percent - quarter.amplitude_error_percent
    np.testing.assert_allclose(shipped.amplitude_error_percent[moving], amp_limit[moving], atol=0.05)


def test_the_servos_integral_term_is_second_order():
    """I = 1000 on every joint (the thesis's servos run I = 0): the shipped step within
    0.1 % of the step → 0 limit on the mean load cell and the Lighthill mean, lags within
    0.05°, amplitude errors within 0.05 points. With ∫e summed by the rectangle rule against
    the plant's post-step state it was −1.04 % off, first order."""
    extra = "servo: {i_gains: [1000, 1000, 1000]}"
    shipped = _summary("trevally", extra)
    h = shipped.time_step_s
    half, quarter, eighth = (_summary("trevally", extra, h / k) for k in (2, 4, 8))
    for name in ("mean_thrust_n", "mean_lighthill_thrust_n"):
        f2, f4, f8 = (getattr(s, name) for s in (half, quarter, eighth))
        order = np.log2(abs(f2 - f4) / max(abs(f4 - f8), 1e-15))
        limit = f8 + (f8 - f4) / (2 ** max(order, 1.0) - 1)
        error = getattr(shipped, name) / limit - 1
        print(f"I = 1000 {name}: h = {h * 1e3:.3f} ms, error {100 * error:+.3f} %, order {order:.2f}")
        assert abs(error) <= 1e-3, name
    lag_limit = 2 * eighth.phase_lag_deg - quarter.phase_lag_deg
    np.testing.assert_allclose(shipped.phase_lag_deg, lag_limit, atol=0.05)
    amp_limit = 2 * eighth.amplitude_error_percent - quarter.amplitude_error_percent
    np.testing.assert_allclose(shipped.amplitude_error_percent, amp_limit, atol=0.05)


def test_the_backward_euler_servo_was_not_converged():
    """The same check fails for the plain backward-Euler servo (goal for the step's end, its
    rate a backward difference, the back-EMF wholly implicit): at the trevally's drive its
    5 ms load-cell mean is > 3 % off the limit, so the test above can fail. Judged with the
    fin's eq. (19) flat-plate drag back on (fin_normal_cd 1.28, m 0.6670 kg/m fitted with
    it), where the measured mean is a small difference (Lighthill minus the drag) and a phase
    error shows tenfold; with the fin's normal force the reactive term alone (issue 18) the
    same scheme is 0.4 % off."""
    old = "servo_scheme: implicit, goal_rate: backward, min_steps_per_period: 0"

    def thrust(step):
        scenario = load_scenario(scenario_name="trevally", scenario_text=f"""{{duration_s: 8,
            hydro: {{fin_normal_cd: 1.28, virtual_mass_kg_m: 0.6670}},
            driver: !SimulatedTail {{time_step_s: {step}, {old}}}}}""")
        return run(scenario).summary.mean_thrust_n

    coarse, half, quarter = thrust(5e-3), thrust(2.5e-3), thrust(1.25e-3)
    assert abs(coarse / (2 * quarter - half) - 1) > 0.03


def test_periodic_path_equals_the_full_run():
    """Tethered, the tail's motion repeats once periodic: the periodic path's summary
    equals a full run's to 0.1 % (thrust mean, max, min, Lighthill mean, speed, tracking)."""
    scenario = load_scenario(scenario_name="trevally", scenario_text="{duration_s: 20}")
    periodic, full = run(scenario, path="periodic").summary, run(scenario, path="full").summary
    assert periodic.path == "periodic" and full.path == "full"
    assert periodic.tail_simulated_s < 0.5 * scenario.duration_s
    for name in ("mean_thrust_n", "max_thrust_n", "min_thrust_n", "mean_lighthill_thrust_n", "steady_speed_m_s"):
        assert getattr(periodic, name) == pytest.approx(getattr(full, name), rel=1e-3), name
    np.testing.assert_allclose(periodic.phase_lag_deg, full.phase_lag_deg, rtol=1e-3)
    np.testing.assert_allclose(periodic.tracking_error_percent, full.tracking_error_percent, rtol=1e-3)


def test_free_coupling_always_runs_in_full():
    scenario = load_scenario(scenario_name="trevally_free", scenario_text="{duration_s: 0.5}")
    assert run(scenario, window_periods=0).summary.path == "full"
    with pytest.raises(ValueError, match="periodic path needs a simulated, tethered tail"):
        run(scenario, path="periodic", window_periods=0)


def test_composed_hydrodynamics_equal_the_wing_shaped_systems_through_the_plant():
    """TailHydrodynamics' joint torques are Jᵀ·F of LinkDrag's and LighthillThrust's
    spatial forces (Jacobians from the MultibodyPlant), and its resultant their sum (the
    moment about the rig's origin, with the points placed by the plant)."""
    design, hydro = TailDesign(), HydroConfig()
    plant = MultibodyPlant(0.0)
    Parser(plant).AddModelsFromString(make_tail_urdf(design), "urdf")
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("tail_base"))
    plant.Finalize()
    context = plant.CreateDefaultContext()
    panels = drag_panels(design, hydro)
    names = [link_name(i) for i in range(design.num_links)]
    rng = np.random.default_rng(7)
    for form in ("thesis", "full_w"):
        q, v, flow = rng.uniform(-0.8, 0.8, 3), rng.uniform(-2, 2, 3), rng.uniform(-0.3, 0.3, 2)
        plant.SetPositions(context, q)
        plant.SetVelocities(context, v)
        poses = plant.get_body_poses_output_port().Eval(context)
        velocities = plant.get_body_spatial_velocities_output_port().Eval(context)
        tau, net = np.zeros(3), np.zeros(3)
        for system in (LinkDrag(plant, panels), LighthillThrust(plant, names[-1], [design.link_lengths_m[-1], 0, 0],
                                                                 0.741, form)):
            c = system.CreateDefaultContext()
            system.GetInputPort("body_poses").FixValue(c, poses)
            system.GetInputPort("body_spatial_velocities").FixValue(c, velocities)
            system.GetInputPort("flow_velocity").FixValue(c, flow)
            for force in system.GetOutputPort("spatial_force").Eval(c):
                J = plant.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kV,
                                                      plant.get_body(force.body_index).body_frame(), force.p_BoBq_B,
                                                      plant.world_frame(), plant.world_frame())
                tau += J.T @ force.F_Bq_W.get_coeffs()
                p_WBq = poses[int(force.body_index)].multiply(force.p_BoBq_B)
                f = force.F_Bq_W.translational()
                net += [f[0], f[1], force.F_Bq_W.rotational()[2] + p_WBq[0] * f[1] - p_WBq[1] * f[0]]
        composed = TailHydrodynamics(design.link_lengths_m, panels, [names.index(p.body_name) for p in panels],
                                     0.741, form)
        c = composed.CreateDefaultContext()
        composed.GetInputPort("state").FixValue(c, np.concatenate([q, v]))
        composed.GetInputPort("flow_velocity").FixValue(c, flow)
        np.testing.assert_allclose(composed.GetOutputPort("generalized_force").Eval(c), tau, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(composed.GetOutputPort("net_force").Eval(c), net, rtol=1e-10, atol=1e-12)


def test_composed_hydrodynamics_ports_and_velocity_extrapolation():
    design, hydro = TailDesign(), HydroConfig()
    panels = drag_panels(design, hydro)
    names = [link_name(i) for i in range(design.num_links)]
    system = TailHydrodynamics(design.link_lengths_m, panels, [names.index(p.body_name) for p in panels], 0.5)
    inputs = {system.get_input_port(i).get_name(): system.get_input_port(i).size()
              for i in range(system.num_input_ports())}
    outputs = {system.get_output_port(i).get_name(): system.get_output_port(i).size()
               for i in range(system.num_output_ports())}
    assert inputs == {"state": 6, "state_previous": 6, "flow_velocity": 2, "yaw_rate": 1}
    assert outputs == {"generalized_force": 3, "thrust": 1, "tip_state": 4, "drag": 12, "power": 1, "net_force": 3,
                       "loads": 24}
    # ``loads`` is every other output in one vector, at the offsets ``layout`` gives.
    c = system.CreateDefaultContext()
    system.GetInputPort("state").FixValue(c, np.array([0.1, -0.2, 0.3, 0.5, -1.0, 2.0]))
    loads = system.GetOutputPort("loads").Eval(c)
    for name, part in system.layout().items():
        np.testing.assert_array_equal(loads[part], system.GetOutputPort(name).Eval(c))
    # With the previous state connected, the loads see v + ½(v − v_prev).
    q, v, v_prev = np.array([0.1, -0.2, 0.3]), np.array([0.5, -1.0, 2.0]), np.array([0.3, -0.6, 1.0])
    c = system.CreateDefaultContext()
    system.GetInputPort("state").FixValue(c, np.concatenate([q, v]))
    system.GetInputPort("state_previous").FixValue(c, np.concatenate([q, v_prev]))
    reference = system.CreateDefaultContext()
    system.GetInputPort("state").FixValue(reference, np.concatenate([q, v + 0.5 * (v - v_prev)]))
    np.testing.assert_allclose(system.GetOutputPort("generalized_force").Eval(c),
                               system.GetOutputPort("generalized_force").Eval(reference))


def test_load_cell_from_the_momentum_equals_the_plants_weld_reaction():
    """Tethered runs derive the load cell after the run, R = dP/dt − F (momentum centred
    in time); a run that keeps the swim dynamics in the loop reads the plant's weld
    reaction (``RigLoadCell``). At 1 ms they agree to 1 % of the swing, and at the
    shipped 5 ms the derived peaks are within 0.5 % of a 1.25 ms run's."""
    from pydrake.systems.analysis import Simulator

    from fishdrake import ports
    from fishdrake.station import MakeSwimDiagram

    text = "{duration_s: 6, log_period_s: 0.002, driver: !SimulatedTail {time_step_s: 0.001}}"
    scenario = load_scenario(scenario_name="trevally", scenario_text=text)
    derived = run(scenario, path="full", window_periods=0).logs
    swim = MakeSwimDiagram(scenario, swim_in_loop=True)
    simulator = Simulator(swim.diagram)
    simulator.AdvanceTo(scenario.duration_s)
    log = swim.loggers[ports.THRUST_MEASURED].FindLog(simulator.get_context())
    t, weld = log.sample_times(), log.data()[0]
    late = (t > 3.0) & (t < 5.9)
    ours = np.interp(t[late], derived.time_s, derived[ports.THRUST_MEASURED][:, 0])
    swing = np.ptp(weld[late])
    assert np.max(np.abs(ours - weld[late])) < 0.01 * swing

    peaks = {}
    for step in (5e-3, 1.25e-3):
        s = run(load_scenario(scenario_name="trevally", scenario_text=f"""{{duration_s: 9,
            driver: !SimulatedTail {{time_step_s: {step}}}}}""")).summary
        peaks[step] = (s.max_thrust_n, s.min_thrust_n)
    for coarse, fine in zip(peaks[5e-3], peaks[1.25e-3]):
        assert coarse == pytest.approx(fine, rel=5e-3)


def test_chain_momentum_equals_the_plants():
    """``tail_model.linear_momentum`` against MultibodyPlant's spatial momentum, for any
    link count."""
    from fishdrake.tail_model import linear_momentum

    rng = np.random.default_rng(3)
    for lengths in ((0.25,), (0.12, 0.1), (0.06, 0.05, 0.05, 0.05, 0.04)):
        design = TailDesign(link_lengths_m=lengths, fin_chord_m=0.03)
        plant = MultibodyPlant(0.0)
        Parser(plant).AddModelsFromString(make_tail_urdf(design), "urdf")
        plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("tail_base"))
        plant.Finalize()
        context = plant.CreateDefaultContext()
        q, v = rng.uniform(-1, 1, len(lengths)), rng.uniform(-3, 3, len(lengths))
        plant.SetPositions(context, q)
        plant.SetVelocities(context, v)
        expected = plant.CalcSpatialMomentumInWorldAboutPoint(context, np.zeros(3)).translational()[:2]
        # The URDF carries masses and centres to 9 significant digits.
        np.testing.assert_allclose(linear_momentum(design, q, v), expected, rtol=1e-7)
        np.testing.assert_allclose(linear_momentum(design, q[None], v[None])[0], expected, rtol=1e-7)


@pytest.mark.parametrize("extra", ["frequency_hz: 1.2", TWO_LINK], ids=["frequency_1.6", "two_link_45deg"])
def test_periodic_path_settles_away_from_the_shipped_drives(extra):
    """At 1.2 Hz and on the saturating 2-link drive the periodic path once never declared
    periodicity (a 10 ms grid not commensurate with the period aliased the saturation's
    kinks into each period's figures) and silently ran all 60 s. With whole periods of
    steps it settles within a few periods, and equals the full run."""
    scenario = load_scenario(scenario_name="trevally", scenario_text=f"{{duration_s: 20, {extra}}}")
    # 1.2 Hz asks the caudal servo for more than its no-load speed (the CLI refuses it); the
    # saturating drive is the point here, so the speed check is lifted.
    periodic, full = (run(scenario, path=path, max_joint_speed_rad_s=np.inf).summary for path in ("periodic", "full"))
    assert periodic.periodic_settled == "yes" and not periodic.notes
    assert periodic.tail_simulated_s < scenario.ramp_s + 6 / (periodic.window_periods / (periodic.window_s[1] -
                                                                                          periodic.window_s[0]))
    swing = full.max_thrust_n - full.min_thrust_n
    assert abs(periodic.mean_thrust_n - full.mean_thrust_n) <= 1e-4 * swing
    assert periodic.mean_lighthill_thrust_n == pytest.approx(full.mean_lighthill_thrust_n, rel=1e-4)


def test_a_motion_that_does_not_settle_is_reported_and_run_in_full():
    scenario = load_scenario(scenario_name="trevally", scenario_text="{duration_s: 8}")
    summary = run(scenario, path="periodic", periodic_tolerance=0.0).summary
    assert summary.periodic_settled == "no"
    assert summary.tail_simulated_s == pytest.approx(scenario.duration_s)
    assert any("no periodic steady state within tolerance" in note and "ran in full" in note
               for note in summary.notes)
