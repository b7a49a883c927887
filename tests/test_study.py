"""The link study's torque models (the MultibodyPlant and the closed-form planar tail)
against hand-computed inverse dynamics, its servo-limit verdicts, small optimizations,
the thrust front's invariants and binding constraints, and one optimum in the swim diagram."""

import numpy as np
import pytest

from fishdrake.calibration_table import coefficient_for, eq21_mass_per_coefficient
from fishdrake.scenario import HydroConfig
from fishdrake.study import (PlanarTail, ServoLimits, TailLoads, check_drive, format_study, optimize_design)
from fishdrake.tail_model import TailDesign
from fishdrake.waves import HarmonicDrive

RHO = 997.0
L = 0.2  # one link [m]


def _hand_inertia_about_joint(design):
    """I_O,zz of the single link from its parts (box inertias + parallel axis), by hand."""
    total = 0.0
    for mass, center, half in design.link_mass_parts(0):
        a, b, _ = 2 * half  # extents along x and y
        total += mass * (a**2 + b**2) / 12.0 + mass * (center[0] ** 2 + center[1] ** 2)
    return total


def _drag_moment_coefficient(design, hydro):
    """Σ ½ρ C_n (S_n/ℓ)(b⁴ − a⁴)/4 over the shell [0, L − c] and the fin [L − c, L]: a link
    turning at ω about its joint in still water feels −K |ω| ω (strip theory, eq. 19)."""
    c = design.fin_chord_m
    shell = 0.5 * RHO * hydro.link_normal_cd * ((L - c) * design.link_height_m) / (L - c) * (L - c) ** 4 / 4
    fin = 0.5 * RHO * hydro.fin_normal_cd * (c * design.fin_width_m) / c * (L**4 - (L - c) ** 4) / 4
    return shell + fin


MODELS = [TailLoads, PlanarTail]


@pytest.mark.parametrize("model", MODELS)
def test_single_link_at_rest_needs_only_inertia(model):
    loads = model([L], HydroConfig(), virtual_mass_kg_m=0.0)
    i_o = _hand_inertia_about_joint(TailDesign(link_lengths_m=(L,)))
    tau, _, _ = loads.joint_torques([[0.3]], [[0.0]], [[7.0]])
    assert tau[0, 0] == pytest.approx(i_o * 7.0, rel=1e-5)  # the URDF prints 6 significant digits


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("omega", [2.0, -3.5])
def test_single_link_in_still_water_inertia_plus_drag(omega, model):
    hydro = HydroConfig()
    loads = model([L], hydro, virtual_mass_kg_m=0.0)
    design = TailDesign(link_lengths_m=(L,))
    i_o = _hand_inertia_about_joint(design)
    k = _drag_moment_coefficient(design, hydro)
    tau, _, _ = loads.joint_torques([[0.4]], [[omega]], [[-5.0]])
    # Pure rotation about a fixed axis: no Coriolis term; the axial velocity is zero.
    assert tau[0, 0] == pytest.approx(i_o * -5.0 + k * abs(omega) * omega, rel=1e-5)  # URDF: 6 digits


@pytest.mark.parametrize("model", MODELS)
def test_single_link_tip_thrust_moment(model):
    m, theta, omega = 3.0, 0.5, 2.0
    hydro = HydroConfig(enable_drag=False, lateral_reactive_force=False)
    loads = model([L], hydro, virtual_mass_kg_m=m)
    tau, tip_v, thrust = loads.joint_torques([[theta]], [[omega]], [[0.0]])
    v = omega * L * np.cos(theta)  # the tip's lateral velocity
    assert tip_v[0] == pytest.approx(v, rel=1e-12)
    assert thrust[0] == pytest.approx(m / 2 * v**2, rel=1e-12)
    # The thrust (−T, 0) at the tip (L cos θ, L sin θ) turns the link by +L sin θ · T.
    assert tau[0, 0] == pytest.approx(-L * np.sin(theta) * m / 2 * v**2, rel=1e-9)
    # With the reactive force's lateral part: a link turning about its joint moves its tip
    # normal to itself (u = 0, w = ωL), so F_y = −½ m ω²L² sin θ at the tip, whose moment
    # L cos θ · F_y the joint must add: τ = −L sin θ · T + ½ m ω² L³ sin θ cos θ.
    lateral = model([L], HydroConfig(enable_drag=False), virtual_mass_kg_m=m)
    tau, _, _ = lateral.joint_torques([[theta]], [[omega]], [[0.0]])
    expected = -L * np.sin(theta) * m / 2 * v**2 + 0.5 * m * omega**2 * L**3 * np.sin(theta) * np.cos(theta)
    assert tau[0, 0] == pytest.approx(expected, rel=1e-9)


def test_torque_over_the_stall_limit_is_flagged():
    # Small, fast motion: the speed stays below no-load, the acceleration's torque does not.
    drive = HarmonicDrive([0.05, 0.0, 0.0], [0.0, 0.0, 0.0], 14.0)
    check = check_drive((0.10752, 0.07756, 0.06746), drive)
    assert not check.feasible
    assert check.peak_speed_rad_s[0] == pytest.approx(0.05 * 2 * np.pi * 14.0, rel=1e-3)
    assert check.peak_speed_rad_s.max() < 4.82
    assert check.peak_torque_nm[0] > 4.1
    assert "joint 1 torque" in check.reason and "speed" not in check.reason


def test_speed_over_the_no_load_limit_is_flagged_and_the_thesis_drive_is_not():
    fast = HarmonicDrive.from_degrees([0.0, 0.0, 40.0], [0.0, 0.0, 0.0], 3.0)
    check = check_drive((0.10752, 0.07756, 0.06746), fast)
    assert not check.feasible and "joint 3 speed" in check.reason
    thesis = HarmonicDrive.from_degrees([17.6, 17.0, 39.0], [-23.0, -35.0, -30.0], 0.75)  # Table 5.1 trevally
    ok = check_drive((0.10752, 0.07756, 0.06746), thesis)
    assert ok.feasible and ok.reason == ""
    assert ok.peak_speed_rad_s[2] == pytest.approx(np.deg2rad(39.0) * 2 * np.pi * 0.75, rel=1e-3)


def test_limits_are_validated():
    with pytest.raises(ValueError, match="torque_nm = -1"):
        ServoLimits(torque_nm=-1)


