"""Timing of the kinematic core for the trevally: one period's discretization (200 samples,
N = 3, Table 4.1 links) and one N = 3 link-length optimization (64 samples per period).

    python bench/kinematics.py [--repeats 21]

Prints the median (and min/max) wall-clock time of repeated runs (time.perf_counter).
"""

import argparse
import statistics
import time

from fishdrake.kinematics import discretize, period_times
from fishdrake.linkopt import optimize_link_lengths
from fishdrake.species import get_species
from fishdrake.tail_design import DEFAULT_LINK_LENGTHS_M


def timed(function, repeats):
    function()  # warm-up: imports, caches
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        result = function()
        samples.append(time.perf_counter() - start)
    return result, samples


def report(label, samples, unit=1e-3, unit_name="ms"):
    print(f"{label}: median {statistics.median(samples) / unit:.2f} {unit_name} "
          f"(min {min(samples) / unit:.2f}, max {max(samples) / unit:.2f}, {len(samples)} runs)")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=21, help="runs of the discretization (default 21)")
    parser.add_argument("--optimization-repeats", type=int, default=5, help="runs of the optimization (default 5)")
    args = parser.parse_args(argv)

    wave = get_species("trevally").wave
    times = period_times(wave, 200)
    chain, samples = timed(lambda: discretize(wave, DEFAULT_LINK_LENGTHS_M, times), args.repeats)
    report("discretize: trevally, 1 period, 200 samples, N = 3", samples)
    print(f"  mean S_sum {chain.mean_s_sum * 1e6:.2f} mm²")

    optimum, samples = timed(lambda: optimize_link_lengths(wave, 3, species_name="trevally"),
                             args.optimization_repeats)
    report("optimize_link_lengths: trevally, N = 3, 64 samples/period, SLSQP", samples, 1.0, "s")
    print(f"  lengths {', '.join(f'{v * 1e3:.2f}' for v in optimum.lengths_m)} mm, "
          f"S_sum {optimum.mean_s_sum_m2 * 1e6:.2f} mm², {optimum.evaluations} cost evaluations")


if __name__ == "__main__":
    main()
