"""Steady states found, not waited for (issue 26, deliverable 3): the tethered periodic
path stops when the tail's state repeats over a period; the free swimmer's settled speed
is found by a secant iteration on its period-to-period surge speed."""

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
