#!/usr/bin/env python3
"""The simulated free swimmer against the independent continuous-time planar swimmer
(``tests/reference_swimmer.py``): mean surge speed, heading swing and sway swing of the
last period, the diagram at several steps and its step → 0 limit, with wall times.

    python bench/reference_swimmer.py [--duration 20] [--steps 200 400 800] [--surge-only]
        [--no-lateral-force] [--offset DEG] [--method Radau --rtol 1e-9]

The limit is the polynomial L + a·h + b·h² through the last three steps (the free
swimmer's scheme is first order with a large second-order part: the error ratios run
3.1, 2.7, 2.5 from T/200 to T/3200), or L + a·h through two.
"""

import argparse
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "tests"))

from fishdrake.scenario import load_scenario  # noqa: E402
from fishdrake.simulate import run, window_mean, window_peak  # noqa: E402
from reference_swimmer import simulate_swimmer  # noqa: E402

NAMES = ("mean speed [m/s]", "heading swing [rad]", "sway swing [m/s]", "mean heading [rad]")


def scenario_text(args, steps=None):
    fields = [f"duration_s: {args.duration}", f"swim: {{lateral_dynamics: {str(not args.surge_only).lower()}}}"]
    if args.no_lateral_force:
        fields.append("hydro: {lateral_reactive_force: false}")
    if args.offset:
        fields.append("drive: {amplitudes_deg: [17.6, 17, 39], phases_deg: [-23, -35, -30], frequency_hz: 0.75, "
                      f"offsets_deg: [{args.offset}, 0, 0]}}")
    if steps is not None:
        fields.append(f"driver: !SimulatedTail {{time_step_s: {1 / 0.75 / steps!r}, min_steps_per_period: {steps}}}")
    return "{" + ", ".join(fields) + "}"


def diagram_figures(result, period):
    t, swim = result.logs.time_s, result.logs["swim_state"]
    end = result.scenario.duration_s
    start = end - period

    def swing(column):
        return window_peak(t, swim[:, column], start, end, 1.0) - window_peak(t, swim[:, column], start, end, -1.0)

    return np.array([result.summary.steady_speed_m_s, swing(2), swing(4), window_mean(t, swim[:, 2], start, end)])


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--steps", type=int, nargs="+", default=[200, 400, 800], help="steps per period")
    parser.add_argument("--surge-only", action="store_true")
    parser.add_argument("--no-lateral-force", action="store_true", help="hydro.lateral_reactive_force: false")
    parser.add_argument("--offset", type=float, default=0.0, help="joint 1's offset [deg]")
    parser.add_argument("--method", default="BDF")
    parser.add_argument("--rtol", type=float, default=1e-7)
    args = parser.parse_args(argv)
    period = 1 / 0.75
    print(f"trevally_free {scenario_text(args)}")
    start = time.perf_counter()
    reference = simulate_swimmer(load_scenario(scenario_name="trevally_free", scenario_text=scenario_text(args)),
                                 method=args.method, rtol=args.rtol, atol=args.rtol * 1e-2)
    wall = time.perf_counter() - start
    expected = np.array([reference.mean_speed_m_s, reference.heading_swing_rad, reference.sway_swing_m_s,
                         reference.mean_heading_rad])
    print(f"reference ({args.method}, rtol {args.rtol:g}): {wall:.1f} s wall")
    print(f"  {'':>10}" + "".join(f"{name:>22}" for name in NAMES))
    print(f"  {'reference':>10}" + "".join(f"{value:>22.7g}" for value in expected))
    steps, rows = [], []
    for count in args.steps:
        start = time.perf_counter()
        result = run(load_scenario(scenario_name="trevally_free", scenario_text=scenario_text(args, count)))
        wall = time.perf_counter() - start
        figures = diagram_figures(result, period)
        steps.append(period / count)
        rows.append(figures)
        row = "".join(f"{value:>22.7g}" for value in figures)
        print(f"  {'T/' + str(count):>10}{row}   ({wall:.1f} s wall)")
        with np.errstate(divide="ignore", invalid="ignore"):
            relative = (figures - expected) / np.abs(expected)
        print(f"  {'vs ref':>10}" + "".join(f"{100 * value:>+21.4f}%" for value in relative))
    if len(rows) >= 2:
        h, values = np.array(steps[-3:]), np.array(rows[-3:])
        design = np.vstack([np.ones_like(h), h, h**2][:len(h)]).T
        limit = np.linalg.solve(design, values)[0]
        with np.errstate(divide="ignore", invalid="ignore"):
            relative = (limit - expected) / np.abs(expected)
        print(f"  {'h → 0':>10}" + "".join(f"{value:>22.7g}" for value in limit))
        print(f"  {'vs ref':>10}" + "".join(f"{100 * value:>+21.4f}%" for value in relative))


if __name__ == "__main__":
    main()
