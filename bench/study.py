"""Wall time of the link study with its validation: `fishdrake study links --n-links 2:6
--validate --workers 2` (all species; at the default 61 mm minimum joint pitch 9 designs fit,
N = 2…4, each with its front, its budget point, its speed optimum and a second round seeded
from N − 1; every optimum run in the swim diagram, tethered and free), the issue-28 target being under 90 s on a
2-core machine (issue 19's was 60 s for the 12 designs of the 46.5 mm pitch).

    python bench/study.py [--n-links 2:6] [--workers 2] [--repeats 1] [--checkout DIR] [-- EXTRA ARGS]

Each repeat runs the command in a fresh output folder (nothing is resumed) as a subprocess
and times it with time.perf_counter(). It then reads the folder's stores: the solves' and
the validation runs' own run times (summed over the workers: the compute each phase took),
how many optima reached a solution status and, with --validate, how many the swim diagram
confirmed within 5 %: tethered on thrust and the rig's speed, free on the swimming speed. ``--checkout DIR`` runs another source tree of fishdrake (e.g. an older commit
extracted with `git archive COMMIT | tar -x -C DIR`) with this interpreter, for a
before/after on the same machine; its phases are then not read (an older study keeps no
stores) and only the wall time is printed. The load average is printed with each run: on a
machine shared with other work the cores, not the study, often set the pace.
"""

import argparse
import json
import os
import pathlib
import statistics
import subprocess
import sys
import tempfile
import time


def _statuses(folder):
    """(optima whose solve reached a solution status, optima) from ``folder``'s designs.json."""
    path = folder / "designs.json"
    if not path.exists():
        return None, None
    rows = json.loads(path.read_text())["designs"]
    optima = [r for r in rows if r.get("objective")]  # the wave-following rows are no solve's
    return sum(bool(r["solver_success"]) for r in optima), len(optima)


def _phases(folder):
    """(solve seconds, validation seconds, confirmed, validated) from the stores in ``folder``."""
    def times(name):
        path = folder / name
        if not path.exists():
            return None
        return sum(json.loads(line).get("run_time_s") or 0.0 for line in path.read_text().splitlines() if line.strip())

    confirmed = validated = free = None
    report = folder / "validation.json"
    if report.exists():
        rows = json.loads(report.read_text())["validations"]
        validated = len(rows)
        confirmed = sum(abs(r["thrust_error_percent"]) <= 5 and abs(r["speed_error_percent"]) <= 5 for r in rows)
        if any(r.get("free_speed_error_percent") is not None for r in rows):
            free = sum(r.get("free_speed_error_percent") is not None and abs(r["free_speed_error_percent"]) <= 5
                       for r in rows)
    return times("designs.jsonl"), times("validations.jsonl"), confirmed, validated, free


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    argv = argv[:argv.index("--")] if "--" in argv else argv
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-links", default="2:6")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--checkout", help="another fishdrake source tree to time (default: the installed one)")
    parser.add_argument("--no-validate", action="store_true", help="time the solves only")
    args = parser.parse_args(argv)
    env = dict(os.environ)
    if args.checkout:
        env["PYTHONPATH"] = str(pathlib.Path(args.checkout).resolve()) + os.pathsep + env.get("PYTHONPATH", "")
    command = [sys.executable, "-m", "fishdrake.cli", "study", "links", "--n-links", args.n_links,
               "--workers", str(args.workers), "--quiet", *([] if args.no_validate else ["--validate"]), *extra]
    print(f"machine: {os.cpu_count()} CPUs; command: fishdrake {' '.join(command[3:])}"
          + (f" (source {args.checkout})" if args.checkout else ""))
    walls = []
    for repeat in range(args.repeats):
        with tempfile.TemporaryDirectory(prefix="fishdrake-bench-study-") as tmp:
            folder = pathlib.Path(tmp)
            start = time.perf_counter()
            # Run from the temporary folder: ``python -m`` puts the working directory first on
            # sys.path, so from a checkout's root it would import that tree, not --checkout's.
            done = subprocess.run([*command, "--out", str(folder / "out")], env=env, capture_output=True, text=True,
                                  cwd=folder)
            wall = time.perf_counter() - start
            if done.returncode != 0:
                print(done.stderr[-2000:], file=sys.stderr)
                raise SystemExit(f"the study failed (exit {done.returncode})")
            walls.append(wall)
            solves, runs, confirmed, validated, free = _phases(folder / "out")
            solved, optima = _statuses(folder / "out")
            load = ", ".join(f"{v:.2f}" for v in os.getloadavg())
            line = f"  repeat {repeat + 1}: {wall:.1f} s wall (load average {load})"
            if solves is not None:
                line += f"; solves {solves:.1f} s and validation runs {runs or 0.0:.1f} s of worker time"
            if optima:
                line += f"; {solved}/{optima} optima with a solution status"
            if validated:
                line += f"; {confirmed}/{validated} optima within 5 % in the tethered swim diagram (thrust, rig speed)"
            if free is not None:
                line += f", {free}/{validated} in the free one (speed)"
            print(line)
    median = statistics.median(walls)
    print(f"median wall time {median:.1f} s over {len(walls)} run(s); target < 90 s (issue 28)")
    print(json.dumps(dict(bench="study", n_links=args.n_links, workers=args.workers, wall_s=walls,
                          median_wall_s=median, checkout=args.checkout)))


if __name__ == "__main__":
    main()