def test_small_optimization_finds_a_drivable_design_where_the_wave_is_not():
    # At 1.6 Hz the 2-link wave-following trevally chain needs more than the no-load speed.
    result = optimize_design("trevally", 2, frequency_hz=1.6, samples=16, max_iterations=8, pareto_fractions=(),
                             speed_design=False)
    assert result.fits and result.solver in ("SNOPT", "IPOPT")
    assert not result.kinematic.feasible and "speed" in result.kinematic.reason
    assert result.drivable.feasible
    assert result.drivable.peak_speed_rad_s.max() <= 4.82 * (1 + 1e-6)
    assert result.drivable.lengths_m.sum() == pytest.approx(0.25254, rel=1e-9)
    assert result.drivable.lengths_m.min() >= 0.061 - 1e-12  # the default minimum joint pitch
    assert "CANNOT DRIVE" in format_study([result])


def test_six_links_do_not_fit():
    result = optimize_design("trevally", 6)
    assert not result.fits and "tail is 252.5 mm" in result.infeasible_reason


def test_trevally_three_links_reaches_a_solution_status():
    # Exact cost gradients on a C¹ error area: SNOPT certifies the optimum (it stopped at the
    # iteration limit or with info 41 on forward differences of the trapezoid rule on |h − g|).
    result = optimize_design("trevally", 3, pareto_fractions=(), speed_design=False)
    if result.solver != "SNOPT":
        pytest.skip("SNOPT is not available in this pydrake build")
    assert result.solver_status == "kSolutionFound" and result.solver_success
    assert result.warning == ""
    assert result.drivable.feasible
    # The free-jointed chain can only do as well as or better than the one with its joints on the wave.
    assert result.drivable.s_sum_m2 <= result.kinematic.s_sum_m2
    text = format_study([result])
    assert "WARNING" not in text and "pinned base" in text


def test_a_non_solution_status_is_a_visible_warning():
    result = optimize_design("trevally", 2, samples=16, max_iterations=2, pareto_fractions=(0.5,),
                             speed_design=False)
    assert not result.solver_success and result.solver_status.startswith("kIterationLimit")
    assert "kIterationLimit" in result.warning and "trevally, N = 2" in result.warning
    assert "WARNING: " + result.warning in format_study([result])
    assert any(not d.solver_success for d in result.front)
    assert "WARNING kIterationLimit" in format_study([result])  # the front table's status column


def test_the_table_states_the_fin_link_minimum_beside_optimize_links():
    result = optimize_design("trevally", 2, samples=16, max_iterations=8, pareto_fractions=(), speed_design=False)
    text = format_study([result])
    assert "links ≥ 61.0 mm (the minimum joint pitch" in text and "fin link ≥ 61.0 mm" in text
    # At the servo's case length the fin link's own minimum, the chord and its shell, shows.
    result = optimize_design("trevally", 2, samples=16, max_iterations=8, pareto_fractions=(), speed_design=False,
                             min_link_length_m=0.0465)
    text = format_study([result])
    assert "links ≥ 46.5 mm" in text and "fin link ≥ 51.5 mm" in text


#: The trevally's own fit (the calibration table's per-species C_m on the built fin, 0.2334
#: kg/m; 0.2335 before the joint calibration of issue 27): the operating point the fixture's
#: numerics checks (servo harmonics, validation, fronts) were written at; m is an input to
#: them, pinned so that they keep checking the same design.
PINNED_TREVALLY_M = (coefficient_for(HydroConfig(), "trevally", "per_species")[0]
                     * eq21_mass_per_coefficient(TailDesign().fin_width_m, HydroConfig().water_density_kg_m3))


@pytest.fixture(scope="module")
def two_link_front():
    return optimize_design("trevally", 2, samples=16, pareto_fractions=(0.25, 0.5),
                           virtual_mass_kg_m=PINNED_TREVALLY_M)


def test_the_study_reads_thrust_with_the_virtual_mass_simulate_uses(two_link_front):
    # By default the m `fishdrake simulate` gives the species (the joint fit), not eq. (21)'s.
    from fishdrake.scenario import load_scenario
    from fishdrake.station import virtual_mass_from
    from fishdrake.study.models import study_virtual_mass

    m, source = study_virtual_mass("trevally")
    assert m == pytest.approx(virtual_mass_from(load_scenario(scenario_name="trevally")), rel=1e-12)
    assert "joint fit" in source
    assert two_link_front.virtual_mass_kg_m == PINNED_TREVALLY_M
    assert f"trevally {PINNED_TREVALLY_M:.4g} kg/m" in format_study([two_link_front])


def test_the_front_keeps_every_bound_and_orders_thrust_by_s_sum(two_link_front):
    r = two_link_front
    low, high = r.frequency_bounds_hz
    assert (low, high) == pytest.approx((0.5 * 0.75, 2.0 * 0.75))
    for d in r.designs:
        assert d.lengths_m.sum() == pytest.approx(0.25254, rel=1e-9)
        assert np.all(d.lengths_m >= r.lower_bounds_m - 1e-12)
        assert np.all(d.drive.amplitudes_rad <= np.deg2rad(60.0) + 1e-9)
        assert low * (1 - 1e-9) <= d.frequency_hz <= high * (1 + 1e-9)
        # Every design leaves the default 10 % of the motor line unused.
        assert d.check.feasible and d.check.peak_motor_duty.max() <= 0.9 * (1 + 1e-6) and d.line_margin == 0.1
    bounded = [d for d in r.front if np.isfinite(d.s_sum_bound_m2)]
    # The two fractions' bounds and the budget's, 1.5 × the S_sum optimum's S_sum (as explored:
    # its polish on the servos' full response moves it by less than 1e-3).
    assert len(bounded) == 3 and not np.isfinite(r.front[-1].s_sum_bound_m2)
    budget = r.budget_design.s_sum_bound_m2
    assert budget == r.s_sum_budget_m2 == pytest.approx(1.5 * r.s_sum_design.check.s_sum_m2, rel=1e-3)
    s_min = budget / 1.5
    quarter, half = sorted(d.s_sum_bound_m2 for d in bounded if d is not r.budget_design)
    assert (half - s_min) == pytest.approx(2 * (quarter - s_min), rel=1e-9)  # fractions 0.25 and 0.5 of one span
    for d in bounded:
        assert d.check.s_sum_m2 <= d.s_sum_bound_m2 * (1 + 1e-6)
    thrusts = [d.check.mean_thrust_n for d in [r.s_sum_design, *r.front]]
    # A looser bound can only allow more thrust: the front rises with ε, the unbounded end highest.
    assert np.all(np.diff(thrusts) >= -1e-6 * max(thrusts))
    # The speed optimum is the fastest free swimmer of them all (the thrust and drag at U), and not
    # the most net thrust on the tethered rig: swimming costs the high-thrust designs most.
    assert r.speed_design.check.speed_m_s >= max(d.check.speed_m_s for d in r.designs) * (1 - 1e-3)


