"""``fishdrake.step_history``: one C++ LinearSystem holding the past samples that chains of
ZeroOrderHolds used to hold, copied exactly."""

import numpy as np
import pytest
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, TrajectorySource, ZeroOrderHold
from pydrake.trajectories import PiecewisePolynomial

from fishdrake.step_history import AddStepHistory, plant_state_lag

H = 0.01


def _signal(builder, rows, seed):
    """A TrajectorySource of ``rows`` rough, non-repeating signals (a cubic through random knots)."""
    rng = np.random.default_rng(seed)
    times = np.linspace(0.0, 1.0, 23)
    return builder.AddSystem(TrajectorySource(PiecewisePolynomial.CubicShapePreserving(
        times, rng.normal(size=(rows, times.size)), zero_end_point_derivatives=False))).get_output_port()


def test_the_history_is_every_step_what_a_chain_of_holds_hands_on():
    builder = DiagramBuilder()
    a, b, c = _signal(builder, 3, 1), _signal(builder, 2, 2), _signal(builder, 1, 3)
    history = AddStepHistory(builder, H, [("a", a, 2), ("b", b, 1), ("c", c, 0)])
    # The reference: each past sample from its own chain of holds at the same period.
    chains = {}
    for name, port, lag in (("a", a, 2), ("b", b, 1)):
        previous = port
        for back in range(1, lag + 1):
            hold = builder.AddSystem(ZeroOrderHold(H, port.size()))
            builder.Connect(previous, hold.get_input_port())
            chains[name, back] = LogVectorOutput(hold.get_output_port(), builder, H)
            previous = hold.get_output_port()
    now = {name: LogVectorOutput(port, builder, H) for name, port in (("a", a), ("b", b), ("c", c))}
    logged = LogVectorOutput(history.output_port(), builder, H)
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(0.73)
    context = simulator.get_context()
    y = logged.FindLog(context).data()
    assert y.shape == (history.size(), 74)
    assert history.size() == 3 * 3 + 2 * 2 + 1
    for name, log in now.items():
        np.testing.assert_array_equal(y[history.columns(name)], log.FindLog(context).data())
    for (name, back), log in chains.items():
        expected = log.FindLog(context).data()
        assert np.abs(expected[:, 5:]).max() > 0.1  # a live signal, not the zeros it starts from
        np.testing.assert_array_equal(y[history.columns(name, back)], expected)  # bit for bit


def test_start_sets_every_past_sample_and_nothing_else():
    builder = DiagramBuilder()
    a, b = _signal(builder, 2, 4), _signal(builder, 3, 5)
    history = AddStepHistory(builder, H, [("a", a, 2), ("b", b, 1)])
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    history.start(context, "a", [4.0, -5.0])
    y = history.output_port().Eval(history.system.GetMyContextFromRoot(context))
    for back in (1, 2):
        np.testing.assert_array_equal(y[history.columns("a", back)], [4.0, -5.0])
    np.testing.assert_array_equal(y[history.columns("b", 1)], np.zeros(3))
    with pytest.raises(ValueError, match="'a' has 2 entries"):
        history.start(context, "a", [1.0, 2.0, 3.0])


def test_selection_picks_the_named_parts_in_order():
    builder = DiagramBuilder()
    history = AddStepHistory(builder, H, [("a", _signal(builder, 2, 6), 2), ("b", _signal(builder, 1, 7), 1)])
    y = np.arange(history.size(), dtype=float)  # [a0 a0 | a1 a1 | a2 a2 | b0 | b1]
    picked = history.selection([("b", 1), ("a", 2), ("a", 0)]) @ y
    np.testing.assert_array_equal(picked, [7.0, 4.0, 5.0, 0.0, 1.0])


@pytest.mark.parametrize("signals, message", [
    ([("a", 0, 1), ("a", 0, 2)], "'a' is given twice"),
    ([("a", 0, -1)], "lags = -1 must be a whole number"),
    ([("a", 0, 1.5)], "lags = 1.5 must be a whole number"),
])
def test_bad_signals_are_refused_by_name(signals, message):
    builder = DiagramBuilder()
    port = _signal(builder, 1, 8)
    with pytest.raises(ValueError, match=message):
        AddStepHistory(builder, H, [(name, port, lag) for name, _, lag in signals])


def test_bad_steps_and_lookups_are_refused():
    builder = DiagramBuilder()
    port = _signal(builder, 1, 9)
    with pytest.raises(ValueError, match="time_step_s = 0"):
        AddStepHistory(builder, 0, [("a", port, 1)])
    history = AddStepHistory(builder, H, [("a", port, 1)])
    with pytest.raises(KeyError, match="no signal 'b'; it holds a"):
        history.columns("b")
    with pytest.raises(ValueError, match="keeps 1 past samples, not 2"):
        history.columns("a", 2)


@pytest.mark.parametrize("sampled, lag", [(False, 1), (True, 2)])
def test_a_sampled_plant_state_sits_one_sample_further_back(sampled, lag):
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(time_step=H, use_sampled_output_ports=sampled), builder)
    plant.Finalize()
    assert plant_state_lag(plant) == lag
