"""The link study's closed-form planar tail against Drake's MultibodyPlant
(``study.TailLoads``: CalcInverseDynamics of the URDF plant with the loads applied as
external forces), against the scalar hydrodynamics it vectorizes, and its forward-mode
derivatives against central finite differences."""

import numpy as np
import pytest

from fishdrake.hydrodynamics import planar_panel_drag
from fishdrake.planar_dynamics import (Dual, PlanarTailParams, chain_inverse_dynamics, harmonic_motion,
                                       link_mass_properties, panel_drag)
from fishdrake.scenario import HydroConfig
from fishdrake.study import PlanarTail, TailLoads
from fishdrake.tail_model import TailDesign

# Lengths with five significant digits: the URDF prints joint origins to six.
LENGTHS = {1: [0.2], 3: [0.1075, 0.0776, 0.0675], 5: [0.0465, 0.0612, 0.0465, 0.0473, 0.0515]}
HYDROS = {"drag and thrust": HydroConfig(), "no drag": HydroConfig(enable_drag=False),
          "no thrust": HydroConfig(enable_thrust=False)}


def _states(n, samples=9, seed=1):
    rng = np.random.default_rng(seed + n)
    return (rng.uniform(-0.7, 0.7, (samples, n)), rng.uniform(-4.0, 4.0, (samples, n)),
            rng.uniform(-30.0, 30.0, (samples, n)))


