"""The simulated free swimmer against a separately written continuous-time planar swimmer
(``reference_swimmer``: the tail's chain on a forebody free in surge, sway and yaw, with
eq. 22-28's added mass and drag and the documented cross-flow damping), issue 27 item 3:
a symmetric drive holds its course, an offset turns, and the recoil and the speed agree
with the independent model within 2 %."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fishdrake.scenario import load_scenario
from fishdrake.simulate import run, window_mean, window_peak
from fishdrake.species import get_species
from fishdrake.station import MakeTailStation, tail_design_from
from fishdrake.tail_model import joint_name
from reference_swimmer import PlanarSwimmer, simulate_swimmer

DURATION_S = 20.0  # 1 s ramp + 14 periods of the 0.75 Hz drive
TREVALLY = get_species("trevally").drive  # Table 5.1, the shipped drive
PERIOD_S = float(TREVALLY.period_s)
SOLVER = dict(method="BDF", rtol=1e-7, atol=1e-9)  # within 1e-5 of Radau at 1e-9 on every figure here


def _free(text="", swim="lateral_dynamics: true", duration_s=DURATION_S):
    return load_scenario(scenario_name="trevally_free",
                         scenario_text="{duration_s: %g, swim: {%s}, %s}" % (duration_s, swim, text))


def _offset_drive(offset_deg, phase_shift_deg=0.0):
    """The trevally's drive with joint 1 held ``offset_deg`` to one side and every phase
    shifted by ``phase_shift_deg`` (``scenario.drive``)."""
    amplitudes = np.rad2deg(TREVALLY.amplitudes_rad).tolist()
    phases = (np.rad2deg(TREVALLY.phases_rad) + phase_shift_deg).tolist()
    return (f"drive: {{amplitudes_deg: {amplitudes}, phases_deg: {phases}, "
            f"frequency_hz: {float(TREVALLY.frequency_hz[0])}, offsets_deg: [{offset_deg}, 0, 0]}}")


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


def _holds_its_course(t, swim, period_s):
    """The course checks of ``test_a_symmetric_drive_holds_its_course`` on a swim state
    (x, y, ψ, u, v, r) sampled at times t (any sampling: period means by ``window_mean``)."""
    end = t[-1]
    last, earlier = (window_mean(t, swim[:, 2], a - period_s, a) for a in (end, end - 5 * period_s))
    assert abs(last) < 0.02
    assert abs(last - earlier) < 0.002
    assert swim[-1, 0] > 1.0 and abs(swim[-1, 1]) < 0.02 * swim[-1, 0]


def test_a_symmetric_drive_holds_its_course(symmetric_reference):
    """Heading is neutral in the plane (no moment restores it), so a symmetric drive's
    course is set only by the fade-in's start at one phase of the stroke (the same drive
    half a period later swims the mirror image, ``test_an_offset_turns…``). Over 20 s the
    mean heading of the last period stays within 0.02 rad (a twentieth of what the 5°
    offset turns in the same time, 0.42 rad; measured 0.0059) and it no longer drifts (the
    period means 5 periods apart within 0.002 rad: the 5° offset turns 0.13 rad in them),
    so the body ends within 2 % of its travel off its line (measured 4.7 mm in 1.15 m);
    it recoils at the stroke (±0.19 rad). The diagram's run is held to the same in
    ``test_the_diagrams_recoil_and_speed_are_the_reference_swimmers``."""
    r = symmetric_reference
    _holds_its_course(r.times_s, r.swim, r.period_s)
    assert r.mean_heading_rad == pytest.approx(window_mean(r.times_s, r.swim[:, 2], r.times_s[-1] - r.period_s,
                                                           r.times_s[-1]), abs=1e-9)
    assert r.heading_swing_rad > 0.2  # it recoils: the test is not of a body held straight


def test_an_offset_turns_the_body_and_its_mirror_image_turns_it_back():
    """Joint 1 held 5° to one side turns the swimmer (10 s: the mean heading of the last
    period beyond 0.1 rad, five times the symmetric drive's bound, and growing; measured
    −0.122 rad), and the diagram turns it by the same amount within 2 % at the shipped step
    (measured 1.7 %: the course sums the step's first-order error, 0.8 % at T/400). The
    mirror image of that command, −θ(t) (the −5° offset with every phase shifted by half a
    period, so the fade-in starts mirrored too), swims the mirror-image path: ψ, y, v and r
    change sign, x and u do not, to the solver's tolerance. (With the shipped phases the
    −5° run starts at another phase of the stroke; it turns by 3 % more, 0.433 against
    0.420 rad at 20 s.)"""
    scenarios = {sign: _free(_offset_drive(5 * sign, 0 if sign > 0 else 180), duration_s=10.0) for sign in (1, -1)}
    right, left = (simulate_swimmer(scenarios[sign], **SOLVER) for sign in (1, -1))
    t, psi = right.times_s, right.swim[:, 2]
    assert right.mean_heading_rad < -0.1
    assert abs(right.mean_heading_rad) > 2 * abs(window_mean(t, psi, 5.0 - right.period_s, 5.0))
    mirror = np.array([1, -1, -1, 1, -1, -1])
    np.testing.assert_allclose(left.swim * mirror, right.swim, rtol=0, atol=1e-5)
    diagram = run(scenarios[1])
    assert diagram.summary.time_step_s == pytest.approx(PERIOD_S / 200)  # the shipped step
    course = window_mean(diagram.logs.time_s, diagram.logs["swim_state"][:, 2], 10.0 - PERIOD_S, 10.0)
    assert course == pytest.approx(right.mean_heading_rad, rel=0.02)


def _diagram_figures(result):
    """(mean surge speed [m/s], heading swing [rad], sway swing [m/s]) of the diagram's last
    period: the summary's speed; peak to peak of the logged ψ and v (parabola-refined)."""
    t, swim = result.logs.time_s, result.logs["swim_state"]
    end = result.scenario.duration_s
    start = end - PERIOD_S

    def swing(column):
        return window_peak(t, swim[:, column], start, end, 1.0) - window_peak(t, swim[:, column], start, end, -1.0)

    return np.array([result.summary.steady_speed_m_s, swing(2), swing(4)])


