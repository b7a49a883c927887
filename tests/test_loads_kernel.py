"""The compiled loads (``fishdrake.loads_kernel``) against the readable reference
(``hydrodynamics.tail_loads`` and the swim_dynamics functions, composed by the systems'
"python" kernel): within 1e-12 over random states of every thrust form and ∂h/∂t reading,
through the systems' own ports."""

import itertools
import zlib

import numpy as np
import pytest

from fishdrake.forces import SwimmingTailHydrodynamics, TailHydrodynamics
from fishdrake.hydrodynamics import DH_DT_READINGS, THRUST_FORMS, tail_loads
from fishdrake.loads_kernel import FORM_CODES, READING_CODES, tail_loads_into
from fishdrake.scenario import load_scenario
from fishdrake.station import drag_panels, swim_params_from, tail_design_from
from fishdrake.tail_model import link_name

TOLERANCE = dict(rtol=1e-12, atol=1e-12)


def _random_panels(rng, n):
    """Panels on random links, some across a link's whole length, some on part of it."""
    rows = []
    for _ in range(rng.integers(n, 2 * n + 1)):
        start = rng.uniform(0.0, 0.05)
        rows.append((int(rng.integers(0, n)), start, start + rng.uniform(0.01, 0.1), rng.uniform(1e-3, 1e-2),
                     rng.uniform(1e-3, 2e-2), rng.uniform(0.0, 1.5), rng.uniform(0.0, 0.05)))
    return rows


def _flat(tau, net, drag, thrust, tip):
    """The reference's parts in ``TailHydrodynamics.layout``'s order."""
    values = list(tau) + [thrust] + list(tip)
    for fx, fy, tz, _ in drag:
        values += [fx, fy, tz]
    return np.array(values + [sum(p for *_, p in drag)] + list(net))


@pytest.mark.parametrize("form,reading", list(itertools.product(THRUST_FORMS, DH_DT_READINGS)))
def test_the_compiled_tail_loads_are_the_reference_loads(form, reading):
    """Random chains of 1–5 links and panels, and the edge cases drawn on purpose: still
    links in a body that does not turn (ω = 0 on every panel: the sign test without a
    root), a chain with no panels, the trailing edge at and past 90° (cos γ ≤ 0: the slope
    forms' clamp of tan γ)."""
    rng = np.random.default_rng(zlib.crc32(f"{form} {reading}".encode()))
    for trial in range(60):
        n = int(rng.integers(1, 6))
        lengths = rng.uniform(0.03, 0.2, n)
        panels = [] if trial % 11 == 5 else _random_panels(rng, n)
        x, x_previous = rng.normal(0.0, 0.6, 2 * n), rng.normal(0.0, 0.6, 2 * n)
        x[n:] *= 5.0  # joint rates of a few rad/s
        extrapolation = 0.5 if trial % 2 else 0.0
        flow, yaw_rate = rng.normal(0.0, 0.3, 2), rng.normal(0.0, 1.0)
        if trial % 7 == 0:
            x[n:] = x_previous[n:] = 0.0  # still links in a body that does not turn: ω = 0 on every panel
            yaw_rate = 0.0
        if trial % 13 == 3:
            x[:n] = 0.0
            x[n - 1] = np.pi / 2 if trial % 2 else 1.8  # the last link at 90°, or past it
        m, apply_drag = rng.uniform(0.0, 1.0), bool(trial % 3)
        lateral_force = bool(trial % 4)
        v = x[n:] + extrapolation * (x[n:] - x_previous[n:])
        expected = _flat(*tail_loads(list(lengths), list(x[:n]), list(v), tuple(flow), panels, m, form, 997.0,
                                     apply_drag, yaw_rate, reading, lateral_force))
        out = np.full(expected.size, np.nan)
        tail_loads_into(out, lengths, x, x_previous, extrapolation, flow[0], flow[1], yaw_rate,
                        np.array(panels, dtype=float).reshape(-1, 7), m, FORM_CODES[form], READING_CODES[reading],
                        997.0, apply_drag, lateral_force)
        np.testing.assert_allclose(out, expected, **TOLERANCE)


def _systems(kernel, lateral, surge, form, reading, history=(None, None)):
    scenario = load_scenario(scenario_name="trevally_free")
    design = tail_design_from(scenario)
    panels = drag_panels(design, scenario.hydro)
    names = [link_name(i) for i in range(design.num_links)]
    args = (design.link_lengths_m, panels, [names.index(p.body_name) for p in panels], 0.37)
    swimming = SwimmingTailHydrodynamics(*args, swim_params_from(scenario), 5e-3, form, reading=reading,
                                         lateral_dynamics=lateral, surge=surge, kernel=kernel, history=history[0])
    return swimming, TailHydrodynamics(*args, form, reading=reading, kernel=kernel, history=history[1])


