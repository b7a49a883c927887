"""Lighthill thrust and link drag: pure functions and their Drake systems against
hand-derived expectations (thesis eq. 19–21, DESIGN.md's physics checks)."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.math import SpatialVelocity
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant

from fishdrake.forces import DragPanel, LighthillThrust, LinkDrag
from fishdrake.hydrodynamics import (fin_width_for_virtual_mass, lighthill_mean_thrust, lighthill_thrust,
                                     lighthill_thrust_scalar,
                                     planar_panel_drag, quadratic_drag, traveling_wave_mean_thrust,
                                     virtual_mass_per_length)
from fishdrake.tail_model import make_tail_urdf

RHO = 997.0


def traveling_wave_tip(A, k, omega, samples=4000, x=0.25):
    """∂h/∂t and ∂h/∂x at x of h = A cos(kx − ωt), uniformly over one period."""
    t = np.arange(samples) * (2 * np.pi / omega) / samples
    phase = k * x - omega * t
    return A * omega * np.sin(phase), -A * k * np.sin(phase)


def mean_thrust(A, k, omega, U, m, form="thesis"):
    h_t, h_x = traveling_wave_tip(A, k, omega)
    return np.mean(lighthill_thrust(h_t, h_x, U, m, form))


def test_virtual_mass_eq21():
    b = 0.1886
    assert virtual_mass_per_length(b, RHO, 1.0) == pytest.approx(np.pi * RHO * b**2 / 4)
    assert virtual_mass_per_length(b, RHO, 1.0) == pytest.approx(27.853, abs=1e-3)
    assert fin_width_for_virtual_mass(virtual_mass_per_length(0.07)) == pytest.approx(0.07)
    with pytest.raises(ValueError, match="fin_width_m"):
        virtual_mass_per_length(-0.1)


@pytest.mark.parametrize("U", [0.0, 0.05, 0.1, 0.2])
def test_thesis_thrust_matches_traveling_wave_formula(U):
    A, k, omega, m = 0.03, 2 * np.pi / 0.4, 2 * np.pi * 0.75, 5.0
    expected = m * A**2 / 4 * (omega**2 - U**2 * k**2)
    assert mean_thrust(A, k, omega, U, m) == pytest.approx(expected, rel=1e-9)
    assert traveling_wave_mean_thrust(m, A, omega, k, U) == pytest.approx(expected)


def test_thrust_zero_at_wave_speed_negative_above_it_and_scales():
    A, k, omega = 0.03, 2 * np.pi / 0.4, 2 * np.pi * 0.75
    m = virtual_mass_per_length(0.1)
    wave_speed = omega / k
    assert abs(mean_thrust(A, k, omega, wave_speed, m)) < 1e-12
    assert mean_thrust(A, k, omega, 1.2 * wave_speed, m) < 0
    assert mean_thrust(A, k, omega, 0.5 * wave_speed, m) > 0
    # ∝ A²
    assert mean_thrust(2 * A, k, omega, 0.1, m) == pytest.approx(4 * mean_thrust(A, k, omega, 0.1, m))
    # ∝ b² through m = πρb²β/4
    m2 = virtual_mass_per_length(0.2)
    assert mean_thrust(A, k, omega, 0.1, m2) == pytest.approx(4 * mean_thrust(A, k, omega, 0.1, m))


def test_full_w_form_zero_at_half_the_wave_speed_and_equal_when_tethered():
    A, k, omega, m = 0.03, 2 * np.pi / 0.4, 2 * np.pi * 0.75, 5.0
    V = omega / k
    # (m/2)(w² − U² h_x²), w = h_t + U h_x = A k (V − U) sin: mean (m A² k²/4) V (V − 2U)
    U = 0.3 * V
    assert mean_thrust(A, k, omega, U, m, "full_w") == pytest.approx(m * A**2 * k**2 / 4 * V * (V - 2 * U))
    assert abs(mean_thrust(A, k, omega, V / 2, m, "full_w")) < 1e-12
    assert mean_thrust(A, k, omega, 0.0, m, "full_w") == pytest.approx(mean_thrust(A, k, omega, 0.0, m))
    with pytest.raises(ValueError, match="thrust form"):
        lighthill_thrust(1.0, 0.0, 0.0, 1.0, form="lighthill1960")


@pytest.mark.parametrize("form", ["thesis", "full_w"])
def test_scalar_thrust_is_the_vector_formula(form):
    rng = np.random.default_rng(5)
    for h_t, h_x, U in rng.normal(size=(20, 3)):
        assert lighthill_thrust_scalar(h_t, h_x, U, 2.5, form) == pytest.approx(
            float(lighthill_thrust(h_t, h_x, U, 2.5, form)), rel=1e-14, abs=1e-15)


def test_semi_empirical_mean_thrust_of_a_sine():
    A, f, m = 0.04, 0.55, 2.0
    t = np.arange(1000) / 1000 / f
    v = A * 2 * np.pi * f * np.cos(2 * np.pi * f * t)
    assert lighthill_mean_thrust(v, m) == pytest.approx(m * A**2 * (2 * np.pi * f) ** 2 / 4)
    with pytest.raises(ValueError, match="tip_slope"):
        lighthill_mean_thrust(v, m, forward_speed=0.1)


def test_panel_drag_equals_pointwise_eq19_integrated():
    rng = np.random.default_rng(3)
    for _ in range(20):
        v, w, heading = rng.normal(size=2) * 0.3, rng.normal() * 4, rng.uniform(-np.pi, np.pi)
        s0, s1, Sn, Sa, cn, ca = 0.0, 0.08, 0.004, 0.012, 1.2, 0.05
        fx, fy, tau, power = planar_panel_drag(v, w, heading, s0, s1, Sn, Sa, cn, ca, RHO)
        M = 20000
        s = s0 + (np.arange(M) + 0.5) / M * (s1 - s0)
        e = np.array([np.cos(heading), np.sin(heading), 0.0])
        n = np.array([-np.sin(heading), np.cos(heading), 0.0])
        vel = np.array([v[0], v[1], 0.0]) + w * s[:, None] * n
        f = quadratic_drag(vel, np.tile(e, (M, 1)), Sn / M, Sa / M, cn, ca, RHO)
        np.testing.assert_allclose([fx, fy, tau, power],
                                   [f[:, 0].sum(), f[:, 1].sum(), np.sum(s * (f @ n)), np.sum(f * vel)],
                                   rtol=1e-6, atol=1e-12)


def test_drag_opposes_relative_velocity_and_never_does_positive_work():
    rng = np.random.default_rng(4)
    for _ in range(200):
        v, w, heading = rng.normal(size=2), rng.normal() * 5, rng.uniform(-np.pi, np.pi)
        fx, fy, tau, power = planar_panel_drag(v, w, heading, 0.02, 0.1, 0.005, 0.01, 1.2, 0.1, RHO)
        # The wrench's power on the rigid motion (F·v_o + τω) is the integrated power.
        assert fx * v[0] + fy * v[1] + tau * w == pytest.approx(power, rel=1e-9, abs=1e-15)
        assert power <= 0.0
    # A pure translation broadside (along the panel's normal): the force is antiparallel
    # to the velocity with eq. (19)'s magnitude ½ C ρ V² S; along the axis, likewise
    # with the axial coefficient and area.
    heading, speed = 0.7, 0.5
    normal = speed * np.array([-np.sin(heading), np.cos(heading)])
    fx, fy, tau, _ = planar_panel_drag(normal, 0.0, heading, 0.0, 0.1, 0.01, 0.002, 1.2, 0.3, RHO)
    np.testing.assert_allclose([fx, fy], -0.5 * 1.2 * RHO * speed * 0.01 * normal, rtol=1e-12)
    assert tau == pytest.approx(-0.5 * 1.2 * RHO * speed**2 * 0.01 * 0.05)  # centre of the span
    axial = speed * np.array([np.cos(heading), np.sin(heading)])
    fx, fy, tau, _ = planar_panel_drag(axial, 0.0, heading, 0.0, 0.1, 0.01, 0.002, 1.2, 0.3, RHO)
    np.testing.assert_allclose([fx, fy], -0.5 * 0.3 * RHO * speed * 0.002 * axial, rtol=1e-12)
    assert tau == pytest.approx(0.0, abs=1e-15)


def _tail_plant():
    plant = MultibodyPlant(1e-3)
    Parser(plant).AddModelsFromString(make_tail_urdf(), "urdf")
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("tail_base"))
    plant.Finalize()
    return plant


def _fix_body_inputs(system, plant, context, body_name, X_WB, V_WB):
    poses = [RigidTransform() for _ in range(plant.num_bodies())]
    velocities = [SpatialVelocity.Zero() for _ in range(plant.num_bodies())]
    index = int(plant.GetBodyByName(body_name).index())
    poses[index], velocities[index] = X_WB, V_WB
    system.GetInputPort("body_poses").FixValue(context, poses)
    system.GetInputPort("body_spatial_velocities").FixValue(context, velocities)


def test_lighthill_system_thrust_at_the_tip():
    plant = _tail_plant()
    m = 3.0
    system = LighthillThrust(plant, "link_3", [0.06746, 0, 0], m)
    context = system.CreateDefaultContext()
    gamma, omega = 0.3, 1.7
    X_WB = RigidTransform(RollPitchYaw(0, 0, gamma), [0.35, 0.02, 0])
    V_WB = SpatialVelocity(w=[0, 0, omega], v=[0.01, 0.2, 0])
    _fix_body_inputs(system, plant, context, "link_3", X_WB, V_WB)
    L = 0.06746
    tip_vy = 0.2 + omega * L * np.cos(gamma)
    expected = m / 2 * tip_vy**2  # tethered: U = 0
    assert system.GetOutputPort("thrust").Eval(context)[0] == pytest.approx(expected)
    tip = system.GetOutputPort("tip_state").Eval(context)
    np.testing.assert_allclose(tip, [0.35 + L * np.cos(gamma), 0.02 + L * np.sin(gamma),
                                     0.01 - omega * L * np.sin(gamma), tip_vy])
    (force,) = system.GetOutputPort("spatial_force").Eval(context)
    # The lateral part by hand: u, w the tip's tangential and normal velocity (U = 0).
    tip_vx = 0.01 - omega * L * np.sin(gamma)
    u = tip_vx * np.cos(gamma) + tip_vy * np.sin(gamma)
    w = -tip_vx * np.sin(gamma) + tip_vy * np.cos(gamma)
    lateral = m * (w * u * np.cos(gamma) - 0.5 * w**2 * np.sin(gamma))
    np.testing.assert_allclose(force.F_Bq_W.translational(), [-expected, lateral, 0])  # forward is −x
    np.testing.assert_allclose(force.p_BoBq_B, [L, 0, 0])
    thrust_only = LighthillThrust(plant, "link_3", [0.06746, 0, 0], m, lateral_force=False)
    thrust_context = thrust_only.CreateDefaultContext()
    _fix_body_inputs(thrust_only, plant, thrust_context, "link_3", X_WB, V_WB)
    (force,) = thrust_only.GetOutputPort("spatial_force").Eval(thrust_context)
    np.testing.assert_allclose(force.F_Bq_W.translational(), [-expected, 0, 0])
    # With oncoming flow U the U²(∂h/∂x)² term enters, ∂h/∂x = tan γ.
    system.GetInputPort("flow_velocity").FixValue(context, [0.1, 0.0])
    assert system.GetOutputPort("thrust").Eval(context)[0] == pytest.approx(
        m / 2 * (tip_vy**2 - 0.01 * np.tan(gamma) ** 2))
    # The virtual mass is a numeric parameter.
    system.set_virtual_mass(context, 2 * m)
    assert system.GetOutputPort("thrust").Eval(context)[0] == pytest.approx(
        m * (tip_vy**2 - 0.01 * np.tan(gamma) ** 2))


def test_link_drag_system_matches_panel_function_and_reports_power():
    plant = _tail_plant()
    panels = [DragPanel("link_2", 0.0, 0.07756, 0.0039, 0.013, 1.2, 0.01)]
    system = LinkDrag(plant, panels)
    assert [system.get_input_port(i).get_name() for i in range(3)] == [
        "body_poses", "body_spatial_velocities", "flow_velocity"]
    assert [system.get_output_port(i).get_name() for i in range(3)] == ["spatial_force", "drag", "power"]
    context = system.CreateDefaultContext()
    X_WB = RigidTransform(RollPitchYaw(0, 0, -0.4), [0.36, 0.0, 0])
    V_WB = SpatialVelocity(w=[0, 0, -2.0], v=[0.05, 0.1, 0])
    _fix_body_inputs(system, plant, context, "link_2", X_WB, V_WB)
    system.GetInputPort("flow_velocity").FixValue(context, [0.2, 0.0])
    expected = planar_panel_drag((0.05 - 0.2, 0.1), -2.0, -0.4, 0.0, 0.07756, 0.0039, 0.013, 1.2, 0.01)
    np.testing.assert_allclose(system.GetOutputPort("drag").Eval(context), expected[:3])
    assert system.GetOutputPort("power").Eval(context)[0] == pytest.approx(expected[3])
    assert expected[3] < 0
    (force,) = system.GetOutputPort("spatial_force").Eval(context)
    np.testing.assert_allclose(force.F_Bq_W.translational(), [expected[0], expected[1], 0])
    np.testing.assert_allclose(force.F_Bq_W.rotational(), [0, 0, expected[2]])


def test_large_amplitude_form_is_the_thesis_form_at_small_angles():
    """Lighthill 1971, T = m[w ẏ_e − ½ w² cos γ]: at γ → 0 it is eq. (20); at a finite
    angle it differs at O(γ²)."""
    from fishdrake.hydrodynamics import trailing_edge_thrust

    m, U = 0.7, 0.2
    rng = np.random.default_rng(11)
    for vx, vy in rng.normal(scale=0.3, size=(10, 2)):
        for gamma in (1e-4, 0.3):
            rel = (vx - U, vy)  # the tip's velocity through the water, flow U along +x
            large, _, w = trailing_edge_thrust(rel, gamma, U, m, "large_amplitude")
            small, _, _ = trailing_edge_thrust(rel, gamma, U, m, "thesis")
            assert w == pytest.approx(-(vx - U) * np.sin(gamma) + vy * np.cos(gamma))
            assert large == pytest.approx(m * (w * vy - 0.5 * w * w * np.cos(gamma)))
            if gamma < 1e-3:
                assert large == pytest.approx(small, rel=1e-3, abs=1e-6)
    # On a rigid tail (ẋ = 0) with no flow the two differ by the angle's cosines alone.
    large = trailing_edge_thrust((0.0, 0.4), 0.5, 0.0, m, "large_amplitude")[0]
    assert large == pytest.approx(m * 0.4**2 * (np.cos(0.5) - 0.5 * np.cos(0.5) ** 3))
    assert trailing_edge_thrust((0.0, 0.4), 0.5, 0.0, m, "thesis")[0] == pytest.approx(m / 2 * 0.4**2)


def test_eulerian_reading_is_the_rate_at_the_fixed_abscissa():
    """∂h/∂t at fixed x of the tail's line h(x, t) = y_e + tan γ (x − x_e), by finite
    differences, equals the Eulerian reading at the tip; the normal velocity w does not
    depend on the reading (the point slides along the tail)."""
    from fishdrake.hydrodynamics import trailing_edge_thrust

    def edge(t):  # a moving, turning trailing edge
        return 0.25 + 0.01 * np.sin(3 * t), 0.06 * np.sin(2 * t), 0.9 * np.sin(2 * t + 0.4)

    t0, dt = 0.7, 1e-6
    x0, y0, g0 = edge(t0)
    h = [edge(t)[1] + np.tan(edge(t)[2]) * (x0 - edge(t)[0]) for t in (t0 - dt, t0 + dt)]
    eulerian = (h[1] - h[0]) / (2 * dt)
    (xa, ya, _), (xb, yb, _) = edge(t0 - dt), edge(t0 + dt)
    xd, yd = (xb - xa) / (2 * dt), (yb - ya) / (2 * dt)
    m = 1.0
    _, read, w_e = trailing_edge_thrust((xd, yd), g0, 0.0, m, "thesis", "eulerian")
    _, material, w_m = trailing_edge_thrust((xd, yd), g0, 0.0, m, "thesis", "material")
    assert read == pytest.approx(eulerian, rel=1e-6)
    assert material == pytest.approx(yd)
    assert w_e == pytest.approx(w_m)
    with pytest.raises(ValueError, match="dh_dt reading"):
        trailing_edge_thrust((xd, yd), g0, 0.0, m, "thesis", "lagrangian")


@pytest.mark.parametrize("species,ratio", [("trevally", 2.16), ("butterfish", 4.20), ("boxfish", 1.063)])
def test_the_two_readings_of_dh_dt_on_table_5_1_drives(species, ratio):
    """The mean squares of ∂h/∂t read at the fixed abscissa and on the material tip, over
    a period of the ideal drive (the chain's tip computed here from the joint angles)."""
    from fishdrake.species import get_species
    from fishdrake.tail_design import DEFAULT_LINK_LENGTHS_M

    drive = get_species(species).drive
    f = float(np.atleast_1d(drive.frequency_hz)[0])
    t = np.arange(2000) / 2000 / f
    phase = 2 * np.pi * f * t[:, None] + np.asarray(drive.phases_rad)
    q = np.asarray(drive.amplitudes_rad) * np.sin(phase)
    v = np.asarray(drive.amplitudes_rad) * 2 * np.pi * f * np.cos(phase)
    heading, rate = np.cumsum(q, axis=1), np.cumsum(v, axis=1)
    L = np.asarray(DEFAULT_LINK_LENGTHS_M)
    xd = np.sum(-L * rate * np.sin(heading), axis=1)
    yd = np.sum(L * rate * np.cos(heading), axis=1)
    eulerian = yd - np.tan(heading[:, -1]) * xd
    assert np.mean(eulerian**2) / np.mean(yd**2) == pytest.approx(ratio, abs=0.01)


def test_reactive_force_is_one_vector_with_the_large_amplitude_thrust():
    """Lighthill's (1971) trailing-edge force F = m w u n̂ − ½ m w² τ̂: its −x part is the
    large-amplitude thrust m[w ẏ_e − ½ w² cos γ] (ẏ_e = u sin γ + w cos γ) exactly, its y
    part is ``reactive_lateral_force``; its power on the relative motion, ½ m w² u, is never
    positive for a trailing edge moving tail-first through the water (u ≤ 0: swimming)."""
    from fishdrake.hydrodynamics import large_amplitude_thrust, reactive_lateral_force, trailing_edge_force

    rng = np.random.default_rng(7)
    m = 0.8
    for _ in range(200):
        gamma = rng.uniform(-1.5, 1.5)
        vx, vy = rng.normal(size=2)
        c, s = np.cos(gamma), np.sin(gamma)
        u, w = vx * c + vy * s, -vx * s + vy * c
        force = m * w * u * np.array([-s, c]) - 0.5 * m * w**2 * np.array([c, s])
        thrust, lateral, dh_dt, w_out = trailing_edge_force((vx, vy), gamma, 0.0, m, "large_amplitude")
        assert thrust == pytest.approx(-force[0], rel=1e-12, abs=1e-15)
        assert thrust == pytest.approx(large_amplitude_thrust(w, vy, gamma, m), rel=1e-12, abs=1e-15)
        assert lateral == pytest.approx(force[1], rel=1e-12, abs=1e-15)
        assert lateral == pytest.approx(reactive_lateral_force(w, u, gamma, m), rel=1e-12, abs=1e-15)
        power = force @ np.array([vx, vy])
        assert power == pytest.approx(0.5 * m * w**2 * u, rel=1e-9, abs=1e-15)
        if u <= 0:
            assert power <= 1e-15


def test_reactive_lateral_force_of_a_symmetric_swimming_gait_has_zero_mean():
    """A trailing edge swimming at U with a symmetric heave-and-pitch motion: the lateral
    reactive force alternates and its period mean vanishes (to quadrature error), while
    the thrust's mean is positive (the wave outruns the body)."""
    from fishdrake.hydrodynamics import trailing_edge_force

    U, m, omega = 0.1, 0.5, 2 * np.pi * 0.75
    t = np.linspace(0.0, 2 * np.pi / omega, 400, endpoint=False)
    gamma = 0.5 * np.sin(omega * t - 0.6)
    heave_rate = 0.3 * np.cos(omega * t)
    samples = [trailing_edge_force((-U, vy), g, U, m, "large_amplitude")[:2] for vy, g in zip(heave_rate, gamma)]
    thrust, lateral = np.array(samples).T
    assert abs(lateral.mean()) < 1e-12 * np.abs(lateral).max() + 1e-15
    assert np.abs(lateral).max() > 0.1 * np.abs(thrust).max()
    assert thrust.mean() > 0