@pytest.mark.parametrize("hydro", HYDROS.values(), ids=HYDROS.keys())
@pytest.mark.parametrize("n", sorted(LENGTHS))
def test_torques_match_multibody_plant_inverse_dynamics(n, hydro):
    q, v, vdot = _states(n)
    plant = TailLoads(LENGTHS[n], hydro, virtual_mass_kg_m=5.0)
    planar = PlanarTail(LENGTHS[n], hydro, virtual_mass_kg_m=5.0)
    tau, tip_v, thrust = plant.joint_torques(q, v, vdot)
    tau_p, tip_v_p, thrust_p = planar.joint_torques(q, v, vdot)
    # The URDF carries the inertias to 9 significant digits: agreement to ~1e-8 of the largest torque.
    assert np.max(np.abs(tau_p - tau)) <= 1e-8 * np.max(np.abs(tau))
    assert np.allclose(tip_v_p, tip_v, rtol=1e-12, atol=1e-14)
    assert np.allclose(thrust_p, thrust, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("n", [1, 3, 5])
def test_link_mass_properties_match_the_design(n):
    design = TailDesign(link_lengths_m=tuple(LENGTHS[n]))
    params = PlanarTailParams.from_design(design, HydroConfig(), 0.0)
    mass, first, inertia = link_mass_properties(np.asarray(LENGTHS[n]), params)
    for i in range(n):
        m, com, i_cm = design.link_inertial(i)
        assert mass[i] == pytest.approx(m, rel=1e-13)
        assert first[i] == pytest.approx(m * com[0], rel=1e-13)
        assert inertia[i] == pytest.approx(i_cm[2, 2] + m * (com[0] ** 2 + com[1] ** 2), rel=1e-12)


def test_vectorized_panel_drag_equals_the_scalar_closed_form():
    rng = np.random.default_rng(7)
    k = 200
    vx, vy = rng.uniform(-1, 1, k), rng.uniform(-1, 1, k)
    omega = rng.uniform(-6, 6, k)
    heading = rng.uniform(-1.2, 1.2, k)
    start, end = rng.uniform(0.0, 0.05, k), rng.uniform(0.06, 0.2, k)
    fx, fy, tz = panel_drag(vx, vy, omega, np.cos(heading), np.sin(heading), start, end, 0.05, 0.004, 1.2, 0.01,
                            997.0)
    for j in range(k):
        ref = planar_panel_drag((vx[j], vy[j]), omega[j], heading[j], start[j], end[j], 0.05 * (end[j] - start[j]),
                                0.004, 1.2, 0.01, 997.0)
        assert (fx[j], fy[j], tz[j]) == pytest.approx(ref[:3], rel=1e-11, abs=1e-15)


def test_a_link_turning_about_its_joint_drags_as_strip_theory_says():
    # One link, no thrust, pure rotation at ω from rest at θ = 0: τ = I_O θ̈ + K |ω| ω with
    # K = ½ρ C_n b (ℓ⁴ − a⁴)/4 summed over the shell [0, L − c] (b = height) and the fin [L − c, L].
    hydro = HydroConfig(enable_thrust=False)
    design = TailDesign(link_lengths_m=(0.2,))
    params = PlanarTailParams.from_design(design, hydro, 0.0)
    _, _, inertia = link_mass_properties(np.array([0.2]), params)
    length, chord, rho = 0.2, design.fin_chord_m, hydro.water_density_kg_m3
    k_drag = (0.5 * rho * hydro.link_normal_cd * design.link_height_m * (length - chord) ** 4 / 4
              + 0.5 * rho * hydro.fin_normal_cd * design.fin_width_m * (length**4 - (length - chord) ** 4) / 4)
    for omega in (2.0, -3.0):
        loads = chain_inverse_dynamics(np.array([0.2]), np.zeros((1, 1)), np.array([[omega]]), np.array([[4.0]]),
                                       params)
        assert loads.tau[0, 0] == pytest.approx(inertia[0] * 4.0 + k_drag * abs(omega) * omega, rel=1e-12)


def test_forward_mode_derivatives_match_central_differences():
    n = 3
    size = 3 * n + 1
    params = PlanarTailParams.from_design(TailDesign(link_lengths_m=tuple(LENGTHS[3])), HydroConfig(), 27.0)
    psi = 2 * np.pi * (np.arange(12) + 0.3) / 12
    z = np.concatenate([LENGTHS[3], [0.3, 0.45, 0.6], [0.0, -0.6, -1.1], [1.2]])

    def outputs(values):
        lengths, amps, phases, f = values[:n], values[n:2 * n], values[2 * n:3 * n], values[3 * n]
        q, v, vdot = harmonic_motion(amps, phases, f, psi)
        loads = chain_inverse_dynamics(lengths, q, v, vdot, params)
        return [loads.tau, loads.thrust, loads.drag_x, v, vdot]

    exact = outputs(Dual.seed(z, 0, size))
    step = 1e-6
    for j in range(size):
        e = np.zeros(size)
        e[j] = step
        plus, minus = outputs(z + e), outputs(z - e)
        for d, p, m in zip(exact, plus, minus):
            central = (p - m) / (2 * step)
            scale = max(np.max(np.abs(central)), 1e-6)
            assert np.max(np.abs(d.deriv[..., j] - central)) <= 2e-6 * scale, j
        for d, p in zip(exact, outputs(z)):
            assert np.allclose(d.value, p, rtol=1e-14, atol=1e-15)


@pytest.mark.parametrize("form", ["thesis", "full_w", "large_amplitude"])
def test_loads_in_an_oncoming_flow_match_the_swim_diagrams_tail_loads(form):
    # The free swimmer's tail sees the water streaming past at U along +x (head to tail): the
    # study's closed form at flow_x = U against hydrodynamics.tail_loads, the diagram's own
    # evaluation of the same loads (its joint torques are the loads' generalized force, so the
    # study's inverse-dynamics torques change by minus that between U = 0 and U).
    from fishdrake.hydrodynamics import tail_loads
    from fishdrake.station import drag_panels

    n, flow, m = 3, 0.3, 5.0
    q, v, vdot = _states(n, samples=6)
    hydro = HydroConfig(thrust_form=form)
    design = TailDesign(link_lengths_m=tuple(LENGTHS[n]))
    params = PlanarTailParams.from_design(design, hydro, m)
    panels = [(i, p.start_m, p.end_m, p.normal_area_m2, p.axial_area_m2, p.normal_cd, p.axial_cd)
              for i, p in zip([0, 1, 2, 2], drag_panels(design, hydro))]
    still = chain_inverse_dynamics(np.array(LENGTHS[n]), q, v, vdot, params)
    moving = chain_inverse_dynamics(np.array(LENGTHS[n]), q, v, vdot, params, flow)
    for k in range(q.shape[0]):
        tau_0, _, _, _, _ = tail_loads(LENGTHS[n], q[k], v[k], (0.0, 0.0), panels, m, form)
        tau_u, _, drag, thrust, _ = tail_loads(LENGTHS[n], q[k], v[k], (flow, 0.0), panels, m, form)
        scale = np.max(np.abs(tau_u))
        assert np.max(np.abs((moving.tau[k] - still.tau[k]) + (np.array(tau_u) - np.array(tau_0)))) <= 1e-12 * scale
        assert moving.thrust[k] == pytest.approx(thrust, rel=1e-12, abs=1e-15)
        assert moving.drag_x[k] == pytest.approx(sum(p[0] for p in drag), rel=1e-12, abs=1e-15)
    # Swimming costs thrust (eq. 20's −U²(∂h/∂x)² term) and adds drag along the swimming axis.
    if form == "thesis":
        assert np.all(moving.thrust <= still.thrust + 1e-15)
    assert np.mean(moving.drag_x) > np.mean(still.drag_x)