# A step history's output as the station lays it out (``station._add_step_history``): the
# goals now and two back, then the tail's state now and one back, then the body's.
def _history_layouts(nb):
    goal, tail, body = 3, 6, 2 * nb
    slices = {"state": slice(3 * goal, 3 * goal + tail), "state_previous": slice(3 * goal + tail, 3 * goal + 2 * tail)}
    swimming = dict(slices, body_state=slice(3 * goal + 2 * tail, 3 * goal + 2 * tail + body),
                    body_state_previous=slice(3 * goal + 2 * tail + body, 3 * goal + 2 * tail + 2 * body))
    return (3 * goal + 2 * tail + 2 * body, swimming), (3 * goal + 2 * tail, slices)


@pytest.mark.parametrize("kernel", ["compiled", "python"])
@pytest.mark.parametrize("lateral", [True, False])
def test_the_history_input_gives_what_the_four_ports_give(kernel, lateral):
    """Built to read one step history (the diagram's hot path), each system's every output
    equals the same system fed the states through its own ports, exactly: the same kernel on
    the same numbers."""
    rng = np.random.default_rng(11)
    nb = 3 if lateral else 1
    layouts = _history_layouts(nb)
    on_ports = _systems(kernel, lateral, "net", "large_amplitude", "material")
    on_history = _systems(kernel, lateral, "net", "large_amplitude", "material", layouts)
    for trial in range(10):
        values = {"state": rng.normal(0.0, 0.5, 6), "state_previous": rng.normal(0.0, 0.5, 6),
                  "body_state": rng.normal(0.0, 0.3, 2 * nb), "body_state_previous": rng.normal(0.0, 0.3, 2 * nb)}
        for system, reference, (size, slices) in zip(on_history, on_ports, layouts):
            y = rng.normal(size=size)  # the goals' entries: noise the loads must not read
            context, expected = system.CreateDefaultContext(), reference.CreateDefaultContext()
            for name, part in slices.items():
                y[part] = values[name]
                reference.GetInputPort(name).FixValue(expected, values[name])
            system.GetInputPort("history").FixValue(context, y)
            np.testing.assert_array_equal(system.GetOutputPort("loads").Eval(context),
                                          reference.GetOutputPort("loads").Eval(expected))


@pytest.mark.parametrize("lateral,surge,form,reading", [
    (True, "net", "large_amplitude", "material"), (False, "net", "thesis", "eulerian"),
    (True, "lighthill", "full_w", "eulerian"), (False, "lighthill", "large_amplitude", "material")])
def test_the_systems_compiled_outputs_are_their_python_outputs(lateral, surge, form, reading):
    """Every output of both systems, the glue included (extrapolation, the body's flow and
    turn, the forebody's loads, the base force), with both previous states connected,
    neither, or only one of them."""
    rng = np.random.default_rng(7)
    compiled, python = _systems("compiled", lateral, surge, form, reading), _systems("python", lateral, surge,
                                                                                    form, reading)
    nb = 3 if lateral else 1
    for trial in range(20):
        x, x_previous = rng.normal(0.0, 0.5, 6), rng.normal(0.0, 0.5, 6)
        body, body_previous = rng.normal(0.0, 0.3, 2 * nb), rng.normal(0.0, 0.3, 2 * nb)
        flow, yaw = rng.normal(0.0, 0.2, 2), rng.normal(0.0, 0.5, 1)
        connected = {"state_previous": trial % 4 in (0, 1), "body_state_previous": trial % 4 in (0, 2),
                     "flow_velocity": trial % 2 == 0, "yaw_rate": trial % 2 == 0}
        outputs = []
        for swimming, tethered in (compiled, python):
            values = []
            for system, extra in ((swimming, {"body_state": body, "body_state_previous": body_previous}),
                                  (tethered, {"flow_velocity": flow, "yaw_rate": yaw})):
                context = system.CreateDefaultContext()
                inputs = {"state": x, "state_previous": x_previous, **extra}
                for name, value in inputs.items():
                    if connected.get(name, True):
                        system.GetInputPort(name).FixValue(context, value)
                values.append(system.GetOutputPort("loads").Eval(context))
            outputs.append(np.concatenate(values))
        np.testing.assert_allclose(outputs[0], outputs[1], **TOLERANCE)


def test_an_unknown_kernel_is_refused_by_name():
    with pytest.raises(ValueError, match=r"loads kernel = 'fortran' is not allowed; choose one of compiled, python"):
        _systems("fortran", False, "net", "thesis", "material")
    with pytest.raises(ValueError, match=r"hydro\.loads_kernel"):
        load_scenario(scenario_name="trevally", scenario_text="{hydro: {loads_kernel: fortran}}")
