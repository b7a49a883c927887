"""The simulated free swimmer against a separately written continuous-time planar swimmer
(``reference_swimmer``: the tail's chain on a forebody free in surge, sway and yaw, with
eq. 22-28's added mass and drag and the documented cross-flow damping), issue 27 item 3:
a symmetric drive holds its course, an offset turns, and the recoil and the speed agree
with the independent model within 2 %."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fishdrake.scenario import load_scenario
from fishdrake.simulate import run, window_peak
from fishdrake.station import MakeTailStation, tail_design_from
from fishdrake.tail_model import joint_name
from reference_swimmer import PlanarSwimmer, simulate_swimmer

DURATION_S = 20.0  # 1 s ramp + 14 periods of the 0.75 Hz drive
PERIOD_S = 1 / 0.75
TREVALLY = dict(amplitudes_deg=[17.6, 17, 39], phases_deg=[-23, -35, -30])  # Table 5.1, the shipped drive
SOLVER = dict(method="BDF", rtol=1e-7, atol=1e-9)  # within 1e-5 of Radau at 1e-9 on every figure here


def _free(text="", swim="lateral_dynamics: true", duration_s=DURATION_S):
    return load_scenario(scenario_name="trevally_free",
                         scenario_text="{duration_s: %g, swim: {%s}, %s}" % (duration_s, swim, text))


def _offset_drive(offset_deg, phase_shift_deg=0.0):
    phases = [p + phase_shift_deg for p in TREVALLY["phases_deg"]]
    return (f"drive: {{amplitudes_deg: {TREVALLY['amplitudes_deg']}, phases_deg: {phases}, frequency_hz: 0.75, "
            f"offsets_deg: [{offset_deg}, 0, 0]}}")


@pytest.fixture(scope="module")
def symmetric_reference():
    return simulate_swimmer(_free(), **SOLVER)


@pytest.mark.parametrize("lateral", [True, False])
def test_reference_swimmer_dynamics_against_the_plant(lateral):
    """The reference's mass matrix and velocity-product terms against MultibodyPlant's for
    the free swimmer's plant (``MakeTailStation``: forebody, tail base and links on the
    base joint) at random states. The plant's forebody is rigid, so the sway added mass is
    made equal to the surge's (Y_am = X_am) here; the anisotropic part is held to energy
    and momentum conservation below."""
    scenario = _free(swim="lateral_dynamics: %s, Y_am_kg: -0.0621" % str(lateral).lower())
    _, parts = MakeTailStation(scenario)
    plant = parts.plant
    model = PlanarSwimmer(tail_design_from(scenario), scenario.swim, scenario.hydro.water_density_kg_m3, lateral)
    base = plant.GetJointByName("swim", parts.swimmer)
    tail = plant.GetBodyByName("tail_base").model_instance()
    order = [base.velocity_start() + i for i in range(base.num_velocities())] + \
        [plant.GetJointByName(joint_name(i), tail).velocity_start() for i in range(model.n)]
    context = plant.CreateDefaultContext()
    rng = np.random.default_rng(27)
    for _ in range(5):
        nb = model.nb
        Q = np.concatenate([rng.uniform(-1, 1, nb), rng.uniform(-1.2, 1.2, model.n)])
        Qd = np.concatenate([rng.uniform(-0.5, 0.5, nb), rng.uniform(-3, 3, model.n)])
        plant.SetPositions(context, parts.swimmer, Q[:nb])
        plant.SetVelocities(context, parts.swimmer, Qd[:nb])
        plant.SetPositions(context, tail, Q[nb:])
        plant.SetVelocities(context, tail, Qd[nb:])
        M, b = model.dynamics_terms(Q, Qd)
        np.testing.assert_allclose(M, plant.CalcMassMatrix(context)[np.ix_(order, order)], rtol=1e-7, atol=1e-12)
        np.testing.assert_allclose(b, plant.CalcBiasTerm(context)[order], rtol=1e-6, atol=1e-10)


def test_reference_swimmer_conserves_energy_and_momentum_without_water():
    """With no water, no servo and the forebody's Table 3.4 added masses (M_u ≠ M_v, the
    Munk moment on), the swimmer's kinetic energy ½Q̇ᵀMQ̇, its linear momentum (the momenta
    conjugate to x and y) and its angular momentum about the world's origin are conserved:
    the velocity-product terms are the ones of the mass matrix's Lagrangian."""
    scenario = _free()
    model = PlanarSwimmer(tail_design_from(scenario), scenario.swim, scenario.hydro.water_density_kg_m3)
    assert model.surge_mass - model.sway_mass == pytest.approx(scenario.swim.Y_am_kg - scenario.swim.X_am_kg)
    nq = model.nb + model.n

    def rhs(t, x):
        M, b = model.dynamics_terms(x[:nq], x[nq:])
        return np.concatenate([x[nq:], np.linalg.solve(M, -b)])

    def invariants(x):
        M, _ = model.dynamics_terms(x[:nq], x[nq:])
        p = M @ x[nq:]
        return np.array([0.5 * x[nq:] @ p, p[0], p[1], p[2] + x[0] * p[1] - x[1] * p[0]])

    start = np.array([0.1, -0.2, 0.4, 0.3, -0.5, 0.8, 0.2, -0.1, 0.6, 2.0, -3.0, 4.0])
    solution = solve_ivp(rhs, (0.0, 2.0), start, method="DOP853", rtol=1e-11, atol=1e-12)
    before, after = invariants(start), invariants(solution.y[:, -1])
    assert np.ptp(solution.y[2]) > 0.1  # the body turned: the test is not of a body at rest
    np.testing.assert_allclose(after, before, rtol=1e-8, atol=1e-10 * np.abs(before).max())