def test_what_binds_is_what_is_at_its_bound(two_link_front):
    r = two_link_front
    for d in r.designs:
        # The fine check's samples (CHECK_OVERSAMPLING × 16, on the servos' response as the solver's)
        # hold the solver's 16 (both start at t = 0): the peak there is at least theirs. (The
        # command's first harmonic alone, check_drive, is not the motion the solver bounds: on the
        # speed optimum its joint-2 peak is 0.08 % below the full response's.)
        duty = d.check.peak_motor_duty
        for j in range(2):
            usable = d.line_bound * (1 - d.line_margin)  # the sampled bound on the line less its margin
            if f"motor line, joint {j + 1}" in d.binding:
                assert duty[j] >= usable * (1 - 1e-3) - 1e-9
            if duty[j] < 0.9 * usable:
                assert f"motor line, joint {j + 1}" not in d.binding
        at_max = abs(d.frequency_hz - r.frequency_bounds_hz[1]) <= 1e-3 * r.frequency_bounds_hz[1]
        assert ("frequency max" in d.binding) == (at_max and d.objective != "S_sum")
        if "S_sum bound" in d.binding:
            assert d.check.s_sum_m2 == pytest.approx(d.s_sum_bound_m2, rel=2e-3)
    # Thrust grows with the tip's speed, so the unbounded optimum must be stopped by a limit of the drive.
    assert any(name.startswith(("motor line", "frequency max", "joint range", "heading"))
               for name in r.front[-1].binding)
    text = format_study([r])
    assert "the design question" in text and "binds" in text


def test_the_optimum_is_drivable_on_the_multibody_plant_too(two_link_front):
    # The study's solver saw the planar model only; the plant's inverse dynamics must agree at the optimum,
    # on the motion the servos produce (the drive's first harmonic and their answer to the higher ones).
    import dataclasses

    from fishdrake.study import harmonic_trajectory, servo_response

    d, m = two_link_front.front[-1], two_link_front.virtual_mass_kg_m  # the m the design was optimized with
    trajectory = harmonic_trajectory(d.drive, 64)
    f = float(d.drive.frequency_hz[0])
    q, v, vdot, _ = servo_response(d.lengths_m, trajectory.q, trajectory.v, trajectory.vdot,
                                   2 * np.pi * f * trajectory.times, f, PlanarTail(d.lengths_m, virtual_mass_kg_m=m).params,
                                   d.gains)
    trajectory = dataclasses.replace(trajectory, q=q, v=v, vdot=vdot)
    tau_plant, _, _ = TailLoads(d.lengths_m, virtual_mass_kg_m=m).joint_torques(trajectory.q, trajectory.v,
                                                                               trajectory.vdot)
    tau_planar, _, _ = PlanarTail(d.lengths_m, virtual_mass_kg_m=m).joint_torques(trajectory.q, trajectory.v,
                                                                                 trajectory.vdot)
    # Lengths are rounded to 6 digits in the URDF's joint origins: 1e-5 of the peak torque.
    assert np.max(np.abs(tau_plant - tau_planar)) <= 1e-5 * np.max(np.abs(tau_plant))
    duty = np.max(np.abs(tau_plant) / 4.1 + np.abs(trajectory.v) / 4.82, axis=0)
    assert duty.max() <= (1 - d.line_margin) * (1 + 1e-4)


def test_one_optimum_in_the_swim_diagram(two_link_front):
    # Short run: thrust only (the swim speed needs a minute of simulated time). The servos, sent the
    # study's command, produce the motion the study predicts (servo_model), and the study's model on
    # the motion they produced reproduces the simulated Lighthill thrust and the load cell's mean.
    from fishdrake.study import validate_design

    d = two_link_front.s_sum_design
    assert d.command is not None and d.gains == ((800, 0, 0), (3000, 0, 250))
    v = validate_design("trevally", d, duration_s=8.0, free=False, settle_time_constants=0.0)
    assert v.tracked_lighthill_thrust_n == pytest.approx(v.lighthill_thrust_n, rel=0.02)
    assert v.tracked_net_thrust_n == pytest.approx(v.net_thrust_n, rel=0.03)
    assert np.all(np.abs(v.amplitude_ratio - 1) < 0.01) and np.all(np.abs(v.phase_lag_deg) < 1.0)
    assert v.predicted_lighthill_thrust_n == pytest.approx(d.check.mean_thrust_n)
    # The inner servos (P 800) lag their goal: the command leads the motion it produces.
    lead = np.rad2deg(np.angle(np.exp(1j * (d.command.phases_rad - d.drive.phases_rad))))
    assert lead[0] > 5.0 and d.command.amplitudes_rad[0] > d.drive.amplitudes_rad[0]


