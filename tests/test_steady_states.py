"""Steady states found, not waited for (issue 26, deliverable 3): the tethered periodic
path stops when the tail's state repeats over a period; the free swimmer's settled speed
is found by a secant iteration on its trial-to-trial surge speed (a trial half a period
where the drive is half-wave symmetric)."""

import numpy as np
import pytest

from fishdrake.scenario import load_scenario
from fishdrake.simulate import run

FIGURES = ("mean_thrust_n", "max_thrust_n", "min_thrust_n", "mean_lighthill_thrust_n")


@pytest.mark.parametrize("species", ["trevally", "butterfish", "boxfish"])
def test_the_periodic_path_stops_when_the_state_repeats_and_the_figures_are_the_full_runs(species):
    """The state repeats to 1e-6 1.5–2 periods after the ramp (the trevally's to 7e-7 at
    3.0 s, round-off one period later): the periodic path stops there, and its summary
    equals the full 20 s run's: the means within 1e-5 of the load cell's swing and of
    themselves, the peaks within 1e-4 of the swing, the tracking within 1e-4 of itself."""
    scenario = load_scenario(scenario_name=species, scenario_text="{duration_s: 20}")
    periodic, full = run(scenario, path="periodic").summary, run(scenario, path="full").summary
    period = (periodic.window_s[1] - periodic.window_s[0]) / periodic.window_periods
    assert periodic.periodic_settled == "yes"
    assert periodic.tail_simulated_s <= scenario.ramp_s + 2.0 * period + 1e-9
    swing = full.max_thrust_n - full.min_thrust_n
    for name in FIGURES:
        # The peaks are read off the 10 ms log grid, whose phase the repeated periods do not
        # keep (the boxfish's max moves by 3.5e-5 of the swing, as it did with the old check).
        allowed = 1e-4 if name in ("max_thrust_n", "min_thrust_n") else 1e-5
        assert abs(getattr(periodic, name) - getattr(full, name)) <= allowed * swing, name
    for name in ("mean_thrust_n", "mean_lighthill_thrust_n"):
        assert getattr(periodic, name) == pytest.approx(getattr(full, name), rel=1e-5), name
    np.testing.assert_allclose(periodic.phase_lag_deg, full.phase_lag_deg, rtol=1e-4)
    np.testing.assert_allclose(periodic.tracking_error_percent, full.tracking_error_percent, rtol=1e-4)


def test_the_free_swimmers_settled_speed_is_the_long_runs_in_a_few_periods():
    """The steady path's settled speed equals the period-mean speed of a 120 s run from
    rest (8.5 surge time constants: within ~3e-5 of settled) within 0.05 %, in under 12 drive
    periods against the run's 90, with a residual under its 0.01 % tolerance; the 20 s run
    from rest is a transient below it (the issue measured 9.5 %). At the trevally's own fit
    (``calibration: per_species``, m 0.196 kg/m), the operating point the issue measured: the
    joint fit's faster swimmer settles sooner (2 % below at 20 s)."""
    from fishdrake.steady_state import settle_free_speed

    own_fit = "hydro: {calibration: per_species}"
    scenario = load_scenario(scenario_name="trevally_free", scenario_text=f"{{duration_s: 20, {own_fit}}}")
    settled = settle_free_speed(scenario)
    assert settled.converged and settled.residual_percent < 0.01
    assert settled.periods_simulated < 12
    long = run(load_scenario(scenario_name="trevally_free", scenario_text=f"{{duration_s: 120, {own_fit}}}")).summary
    assert abs(long.speed_change_percent) < 0.01  # the long run itself has settled
    assert settled.speed_m_s == pytest.approx(long.steady_speed_m_s, rel=5e-4)
    short = run(scenario).summary
    assert short.steady_speed_m_s < 0.95 * settled.speed_m_s
    assert "from rest" in short.speed_basis and "not the settled speed" in short.speed_basis


def test_the_steady_path_refuses_what_it_cannot_settle():
    from fishdrake.steady_state import settle_free_speed

    with pytest.raises(ValueError, match="needs a simulated free swimmer.*tethered"):
        settle_free_speed(load_scenario(scenario_name="trevally", scenario_text="{duration_s: 20}"))
    with pytest.raises(ValueError, match="surge-only swimmer"):
        settle_free_speed(load_scenario(scenario_name="trevally_free",
                                        scenario_text="{duration_s: 20, swim: {lateral_dynamics: true}}"))
    with pytest.raises(ValueError, match=r"tolerance = 0 must be"):
        settle_free_speed(load_scenario(scenario_name="trevally_free", scenario_text="{duration_s: 20}"), tolerance=0)


