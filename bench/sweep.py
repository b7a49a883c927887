"""Scaling of the Dask executor: a 24-point sweep (12 frequencies × 2 amplitudes) with 1
and 2 local worker processes, and the link-length study (all species, N = 2…6) on the
same clusters.

    python bench/sweep.py [--duration 20] [--time-step S] [--workers 1,2] [--repeats 3] [--skip-study]

For each worker count the bench starts one local cluster (its start-up is timed apart),
then runs the sweep ``--repeats`` times, each into a fresh results file in a temporary
folder (nothing is resumed). Times are time.perf_counter() around each call; the first
repeat includes the workers' Drake import, so the median is the steady figure. Scaling
efficiency is T(1 worker) / (N × T(N workers)) from the medians: 100 % is perfect
scaling. On a machine shared with other work the cores, not the executor, often set the
pace; the bench therefore also prints the load average after each sweep and the
executor's concurrency, Σ(each point's run time in its worker, diagram build included) /
wall time: N when N workers were busy all the time, whatever the points' speed.
"""

import argparse
import os
import statistics
import tempfile
import time

from fishdrake.executor import Executor
from fishdrake.scenario import Scenario, load_scenario
from fishdrake.study import link_study
from fishdrake.sweep import parse_parameter, run_sweep

GRID = ("frequency_hz=0.2:0.8:12", "amplitude_scale=0.5,1.0")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0, help="simulated seconds per sweep point (default 20)")
    parser.add_argument("--time-step", type=float, default=Scenario().driver.time_step_s,
                        help="plant time step [s] (default: the scenario default)")
    parser.add_argument("--species", default="trevally", help="species of the sweep (default trevally)")
    parser.add_argument("--workers", default="1,2", help="local worker counts to time (default 1,2)")
    parser.add_argument("--repeats", type=int, default=3, help="sweeps per worker count (default 3)")
    parser.add_argument("--skip-study", action="store_true", help="time only the sweeps")
    args = parser.parse_args(argv)
    counts = [int(w) for w in args.workers.split(",")]
    if any(n < 1 for n in counts) or args.repeats < 1:
        parser.error("--workers takes counts ≥ 1 (e.g. 1,2) and --repeats a count ≥ 1")
    print(f"machine: {os.cpu_count()} CPUs, load average {', '.join(f'{v:.2f}' for v in os.getloadavg())}")

    base = load_scenario(scenario_name=args.species, scenario_text=(
        f"{{duration_s: {args.duration}, driver: !SimulatedTail {{time_step_s: {args.time_step}}}}}"))
    parameters = [parse_parameter(text) for text in GRID]
    print(f"sweep: {' × '.join(GRID)} = 24 points, {args.species}, {args.duration:g} s simulated per point at "
          f"{args.time_step * 1e3:g} ms")
    sweep_medians, study_times = {}, {}
    for workers in counts:
        with Executor(workers, dashboard_address="127.0.0.1:0", announce=lambda line: None) as executor:
            start = time.perf_counter()
            executor.start()
            startup = time.perf_counter() - start
            times, concurrency = [], []
            print(f"  {workers} worker(s): cluster start {startup:.1f} s")
            for repeat in range(args.repeats):
                with tempfile.TemporaryDirectory() as folder:
                    start = time.perf_counter()
                    result = run_sweep(base, parameters, os.path.join(folder, "results.jsonl"), progress=False,
                                       executor=executor)
                    times.append(time.perf_counter() - start)
                assert result.complete, [r["error"] for r in result.failed]
                inside = sum(r["run_time_s"] for r in result.records)
                concurrency.append(inside / times[-1])
                print(f"    sweep {repeat + 1}: {times[-1]:.1f} s wall, points' run times in the workers {inside:.1f} s, "
                      f"concurrency {concurrency[-1]:.2f}, load average {os.getloadavg()[0]:.2f}", flush=True)
            sweep_medians[workers] = statistics.median(times)
            print(f"  {workers} worker(s): median {sweep_medians[workers]:.1f} s ({24 / sweep_medians[workers]:.2f} "
                  f"points/s), median concurrency {statistics.median(concurrency):.2f} of {workers}", flush=True)
            if not args.skip_study:
                start = time.perf_counter()
                designs = link_study(None, (2, 3, 4, 5, 6), executor=executor)
                study_times[workers] = time.perf_counter() - start
                print(f"  {workers} worker(s): link study, 3 species × N = 2…6 ({sum(r.fits for r in designs)} designs "
                      f"that fit, 32 samples/period, SNOPT ≤ 40 major iterations): {study_times[workers]:.1f} s")

    one = sweep_medians.get(1)
    for workers in counts:
        if one is not None and workers > 1:
            print(f"sweep scaling, 1 → {workers} workers: speed-up {one / sweep_medians[workers]:.2f}×, efficiency "
                  f"{one / (workers * sweep_medians[workers]):.0%}")
            if workers in study_times and 1 in study_times:
                print(f"link study scaling, 1 → {workers} workers: speed-up "
                      f"{study_times[1] / study_times[workers]:.2f}×, efficiency "
                      f"{study_times[1] / (workers * study_times[workers]):.0%}")


if __name__ == "__main__":
    main()