def test_the_command_produces_the_motion_in_a_closed_loop_integrated_from_the_law():
    # One link in still water, drag and thrust off: I θ̈ = k_p e + k_i ∫e + k_d ė − c θ̇, e = g − θ,
    # integrated by solve_ivp from the XM430 law, driven by the study's command for A sin(ωt + φ).
    from scipy.integrate import solve_ivp

    from fishdrake.study import harmonic_trajectory, servo_command, si_gains

    hydro = HydroConfig(enable_drag=False, enable_thrust=False)
    loads = PlanarTail([L], hydro, virtual_mass_kg_m=0.0)
    inertia = _hand_inertia_about_joint(TailDesign(link_lengths_m=(L,)))
    gains = [(800, 300, 120)]
    motion = HarmonicDrive([0.4], [0.3], 1.1)
    trajectory = harmonic_trajectory(motion, 64)
    tau, _, _ = loads.joint_torques(trajectory.q, trajectory.v, trajectory.vdot)
    c = 4.1 / (46.0 * 2 * np.pi / 60.0)
    psi = 2 * np.pi * 1.1 * trajectory.times
    command = servo_command(motion, tau + c * trajectory.v, psi, gains)
    kp, ki, kd = (float(g[0]) for g in si_gains(gains))

    def rhs(t, y):
        theta, omega, integral = y
        g, g_dot = command.positions(t)[0], command.velocities(t)[0]
        effort = kp * (g - theta) + ki * integral + kd * (g_dot - omega)
        return [omega, (effort - c * omega) / inertia, g - theta]

    # Start on the periodic solution's state (the integral's constant is the loop's, not the command's).
    theta0, omega0 = motion.positions(0.0)[0], motion.velocities(0.0)[0]
    integral0 = (inertia * motion.accelerations(0.0)[0] + c * omega0 - kp * (command.positions(0.0)[0] - theta0)
                 - kd * (command.velocities(0.0)[0] - omega0)) / ki
    period = 1 / 1.1
    t_eval = np.linspace(10 * period, 12 * period, 401)
    sol = solve_ivp(rhs, (0, 12 * period), [theta0, omega0, integral0], t_eval=t_eval, rtol=1e-10, atol=1e-12)
    assert np.max(np.abs(sol.y[0] - motion.positions(t_eval)[:, 0])) < 1e-6 * 0.4


def test_the_thrust_optimum_holds_in_the_swim_diagram_with_the_servos_harmonics(two_link_front):
    # The unbounded thrust optimum runs at the motor line and the top frequency: the servos answer
    # the effort's higher harmonics (their third harmonic is ~1-2 % of the first), which moves the
    # panels' mean drag along x by several per cent of the net thrust; the load cell swings by
    # many times its mean, which slows the body's mean speed below eq. (28)'s speed of the mean.
    # The study predicts both (servo_response, periodic_surge); the first-harmonic motion would not.
    from fishdrake.study import PlanarTail, harmonic_trajectory, validate_design
    from fishdrake.swim_dynamics import SwimParams, steady_speed

    d = two_link_front.front[-1]
    v = validate_design("trevally", d, virtual_mass_kg_m=two_link_front.virtual_mass_kg_m, duration_s=30.0,
                        free=False)
    assert v.net_thrust_n == pytest.approx(d.check.net_thrust_n, rel=0.01)
    assert v.lighthill_thrust_n == pytest.approx(d.check.mean_thrust_n, rel=0.01)
    assert v.speed_m_s == pytest.approx(d.check.tethered_speed_m_s, rel=0.01)
    first = harmonic_trajectory(d.drive, 128)
    chain = PlanarTail(d.lengths_m, virtual_mass_kg_m=two_link_front.virtual_mass_kg_m).chain_loads(
        first.q, first.v, first.vdot)
    first_net = float(np.mean(chain.thrust - chain.drag_x))
    assert abs(first_net - v.net_thrust_n) > 2 * abs(d.check.net_thrust_n - v.net_thrust_n)
    assert v.speed_m_s < 0.97 * float(steady_speed(v.net_thrust_n, SwimParams()))


@pytest.fixture(scope="module", params=["trevally", "butterfish", "boxfish"])
def species_speed_optimum(request):
    result = optimize_design(request.param, 2, samples=16, pareto_fractions=(0.5,))
    return request.param, result.speed_design


def test_one_optimum_per_species_holds_in_the_swim_diagram(species_speed_optimum):
    # The bar: the study's mean thrust and speed within 5 % of the swim diagram's (the
    # diagram simulate runs, a minute of swimming at the converged 1 ms step), the command
    # sent, the servos' response predicted.
    from fishdrake.study import VALIDATION_TOLERANCE, validate_design

    name, d = species_speed_optimum
    assert d.verdict == "ok"
    v = validate_design(name, d)
    assert VALIDATION_TOLERANCE == 0.05
    assert abs(v.thrust_difference) <= 0.05, v.reason
    assert abs(v.speed_difference) <= 0.05, v.reason
    assert v.within_tolerance and v.reason == ""
    # Free: the same tail and command on the forebody in the free swim diagram, settled, at the
    # speed the study predicts from the thrust and the drag at U (not the tethered rig's).
    assert v.predicted_free_speed_m_s == d.check.speed_m_s
    assert v.free_converged and abs(v.free_speed_difference) <= 0.05
    assert d.check.speed_m_s < 0.8 * d.check.tethered_speed_m_s
    # The free run starts the body at the study's speed; from rest it settles to the same speed.
    from fishdrake.study.validation import free_validation_scenario, validate_free, validation_scenario

    from_rest = validate_free(free_validation_scenario(validation_scenario(name, d)[0], initial_speed_m_s=0.0))
    assert from_rest[1] and from_rest[0] == pytest.approx(v.free_speed_m_s, rel=5e-4)


def _cli(capsys, *argv):
    from fishdrake.cli import main

    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_study_links_writes_the_designs_unrounded_and_resumes_after_ctrl_c(tmp_path, capsys, monkeypatch):
    import csv
    import json

    import fishdrake.study
    import fishdrake.study.batch

    args = ["study", "links", "--species", "trevally", "--n-links", "2", "--samples", "16", "--no-front", "--validate",
            "--validation-duration", "8", "--workers", "0", "--quiet", "--out", str(tmp_path)]

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(fishdrake.study, "validate_study", interrupted)
    code, out, err = _cli(capsys, *args)
    assert code == 130 and "interrupted" in err and "1 finished design(s)" in err
    written = json.loads((tmp_path / "designs.json").read_text())
    assert written["partial"] is True and len(written["designs"]) == 1 and "PARTIAL" in out
    # Rerun: the stored design is read back (no solve), the validation runs now.
    monkeypatch.undo()

    def no_solve(*args, **kwargs):
        raise AssertionError("a stored design was solved again")

    monkeypatch.setattr(fishdrake.study.batch, "optimize_design", no_solve)
    code, out, err = _cli(capsys, *args)
    assert code == 0, err
    written = json.loads((tmp_path / "designs.json").read_text())
    assert written["partial"] is False
    row = written["designs"][0]
    validation = json.loads((tmp_path / "validation.json").read_text())["validations"]
    assert len(validation) == 1 and {"species", "n_links", "thrust_error_percent",
                                     "speed_error_percent"} <= set(validation[0])
    assert validation[0]["species"] == "trevally" and validation[0]["n_links"] == 2
    # The CSV holds the JSON's numbers to the last digit: lengths, the command, the gains.
    with open(tmp_path / "designs.csv") as f:
        (line,) = list(csv.DictReader(f))
    assert float(line["length_1_m"]) == row["lengths_m"][0] and float(line["length_2_m"]) == row["lengths_m"][1]
    assert float(line["command_amplitude_1_rad"]) == row["command_amplitudes_rad"][0]
    assert float(line["frequency_hz"]) == row["frequency_hz"] and line["p_gain_2"] == "3000"
    assert sum(row["lengths_m"]) == pytest.approx(0.25254, rel=1e-12)