def test_run_on_the_steady_path_summarises_the_orbit_a_long_run_from_rest_reaches():
    """``run(path="steady")``: the secant search, one untouched period on the orbit, that
    period repeated to the end (x advancing by its displacement). Its summary is the one a
    120 s run from rest ends with (settled there to 3e-7 % per period): speed and mean
    thrust within 1e-4 of themselves, peaks and tip excursion within 1e-4 of the load's
    swing and of the excursion, from under 12 periods simulated against 90; it says it is
    the settled speed, with the search's residual, and that the speed no longer changes."""
    scenario = load_scenario(scenario_name="trevally_free", scenario_text="{duration_s: 30}")
    steady = run(scenario, path="steady")
    summary = steady.summary
    long = run(load_scenario(scenario_name="trevally_free", scenario_text="{duration_s: 120}")).summary
    period = (long.window_s[1] - long.window_s[0]) / long.window_periods
    assert abs(long.speed_change_percent) < 1e-4
    assert summary.path == "steady" and summary.periodic_settled == "yes"
    assert summary.tail_simulated_s < 12 * period and summary.duration_s == 30
    assert summary.steady_speed_m_s == pytest.approx(long.steady_speed_m_s, rel=1e-4)
    assert summary.settled_speed_m_s == pytest.approx(long.steady_speed_m_s, rel=1e-4)
    assert summary.settled_speed_residual_percent < 0.01
    assert summary.mean_thrust_n == pytest.approx(long.mean_thrust_n, rel=1e-4)
    swing = long.max_thrust_n - long.min_thrust_n
    for name in ("max_thrust_n", "min_thrust_n"):
        assert abs(getattr(summary, name) - getattr(long, name)) <= 1e-4 * swing, name
    assert summary.tip_excursion_m == pytest.approx(long.tip_excursion_m, rel=1e-4)
    assert abs(summary.speed_change_percent) < 1e-3 and abs(summary.speed_drift_m_s) < 1e-6
    assert "settled speed" in summary.speed_basis and "from rest" not in summary.speed_basis
    assert any("steady path" in note for note in summary.notes)
    # The swimmer's x keeps advancing through the repeated periods at the settled speed.
    x, t = steady.logs["swim_state"][:, 0], steady.logs.time_s
    late = t >= summary.tail_simulated_s
    assert np.all(np.diff(x[late]) > 0)
    assert (x[-1] - x[late][0]) / (t[-1] - t[late][0]) == pytest.approx(summary.settled_speed_m_s, rel=2e-3)


def test_a_steady_search_longer_than_the_run_reports_to_the_end_of_a_window_on_the_orbit():
    """A duration that would put the 5-period window over the search's kicked trials (8 s:
    the ramp and 5 periods; the search alone needs about 10 s): the run reports to the end
    of a window that holds the orbit's untouched period and its repeats only, and says so."""
    summary = run(load_scenario(scenario_name="trevally_free", scenario_text="{duration_s: 8}"), path="steady").summary
    period = (summary.window_s[1] - summary.window_s[0]) / summary.window_periods
    assert summary.window_periods == 5 and summary.duration_s > 8
    assert summary.window_s[0] == pytest.approx(summary.tail_simulated_s - period)
    assert summary.window_s[1] == pytest.approx(summary.duration_s)
    assert any("beyond duration_s = 8 s" in note for note in summary.notes)
    assert summary.periodic_settled == "yes" and summary.settled_speed_residual_percent < 0.01


def test_the_steady_path_refuses_what_it_cannot_run():
    with pytest.raises(ValueError, match=r"run\(path='steady'\): settle_free_speed needs a simulated free swimmer"):
        run(load_scenario(scenario_name="trevally", scenario_text="{duration_s: 20}"), path="steady")
    with pytest.raises(ValueError, match=r"run\(path='steady'\).*surge-only swimmer"):
        run(load_scenario(scenario_name="trevally_free", scenario_text="{duration_s: 20, swim: {lateral_dynamics: true}}"),
            path="steady")
    with pytest.raises(ValueError, match=r"a live view .* needs path='full'"):
        run(load_scenario(scenario_name="trevally_free", scenario_text="{duration_s: 20}"), path="steady",
            realtime_rate=1.0)
    with pytest.raises(ValueError, match=r"run\(path='sometimes'\): choose one of auto, full, periodic, steady"):
        run(load_scenario(scenario_name="trevally_free", scenario_text="{duration_s: 20}"), path="sometimes")


def test_the_search_runs_half_period_trials_only_where_the_drive_is_half_wave_symmetric():
    """Every species' drive is half-wave antisymmetric, θ(t + T/2) = −θ(t), so the surge-only
    swimmer's speed repeats every half period on its orbit and a trial is half a period
    where a period is an even number of steps (not the boxfish's 273); a drive with an
    offset is not, and the search runs whole periods. Either way the settled speed is the
    one a long run from rest reaches (the offset drive's within 1e-4, from a run of 120 s)."""
    from fishdrake.scenario import commensurate_scenario
    from fishdrake.station import desired_trajectory
    from fishdrake.steady_state import half_wave_symmetric, settle_free_speed, trial_steps

    for species, per_period in (("trevally", 200), ("butterfish", 300), ("boxfish", 273)):
        scenario = commensurate_scenario(load_scenario(scenario_name="trevally_free",
                                                       scenario_text=f"{{duration_s: 20, species: {species}}}"))
        assert round(desired_trajectory(scenario).period_s / scenario.driver.time_step_s) == per_period
        assert half_wave_symmetric(scenario), species
        assert trial_steps(scenario) == (per_period if per_period % 2 else per_period // 2), species
    per_period = 200
    shipped = commensurate_scenario(load_scenario(scenario_name="trevally_free", scenario_text="{duration_s: 20}"))
    assert trial_steps(shipped) == per_period // 2
    offset = ("trajectory: harmonic, drive: {amplitudes_deg: [17.6, 17, 39], phases_deg: [-23, -35, -30], "
              "frequency_hz: 0.75, offsets_deg: [0, 0, 8]}")
    skewed = load_scenario(scenario_name="trevally_free", scenario_text=f"{{duration_s: 20, {offset}}}")
    assert not half_wave_symmetric(commensurate_scenario(skewed))
    assert trial_steps(commensurate_scenario(skewed)) == per_period
    settled = settle_free_speed(skewed)
    assert settled.converged and settled.residual_percent < 0.01
    assert settled.periods_simulated == pytest.approx(0.75 + settled.iterations)  # the ramp, then whole periods
    long = run(load_scenario(scenario_name="trevally_free", scenario_text=f"{{duration_s: 120, {offset}}}")).summary
    assert abs(long.speed_change_percent) < 0.01
    assert settled.speed_m_s == pytest.approx(long.steady_speed_m_s, rel=1e-4)
