"""The drive's samples: one time at a time and many at once must agree."""

import numpy as np
import pytest

from fishdrake.scenario import load_scenario
from fishdrake.station import desired_trajectory
from fishdrake.trajectory_source import ramped_state, smooth_ramp


@pytest.mark.parametrize("name", ["trevally", "trevally_wave"])
def test_ramped_state_on_an_array_of_times_equals_it_per_time(name):
    scenario = load_scenario(scenario_name=name)
    trajectory = desired_trajectory(scenario)
    times = np.linspace(-0.1, 3.0 * trajectory.period_s, 397)  # through the ramp and past whole periods
    together = ramped_state(trajectory, scenario.ramp_s, times)
    one_by_one = np.array([ramped_state(trajectory, scenario.ramp_s, t) for t in times])
    assert together.shape == (times.size, 2 * trajectory.num_joints)
    np.testing.assert_allclose(together, one_by_one, rtol=0, atol=1e-14)


def test_smooth_ramp_is_the_smooth_step_and_its_rate():
    t = np.array([0.0, 0.25, 0.5, 1.0, 2.0])
    s, s_dot = smooth_ramp(t, 1.0)
    np.testing.assert_allclose(s, [0.0, 3 / 16 - 2 / 64, 0.5, 1.0, 1.0])
    np.testing.assert_allclose(s_dot, [0.0, 1.5 - 6 / 16, 1.5, 0.0, 0.0])
    assert [smooth_ramp(x, 1.0) for x in t] == [(float(a), float(b)) for a, b in zip(s, s_dot)]