def test_a_design_whose_net_thrust_is_negative_is_never_ok(two_link_front):
    import dataclasses

    from fishdrake.study import design_rows, front_table

    d = two_link_front.s_sum_design
    backward = dataclasses.replace(d, check=dataclasses.replace(d.check, net_thrust_n=-0.004))
    assert backward.verdict.startswith("NET THRUST") and d.verdict == "ok"
    row = dataclasses.replace(two_link_front, front=[backward], speed_design=None)
    _, rows, _ = front_table([row])
    assert rows[1][-1] == backward.verdict and "ok" not in rows[1][-1]
    assert design_rows([row])[1]["verdict"] == backward.verdict


def test_the_wave_following_row_is_optimize_links_with_the_pinned_base(two_link_front):
    # `fishdrake optimize-links --n-links N --base pinned` and the study's wave-following chain pose one problem
    # (the study adds the fin link's minimum, inactive here); optimize-links' default base follows the wave.
    from fishdrake.linkopt import optimize_link_lengths
    from fishdrake.species import get_species

    wave = get_species("trevally").wave
    kinematic = optimize_design("trevally", 3, samples=32, optimize_drive=False).kinematic
    alone = optimize_link_lengths(wave, 3, None, 0.0465, 32, "pinned", "trevally")
    assert np.allclose(kinematic.lengths_m, alone.lengths_m, atol=2e-4)


def test_the_speed_objective_has_the_periodic_surges_gradient():
    # The speed optimum maximizes the speed it reports: its gradient (RK4 on duals from the
    # periodic start) against central differences of swim_dynamics.periodic_surge's mean,
    # in the force samples and the frequency (the period).
    from fishdrake.planar_dynamics import Dual
    from fishdrake.study.measures import surge_mean_speed
    from fishdrake.swim_dynamics import SwimParams, periodic_surge

    k = 16
    psi = 2 * np.pi * np.arange(k) / k
    force = 0.25 + 1.5 * np.sin(psi) + 0.4 * np.cos(3 * psi)  # a swing many times the mean, as the load cell's
    z = np.append(force, 1.3)

    def mean_speed(x):
        return float(np.mean(periodic_surge(x[:k], 1.0 / x[k], SwimParams(), tolerance_m_s=1e-13)))

    zd = Dual.seed(z, 0, k + 1)
    value, gradient = surge_mean_speed(zd[:k], zd[k])
    h = 1e-6
    expected = np.array([(mean_speed(z + h * e) - mean_speed(z - h * e)) / (2 * h) for e in np.eye(k + 1)])
    assert value == pytest.approx(mean_speed(z), rel=1e-8)
    assert np.abs(gradient - expected).max() <= 1e-6 * np.abs(expected).max()


def test_one_newton_step_from_the_fixed_point_stays_on_it():
    # The polish starts servo_response from the harmonics at its start: there one step is the
    # fixed point (as many steps from zero give it), where one step from zero is not.
    from fishdrake.study import harmonic_trajectory
    from fishdrake.study.servo_model import default_gains, response_harmonics, servo_response

    lengths = np.array([0.0465, 0.0735, 0.1325])
    # The operating point this numerics check was written at: the thrust along x alone and
    # eq. (21)'s m (27.85 kg/m, the default of a bare PlanarTail before the joint calibration).
    loads = PlanarTail(lengths, HydroConfig(lateral_reactive_force=False, calibration="eq21"))
    drive = HarmonicDrive([0.2, 0.25, 0.3], [0.0, -0.8, -1.6], 0.8)  # motor duty 0.3: each step contracts ~0.25
    t = harmonic_trajectory(drive, 32)
    psi = 2 * np.pi * 0.8 * t.times
    args = (lengths, t.q, t.v, t.vdot, psi, 0.8, loads.params, default_gains(3))
    fixed = servo_response(*args, iterations=20)[0]
    start = response_harmonics(*args, iterations=20)
    warm = servo_response(*args, iterations=1, start=start)[0]
    cold = servo_response(*args, iterations=1)[0]
    harmonics = np.abs(fixed - t.q).max()
    assert harmonics > 1e-3  # the servos do answer the effort's higher harmonics here
    assert np.abs(warm - fixed).max() <= 1e-9 * harmonics
    assert np.abs(cold - fixed).max() > 1e-2 * harmonics