def _at_steps_per_period(steps, swim="lateral_dynamics: true"):
    return _free(f"driver: !SimulatedTail {{time_step_s: {PERIOD_S / steps!r}, min_steps_per_period: {steps}}}",
                 swim=swim)


def test_the_diagrams_recoil_and_speed_are_the_reference_swimmers(symmetric_reference):
    """The free trevally with sway and yaw (trevally_free, lateral reactive force on), 20 s
    from rest: the diagram's mean surge speed of the last period, its heading swing and its
    sway swing (peak to peak) agree with the continuous reference within 2 % at the shipped
    step (T/200; measured +0.30 %, +0.08 %, +0.11 %), and their difference from it shrinks
    by at least half when the step halves: the diagram converges to the reference, it does
    not just land near it (a reference 0.6 % off in speed, as with Table 3.4's printed
    sign of N_am, fails here though it passes the 2 %). The diagram's step → 0 limit,
    L + a·h + b·h² through T/200, T/400, T/800, is the reference's within 2e-5 on all three
    (``python bench/reference_swimmer.py``). Its run at the shipped step holds its course
    as the reference does."""
    reference = symmetric_reference
    expected = np.array([reference.mean_speed_m_s, reference.heading_swing_rad, reference.sway_swing_m_s])
    errors = []
    for steps in (200, 400):
        result = run(_at_steps_per_period(steps))
        assert result.summary.time_step_s == pytest.approx(PERIOD_S / steps)
        figures = _diagram_figures(result)
        if steps == 200:
            np.testing.assert_allclose(figures, expected, rtol=0.02)
            _holds_its_course(result.logs.time_s, result.logs["swim_state"], PERIOD_S)
        errors.append(np.abs(figures - expected))
    assert np.all(errors[1] <= 0.5 * errors[0]), errors


def test_the_surge_only_diagram_speed_is_the_reference_swimmers():
    """Sway and yaw off (the prismatic base joint; the reference in Q = (x, q)): the mean
    surge speed of the last 20 s period at the shipped step within 2 % of the reference's
    (measured +0.15 %; the step → 0 limit through T/200, T/400, T/800 within 1e-6,
    ``python bench/reference_swimmer.py --surge-only``). Without the recoil the same drive
    swims 2.3× faster (21.7 against 9.60 cm/s)."""
    reference = simulate_swimmer(_free(swim="lateral_dynamics: false"), **SOLVER)
    assert np.all(reference.swim[:, [1, 2, 4, 5]] == 0.0)
    result = run(_at_steps_per_period(200, swim="lateral_dynamics: false"))
    assert result.summary.steady_speed_m_s == pytest.approx(reference.mean_speed_m_s, rel=0.02)


@pytest.mark.parametrize("text,named", [("coupling: tethered", "coupling"), ("thrust_source: lighthill", "thrust_source")])
def test_the_reference_swimmer_refuses_what_it_does_not_model(text, named):
    """A scenario the reference does not model is refused before any integration, naming
    the field, what it got and what it models."""
    with pytest.raises(ValueError, match=f"{named} = .*got"):
        simulate_swimmer(_free(text))
