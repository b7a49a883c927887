"""Wall time of the link-length study (all species, N = 2…6) and of a 13-point frequency
sweep with 1 and 2 worker processes.

    python bench/sweep.py [--duration 20] [--time-step S] [--skip-study]

Times are time.perf_counter() around one call each (no warm-up: a sweep's worker start-up
and Drake import are part of what a user waits for). Each sweep writes a fresh results
file in a temporary folder, so nothing is resumed.
"""

import argparse
import os
import tempfile
import time

from fishdrake.scenario import Scenario, load_scenario
from fishdrake.study import link_study
from fishdrake.sweep import parse_parameter, run_sweep


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0, help="simulated seconds per sweep point (default 20)")
    parser.add_argument("--time-step", type=float, default=Scenario().driver.time_step_s,
                        help="plant time step [s] (default: the scenario default)")
    parser.add_argument("--species", default="trevally", help="species of the sweep (default trevally)")
    parser.add_argument("--skip-study", action="store_true", help="time only the sweeps")
    parser.add_argument("--workers", default="1,2", help="worker counts to time (default 1,2)")
    args = parser.parse_args(argv)
    print(f"machine: {os.cpu_count()} CPUs")

    if not args.skip_study:
        start = time.perf_counter()
        results = link_study(None, (2, 3, 4, 5, 6))
        elapsed = time.perf_counter() - start
        designs = sum(r.fits for r in results)
        print(f"link study, 3 species × N = 2…6 ({designs} designs that fit, 32 samples/period, SNOPT ≤ 40 "
              f"major iterations): {elapsed:.1f} s")
        for r in results:
            if r.fits:
                print(f"  {r.species:10s} N = {r.num_links}: {r.wall_time_s:5.1f} s ({r.solver_status})")

    base = load_scenario(scenario_name=args.species, scenario_text=(
        f"{{duration_s: {args.duration}, driver: !SimulatedTail {{time_step_s: {args.time_step}}}}}"))
    frequencies = parse_parameter("frequency_hz=0.2:0.8:13")
    for workers in (int(w) for w in args.workers.split(",")):
        with tempfile.TemporaryDirectory() as folder:
            start = time.perf_counter()
            result = run_sweep(base, [frequencies], os.path.join(folder, "results.jsonl"), workers=workers,
                               progress=False)
            elapsed = time.perf_counter() - start
        simulated = sum(r["result"]["wall_time_s"] for r in result.records)
        print(f"13-point frequency sweep, {args.species}, {args.duration:g} s simulated per point at "
              f"{args.time_step * 1e3:g} ms, {workers} worker process(es): {elapsed:.1f} s wall "
              f"(sum of the points' own simulation times {simulated:.1f} s)")


if __name__ == "__main__":
    main()