def test_a_resumed_study_solves_again_exactly_what_changed(tmp_path, monkeypatch):
    """The stores' keys cover what a design is solved with and what a run simulates: the same
    options, given or left at their defaults, resume; a changed option, or a changed
    constant of the solve (as a newer fishdrake brings to an old --out folder), solves again.
    Validation runs likewise."""
    import fishdrake.study.batch as batch
    import fishdrake.study.solve as solve
    import fishdrake.study.validation as validation
    from fishdrake.study import DEFAULT_MAJOR_ITERATIONS, link_study, validate_study

    solved, ran = [], []
    real_solve, real_run = batch.optimize_design, validation.validate_design

    def counting_solve(*args, **kwargs):
        solved.append(args[:2])
        return real_solve(*args, **kwargs)

    def counting_run(*args, **kwargs):
        ran.append(args[0])
        return real_run(*args, **kwargs)

    monkeypatch.setattr(batch, "optimize_design", counting_solve)
    monkeypatch.setattr(validation, "validate_design", counting_run)
    designs, runs = tmp_path / "designs.jsonl", tmp_path / "validations.jsonl"
    options = dict(samples=16, pareto_fractions=(), speed_design=False)
    (first,) = link_study(["trevally"], [2], store=designs, **options)
    assert solved == [("trevally", 2)]
    # The same options, one of them now given at its default value: read back, not solved.
    (again,) = link_study(["trevally"], [2], store=designs, max_iterations=DEFAULT_MAJOR_ITERATIONS, **options)
    assert solved == [("trevally", 2)]
    np.testing.assert_array_equal(again.s_sum_design.lengths_m, first.s_sum_design.lengths_m)
    # A changed option solves again.
    (narrower,) = link_study(["trevally"], [2], store=designs, max_heading_rad=np.deg2rad(20.0), **options)
    assert len(solved) == 2
    # It holds the new limit, which binds (the motion's first harmonic at the solve's 16 samples
    # is within 1 % of it; the servos' higher harmonics make up the rest), and the first did not.
    def peak_heading(design):
        psi = 2 * np.pi * np.arange(16) / 16
        d = design.drive
        return np.max(np.abs(np.cumsum(d.amplitudes_rad * np.sin(psi[:, None] + d.phases_rad), axis=1)))

    assert any(name.startswith("heading") for name in narrower.s_sum_design.binding)
    assert peak_heading(narrower.s_sum_design) <= np.deg2rad(20.0) * 1.01 < peak_heading(first.s_sum_design)
    # So does a changed constant of the solve, which no option names.
    monkeypatch.setattr(solve, "LINE_RETRIES", solve.LINE_RETRIES + 1)
    link_study(["trevally"], [2], store=designs, **options)
    assert len(solved) == 3
    # Validation: the same run resumes, a changed one (the ramp) runs again.
    validate_study([first], store=runs, duration_s=8.0, free=False, settle_time_constants=0.0)
    assert len(ran) == 1
    validate_study([again], store=runs, duration_s=8.0, free=False, settle_time_constants=0.0)
    assert len(ran) == 1 and again.s_sum_design.validation.speed_m_s == first.s_sum_design.validation.speed_m_s
    validate_study([again], store=runs, duration_s=8.0, ramp_s=0.25, free=False, settle_time_constants=0.0)
    assert len(ran) == 2


def test_a_design_is_solved_on_one_blas_thread_wherever_it_runs(monkeypatch):
    """The thrust front's points move with the solver's rounding, which a multi-threaded BLAS
    changes: ``optimize_design`` holds every BLAS pool to one thread, as a Dask worker has
    it, so the Python API and ``study links --workers N`` give the same designs; afterwards
    the pools have their threads back."""
    from threadpoolctl import threadpool_info

    import fishdrake.study.solve as solve
    from fishdrake.linkopt import InfeasibleDesign

    before = {info["filepath"]: info["num_threads"] for info in threadpool_info()}
    seen = []

    def stop_after_looking(*args, **kwargs):
        seen.extend(info["num_threads"] for info in threadpool_info() if info["user_api"] == "blas")
        raise InfeasibleDesign("stopped by the test after reading the thread counts")

    monkeypatch.setattr(solve, "_setup", stop_after_looking)
    result = optimize_design("trevally", 3)
    assert result.infeasible_reason.startswith("stopped by the test")
    assert seen and all(count == 1 for count in seen)
    assert {info["filepath"]: info["num_threads"] for info in threadpool_info()} == before


# ----------------------------------------------------------------------------- the answer a builder can act on


def test_the_front_gets_a_point_at_the_budget_unless_the_unbounded_optimum_is_within_it():
    from fishdrake.study.solve import front_bounds

    bounds, budget = front_bounds(100.0, 1000.0, (0.5, 0.02), 1.5)
    assert budget == 150.0 and bounds == pytest.approx([118.0, 150.0, 550.0])
    bounds, budget = front_bounds(100.0, 140.0, (0.5,), 1.5)  # the unbounded optimum is within 1.5 × 100
    assert budget is None and bounds == pytest.approx([120.0])
    # A chain that matches its wave (S_sum 0.01 mm²): the budget is 10 mm² above it, not 1.5 × it.
    bounds, budget = front_bounds(1e-8, 2e-3, (), 1.5)
    assert budget == pytest.approx(1e-8 + 1e-5) and bounds == pytest.approx([1e-8 + 1e-5])
    with pytest.raises(ValueError, match="s_sum_budget_factor = 0.8"):
        optimize_design("trevally", 2, s_sum_budget_factor=0.8)


def test_the_motor_line_margin_and_the_minimum_pitch_are_checked_and_bind():
    from fishdrake.study import lower_link_bounds

    with pytest.raises(ValueError, match=r"line_margin = 1\.0 must be in \[0, 1\)"):
        ServoLimits(line_margin=1.0)
    with pytest.raises(ValueError, match="0.04 m: the minimum joint pitch must be at least the XM430's case length"):
        lower_link_bounds(3, 0.04)
    # A drive at 0.95 of the line (the thesis's trevally drive sped up) is off the line less its margin.
    drive = HarmonicDrive.from_degrees([17.6, 17.0, 39.0], [-23.0, -35.0, -30.0], 0.75)
    duty = check_drive((0.10752, 0.07756, 0.06746), drive, ServoLimits(line_margin=0.0)).peak_motor_duty.max()
    fast = HarmonicDrive(drive.amplitudes_rad, drive.phases_rad, 0.75 * 0.95 / duty)
    strict = check_drive((0.10752, 0.07756, 0.06746), fast)
    loose = check_drive((0.10752, 0.07756, 0.06746), fast, ServoLimits(line_margin=0.0))
    assert loose.feasible and not strict.feasible and "> 0.9 (the line less its 10 % margin)" in strict.reason
    assert strict.peak_motor_duty.max() == pytest.approx(loose.peak_motor_duty.max())  # always of the full line
    # 61 mm pitches: four trevally links fit in its 252.5 mm tail (3 × 61 + 61 = 244), five do not.
    assert optimize_design("trevally", 5, optimize_drive=False).infeasible_reason.startswith("5 links need at least "
                                                                                              "305.0 mm")
    assert optimize_design("trevally", 4, optimize_drive=False, samples=16).fits


def test_the_recommendation_is_the_most_thrust_within_the_budget(two_link_front):
    from fishdrake.study import recommended_designs

    r = two_link_front
    ((row, d),) = recommended_designs([r])
    within = [x for x in r.designs if x.verdict == "ok" and x.check.s_sum_m2 <= 1.5 * r.s_sum_design.check.s_sum_m2
              * (1 + 1e-6)]
    assert d.check.s_sum_m2 <= r.s_sum_budget_m2 * (1 + 1e-6)
    assert d.check.mean_thrust_n == max(x.check.mean_thrust_n for x in within)
    # The unbounded thrust optimum has more thrust and is not the answer: it is far outside the budget.
    assert r.front[-1].check.mean_thrust_n > d.check.mean_thrust_n
    assert r.front[-1].check.s_sum_m2 > 3 * r.s_sum_budget_m2
    text = format_study([r])
    assert "S_sum ≤ 1.5 × the S_sum optimum's (at least 10 mm² above it) at the same N" in text
    assert "motor-line margin: 10 %" in text
    assert "minimum joint pitch: 61 mm" in text


def test_the_answer_s_sensitivities_move_the_bound_they_name(two_link_front):
    r = two_link_front
    margin, pitch = r.sensitivity
    assert margin.perturbation == "line margin 15 %" and pitch.perturbation == "minimum pitch 66 mm"
    assert margin.check.peak_motor_duty.max() <= 0.85 * (1 + 1e-6) and margin.line_margin == pytest.approx(0.15)
    assert pitch.check.lengths_m.min() >= 0.066 - 1e-12
    for d in (margin, pitch):  # at the same budget
        assert d.s_sum_bound_m2 == r.s_sum_budget_m2 and d.check.s_sum_m2 <= r.s_sum_budget_m2 * (1 + 1e-6)
    # The budget point runs at the motor line less its margin: a wider margin costs thrust.
    assert any(name.startswith("motor line") for name in r.budget_design.binding)
    assert margin.check.mean_thrust_n < r.budget_design.check.mean_thrust_n


def _with_amplitudes(design, degrees, thrust_n=None):
    import dataclasses

    drive = HarmonicDrive.from_degrees(degrees, [0.0] * len(degrees), design.frequency_hz)
    lengths = np.full(len(degrees), 0.25254 / len(degrees))
    check = dataclasses.replace(design.check, lengths_m=lengths, mean_thrust_n=thrust_n or design.check.mean_thrust_n)
    return dataclasses.replace(design, drive=drive, check=check)


def test_a_design_with_an_idle_joint_is_never_the_answer_over_the_smaller_tail(two_link_front):
    import dataclasses

    from fishdrake.study import effective_links, idle_joints, links_paragraph, recommended_designs

    r2 = two_link_front
    d2 = recommended_designs([r2])[0][1]
    # Three links whose first joint moves 1.8° (below the 3° threshold) and more thrust than the two.
    d3 = _with_amplitudes(d2, [1.8, 20.0, 30.0], thrust_n=1.2 * d2.check.mean_thrust_n)
    assert idle_joints(d3) == (1,) and effective_links(d3) == 2
    assert idle_joints(d3, np.deg2rad(1.0)) == ()
    r3 = dataclasses.replace(r2, num_links=3, s_sum_design=_with_amplitudes(r2.s_sum_design, [1.0, 5.0, 5.0]),
                             front=[d3], speed_design=None, sensitivity=[])
    (text,) = links_paragraph([r2, r3])
    assert "N = 3:" in text and "(in effect 2 links)" in text and "build N = 2" in text
    assert "N = 3 only more with idle joints" in text
    # With a threshold below its motion, the three-link tail is the answer.
    (text,) = links_paragraph([r2, r3], idle_threshold_rad=np.deg2rad(1.0))
    assert "build N = 3" in text
    # Within one N, a design with no idle joint is preferred to a stronger one with an idle joint.
    strong_idle = _with_amplitudes(d2, [1.0, 30.0], thrust_n=2 * d2.check.mean_thrust_n)
    row = dataclasses.replace(r2, front=[strong_idle, d2], speed_design=None)
    assert recommended_designs([row])[0][1] is d2


def test_the_knee_is_the_point_farthest_above_the_front_s_chord(two_link_front):
    import dataclasses

    from fishdrake.study import front_knee

    d = two_link_front.s_sum_design

    def point(s, t):
        return dataclasses.replace(d, check=dataclasses.replace(d.check, s_sum_m2=s, mean_thrust_n=t))

    # Scaled: s = 0, 0.25, 0.5, 1 and t = 0, 0.8, 0.9, 1: the lift above the chord 0, 0.55, 0.4, 0.
    front = [point(2e-3, 0.164), point(3e-3, 0.182), point(5e-3, 0.2)]
    row = dataclasses.replace(two_link_front, s_sum_design=point(1e-3, 0.02), front=front)
    assert front_knee(row) is front[0]


def test_the_calibration_band_is_the_thrust_linear_in_m_at_the_same_motion(two_link_front):
    from fishdrake.calibration_table import coefficient_for, eq21_mass_per_coefficient
    from fishdrake.study import calibration_virtual_masses

    r = two_link_front
    labels, masses = calibration_virtual_masses()
    unit = eq21_mass_per_coefficient(0.1886, 997.0)
    assert labels == ("joint fit", "trevally's fit", "butterfish's fit", "boxfish's fit")
    assert masses[3] == pytest.approx(coefficient_for(HydroConfig(), "boxfish", "per_species")[0] * unit)
    for d in r.designs:
        # eq. (20): T̄ = m/2 mean(v²) at the same tip motion (the design's, solved at the fixture's m).
        assert d.band_thrust_n == pytest.approx(d.check.mean_thrust_n * masses / r.virtual_mass_kg_m, rel=1e-9)
        # The band's run at the design's own m (the trevally's fit, the pinned fixture's) is the design.
        assert d.band_speed_m_s[labels.index("trevally's fit")] == pytest.approx(d.check.speed_m_s, rel=1e-9)


def test_the_tip_rms_velocity_and_where_a_fit_is_extrapolated(two_link_front):
    import dataclasses

    from fishdrake.species import get_species
    from fishdrake.study.answer import fit_note

    # The boxfish's Table 5.1 drive moves its caudal joint alone: ẏ_tip = A ω L₃ cos(ωt) cos(A sin ωt).
    box = get_species("boxfish").drive
    lengths = (0.10752, 0.07756, 0.06746)
    a, w = np.deg2rad(20.0), 2 * np.pi * 0.55
    t = np.linspace(0.0, 1 / 0.55, 4001)[:-1]
    expected = np.sqrt(np.mean((a * w * lengths[2] * np.cos(w * t) * np.cos(a * np.sin(w * t))) ** 2))
    assert check_drive(lengths, box, samples=256).tip_rms_m_s == pytest.approx(expected, rel=1e-9)
    d = two_link_front.s_sum_design
    r = dataclasses.replace(two_link_front, fitted_tip_rms_m_s=d.check.tip_rms_m_s / 2.0)
    assert fit_note(r, d) == "EXTRAPOLATED ×2.00"
    r = dataclasses.replace(two_link_front, fitted_tip_rms_m_s=d.check.tip_rms_m_s / 1.2)
    assert fit_note(r, d) == "within (×1.20)"


@pytest.mark.parametrize("argv, words", [
    (["--line-margin", "100"], ["--line-margin 100.0", "[0, 100) per cent"]),
    (["--min-pitch", "40"], ["--min-pitch 40.0 mm", "≥ 46.5 mm"]),
    (["--s-sum-budget", "1"], ["--s-sum-budget 1.0", "multiple > 1"]),
    (["--idle-threshold", "-1"], ["--idle-threshold -1.0", "[0, 90)"]),
])
def test_study_links_refuses_bad_margins_pitches_budgets_and_thresholds(capsys, tmp_path, argv, words):
    code, out, err = _cli(capsys, "study", "links", "--workers", "0", "--quiet", "--out", str(tmp_path / "x"), *argv)
    assert code == 2 and all(w in err for w in words), err
    assert not (tmp_path / "x").exists()  # refused before any work


def test_an_n_minus_one_design_embeds_with_an_idle_joint_as_the_same_chain(two_link_front):
    from fishdrake.kinematics import planar_chain_points
    from fishdrake.study import harmonic_trajectory, lower_link_bounds
    from fishdrake.study.solve import embed_with_idle_joint

    d = two_link_front.budget_design
    lower = lower_link_bounds(3)
    lengths, amps, phases, idle = embed_with_idle_joint(d, lower, 0.25254)
    assert lengths.sum() == pytest.approx(0.25254, rel=1e-12) and np.all(lengths >= lower - 1e-12)
    assert amps[idle - 1] == pytest.approx(1e-6) and idle in (2, 3)
    t = harmonic_trajectory(d.drive, 32)
    three = harmonic_trajectory(HarmonicDrive(amps, phases, d.frequency_hz), 32)
    tip_two = planar_chain_points(t.q, d.lengths_m, (0.0, 0.0))[:, -1]
    tip_three = planar_chain_points(three.q, lengths, (0.0, 0.0))[:, -1]
    assert np.abs(tip_three - tip_two).max() <= 1e-6 * 0.25254  # the idle joint's 1e-6 rad
    # Links too short to cut into two pitches: no embedding.
    assert embed_with_idle_joint(d, lower_link_bounds(3, 0.0842), 0.25254) is None


def test_reseeding_replaces_a_design_its_n_minus_one_beats():
    import dataclasses

    from fishdrake.study.solve import reseed_design

    options = dict(samples=16, pareto_fractions=(0.5,), speed_design=False, sensitivity=False, random_starts_per_point=0)
    one = optimize_design("trevally", 1, **options)
    two = optimize_design("trevally", 2, **options)
    # Spoil the two-link unbounded thrust optimum: the one-link optimum cut in two beats it.
    weak = dataclasses.replace(two.front[-1], check=dataclasses.replace(two.front[-1].check, mean_thrust_n=1e-4))
    spoiled = dataclasses.replace(two, front=[*two.front[:-1], weak])
    fixed = reseed_design("trevally", 2, spoiled, one, **options)
    assert fixed.front[-1] is not weak and fixed.front[-1].check.mean_thrust_n > 10 * weak.check.mean_thrust_n
    assert any(text.startswith("the unbounded thrust optimum from N = 1's with joint 2 idle") for text in fixed.seeded)
    assert fixed.front[-1].verdict == "ok" and np.all(fixed.front[-1].lengths_m >= 0.061 - 1e-12)


def test_random_starts_fill_the_tail_within_every_bound():
    from fishdrake.study.designs import DesignResult
    from fishdrake.study.problem import lower_link_bounds
    from fishdrake.study.solve import _setup, random_starts
    from fishdrake.species import get_species

    wave = get_species("butterfish").wave
    result = DesignResult("butterfish", 3, wave.frequency_hz)
    result.virtual_mass_kg_m = 0.63
    options = dict(samples=16, limits=ServoLimits(), hydro=None, joint_range_rad=np.deg2rad(60.0),
                   max_heading_rad=np.deg2rad(75.0), frequency_factors=(0.5, 2.0), max_iterations=10,
                   servo_loop=True, gains=None, exploration_response_iterations=0)
    setup, _ = _setup(result, wave, lower_link_bounds(3), options)
    starts = random_starts(setup, 50, np.random.default_rng(1))
    assert len(starts) == 50
    for z in starts:
        lengths, amps, phases, f = setup.problem.unpack(z)
        assert lengths.sum() == pytest.approx(wave.tail_length_m, rel=1e-12) and np.all(lengths >= 0.061 - 1e-12)
        assert np.all(z >= setup.free_lower - 1e-12) and np.all(z <= setup.free_upper + 1e-12)
    spread = np.array([setup.problem.unpack(z)[3] for z in starts])
    assert spread.min() < 0.6 * wave.frequency_hz and spread.max() > 1.9 * wave.frequency_hz  # the whole range


def test_study_links_passes_the_margin_pitch_and_budget_to_every_solve():
    from fishdrake.cli import make_parser
    from fishdrake.commands.studies import _study_links_options

    args = make_parser().parse_args(["study", "links", "--line-margin", "20", "--min-pitch", "55",
                                     "--s-sum-budget", "2"])
    _, _, options = _study_links_options(args)
    assert options["limits"].line_margin == pytest.approx(0.2) and options["limits"].usable_line == pytest.approx(0.8)
    assert options["min_link_length_m"] == pytest.approx(0.055) and options["s_sum_budget_factor"] == 2.0
    _, _, defaults = _study_links_options(make_parser().parse_args(["study", "links"]))
    assert defaults["limits"].line_margin == 0.1 and defaults["min_link_length_m"] == pytest.approx(0.061)
