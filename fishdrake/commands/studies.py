"""``fishdrake sweep``, ``fishdrake study links`` and ``fishdrake analyze``: the studies."""

import argparse
import datetime
import json
import pathlib
import sys

import numpy as np

from fishdrake.atomic_io import write_json_atomic
from fishdrake import plausibility
from fishdrake.species import DEFAULT_SPECIES, SPECIES_NAMES
from fishdrake.commands.options import add_executor_arguments
from fishdrake.study.answer import RECOMMENDATION_OBJECTIVES


def _stamp():
    return datetime.datetime.now().strftime("%Y%m%d-%H%M%S")


def _positive_duration(value, flag="--duration"):
    if value is not None and (not np.isfinite(value) or value <= 0):
        raise ValueError(f"{flag} {value!r} must be a positive number of seconds")


# ----------------------------------------------------------------------------- sweep


def sweep_base_scenario(args):
    """The base scenario, resolved from --scenario, --scenario-name and --species as
    ``fishdrake simulate`` resolves them (``commands.simulation._load``)."""
    from fishdrake.commands.simulation import _load
    from fishdrake.sweep import caudal_only_scenario

    _positive_duration(args.duration)
    overrides = {} if args.time_step is None else {"driver": {"time_step_s": args.time_step}}
    base = _load(args, args.species or DEFAULT_SPECIES, overrides=overrides)
    if args.caudal_only:
        base = caudal_only_scenario(base)
    return base


def executor_from_args(args):
    """The ``fishdrake.executor.Executor`` that ``--workers`` / ``--scheduler`` name (see
    ``add_executor_arguments``), both checked before any work starts."""
    from fishdrake.executor import Executor

    if args.scheduler is not None and args.workers is not None:
        raise ValueError("give --workers (a local cluster) or --scheduler (an existing one), not both")
    if args.workers is not None and args.workers < 0:
        raise ValueError(f"--workers {args.workers} must be ≥ 0 (0: in this process; default: one per core)")
    return Executor(args.workers, args.scheduler, allow_plain_tcp=_allow_plain_tcp(args))


def _allow_plain_tcp(args):
    """``--allow-plain-tcp`` given: True; else None (the executor's default, which reads
    ``FISHDRAKE_ALLOW_PLAIN_TCP``)."""
    return True if getattr(args, "allow_plain_tcp", False) else None


def run_sweep_command(args):
    """``fishdrake sweep``: parses the ``--param`` grid, checks every point as ``simulate`` checks a
    run, and runs the points on the executor into ``--out`` (resumable). Returns the exit status."""
    from fishdrake.sweep import check_point, grid_scenarios, parse_parameter

    if not args.param:
        raise ValueError("give at least one --param PATH=START:STOP:COUNT (e.g. frequency_hz=0.2:0.8:13)")
    from fishdrake.report import output_folder

    executor = executor_from_args(args)
    parameters = [parse_parameter(text) for text in args.param]
    base = sweep_base_scenario(args)
    if args.min_periods < 0:
        raise ValueError(f"--min-periods {args.min_periods} must be ≥ 0 whole periods")

    def check(scenario):  # every point's run, as simulate checks it
        check_point(scenario, args.min_periods)

    # Every point's value and run checked before anything is written.
    points, scenarios = grid_scenarios(base, parameters, check, progress=not args.quiet)
    label = "caudal-only (θ3 alone, Fig. 5.2 set-up)" if args.caudal_only else base.species
    names = "-".join(p.path.replace(".", "_") for p in parameters)
    # The default folder is stamped, so a later sweep never resumes into an unrelated one;
    # resuming is `--out` the folder the first run named.
    default = pathlib.Path("runs") / f"sweep-{label.split()[0]}-{names}-{_stamp()}"
    with output_folder(args.out if args.out is not None else default) as out:
        return _sweep_into(args, executor, base, parameters, scenarios, label, out)


def _sweep_into(args, executor, base, parameters, scenarios, label, out):
    from fishdrake.sweep import format_sweep, plot_sweep, read_results, run_sweep

    results_path = out / "results.jsonl"
    try:
        with executor:
            result = run_sweep(base, parameters, results_path, progress=not args.quiet, executor=executor,
                               band=args.band, min_periods=args.min_periods)
    except KeyboardInterrupt:
        done = len(read_results(results_path))
        print(f"fishdrake sweep: interrupted; {done} finished point(s) are in {results_path} (and its .csv); "
              f"rerun the same command with --out {out} to compute the rest", file=sys.stderr)
        return 130
    durations = sorted({s.duration_s for s in scenarios})
    per_point = f"{durations[0]:g} s" if len(durations) == 1 else f"{durations[0]:g}–{durations[-1]:g} s"
    title = (f"sweep of {', '.join(p.path for p in parameters)}: {label}, {per_point} per point, "
             f"{base.coupling}, thrust form '{base.hydro.thrust_form}'")
    print(format_sweep(result, title=title))
    failed = len(result.failed)
    print(f"{len(result.computed)} points computed{f' ({failed} failed)' if failed else ''} in "
          f"{result.wall_time_s:.1f} s {executor.describe()}; {result.skipped} found in {results_path}")
    plot = plot_sweep(result, out / "sweep.png", title=title)
    print(f"wrote {', '.join(str(p) for p in [results_path, *result.table_paths, plot])}")
    if failed:
        print(f"fishdrake sweep: {failed} point(s) failed (see the table's error column); rerun the same "
              f"command with --out {out} to try them again", file=sys.stderr)
        return 1
    return 0


# ----------------------------------------------------------------------------- study


def parse_link_range(text, flag="--n-links"):
    """'2:6' → (2, 3, 4, 5, 6); '3' → (3,); '2,4' → (2, 4): link counts."""
    try:
        if ":" in text:
            low, high = (int(v) for v in text.split(":"))
            counts = tuple(range(low, high + 1))
        else:
            counts = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"{flag} {text!r}: use LOW:HIGH (e.g. 2:6) or a list (e.g. 2,3,5)") from None
    if not counts or min(counts) < 1:
        raise ValueError(f"{flag} {text!r}: link counts must be integers ≥ 1 (LOW:HIGH with LOW ≤ HIGH)")
    return counts


def parse_factor_range(text, flag="--frequency-factors"):
    """'0.5:2' → (0.5, 2.0): multiples of the species' frequency, 0 < LOW ≤ 1 ≤ HIGH."""
    try:
        low, high = (float(v) for v in text.split(":"))
    except ValueError:
        raise ValueError(f"{flag} {text!r}: use LOW:HIGH, multiples of the species' frequency (e.g. 0.5:2)") from None
    if not (np.isfinite(low) and np.isfinite(high) and 0 < low <= 1 <= high):
        raise ValueError(f"{flag} {text!r}: need 0 < LOW ≤ 1 ≤ HIGH (multiples of the species' frequency)")
    return low, high


def _study_links_options(args):
    """The link study's options from the command line, every value checked before any work."""
    from fishdrake.study import (DEFAULT_IDLE_JOINT_RAD, DEFAULT_LINE_MARGIN, DEFAULT_MAJOR_ITERATIONS,
                                 DEFAULT_MIN_JOINT_PITCH_M, DEFAULT_S_SUM_BUDGET_FACTOR, ServoLimits)

    if args.links is not None:
        raise ValueError(f"--links {args.links!r}: --links is link lengths in mm (as in `fishdrake waves`); give "
                         f"link counts with --n-links (e.g. --n-links 2:6)")
    counts = parse_link_range(args.n_links)
    from fishdrake.tail_design import MIN_LINK_LENGTH_M, TAIL_LENGTH_M

    if min(counts) * MIN_LINK_LENGTH_M > TAIL_LENGTH_M * (1 + 1e-12):  # refused before a cluster starts
        fit = int(TAIL_LENGTH_M // MIN_LINK_LENGTH_M)
        raise ValueError(f"--n-links {args.n_links}: {min(counts)} links of at least {MIN_LINK_LENGTH_M * 1e3:.1f} mm "
                         f"(the XM430) need {min(counts) * MIN_LINK_LENGTH_M * 1e3:.1f} mm, but the tail is "
                         f"{TAIL_LENGTH_M * 1e3:.2f} mm long: at most {fit} links fit (e.g. --n-links 2:{fit})")
    names = SPECIES_NAMES if args.species is None else (args.species,)
    for name in names:
        if name not in SPECIES_NAMES:
            raise ValueError(f"unknown species {name!r}; choose one of {', '.join(SPECIES_NAMES)}")
    if args.frequency is not None and (not np.isfinite(args.frequency) or args.frequency <= 0):
        raise ValueError(f"--frequency {args.frequency!r} must be a positive number of Hz")
    if args.samples < 8:
        raise ValueError(f"--samples {args.samples} must be ≥ 8 per period")
    if args.iterations is not None and args.iterations < 1:
        raise ValueError(f"--iterations {args.iterations} must be ≥ 1")
    factors = parse_factor_range(args.frequency_factors)
    plausibility.check_heading_limit_deg(args.max_heading, "--max-heading")
    _positive_duration(args.validation_duration, "--validation-duration")
    if not np.isfinite(args.line_margin) or not 0 <= args.line_margin < 100:
        raise ValueError(f"--line-margin {args.line_margin!r}: the share of the motor line left unused must be in "
                         f"[0, 100) per cent (default {DEFAULT_LINE_MARGIN * 100:g})")
    if not np.isfinite(args.min_pitch) or args.min_pitch < 46.5:
        raise ValueError(f"--min-pitch {args.min_pitch!r} mm: the minimum joint pitch must be ≥ 46.5 mm, the XM430's "
                         f"case length (default {DEFAULT_MIN_JOINT_PITCH_M * 1e3:g} mm)")
    if not np.isfinite(args.s_sum_budget) or args.s_sum_budget <= 1:
        raise ValueError(f"--s-sum-budget {args.s_sum_budget!r}: the budget is a multiple > 1 of the S_sum optimum's "
                         f"S_sum at each N (default {DEFAULT_S_SUM_BUDGET_FACTOR:g})")
    if not np.isfinite(args.idle_threshold) or not 0 <= args.idle_threshold < 90:
        raise ValueError(f"--idle-threshold {args.idle_threshold!r}: a joint moving less than this many degrees is "
                         f"idle; must be in [0, 90) (default {np.rad2deg(DEFAULT_IDLE_JOINT_RAD):g})")
    options = dict(limits=ServoLimits(line_margin=args.line_margin / 100), frequency_hz=args.frequency,
                   samples=args.samples, min_link_length_m=args.min_pitch * 1e-3,
                   s_sum_budget_factor=args.s_sum_budget,
                   virtual_mass_kg_m=args.virtual_mass, frequency_factors=factors,
                   max_heading_rad=float(np.deg2rad(args.max_heading)),
                   max_iterations=DEFAULT_MAJOR_ITERATIONS if args.iterations is None else args.iterations)
    if args.no_front:
        options.update(pareto_fractions=(), speed_design=False)
    return names, counts, options


def _validation_options(args):
    """validate_study's options from the command line (also the key of its stored runs)."""
    return dict(hydro=None, virtual_mass_kg_m=args.virtual_mass, duration_s=args.validation_duration,
                time_step_s=None)


def _study_links_run(args, names, counts, options, out, executor):
    """The solves (a bar in solves) and the validation runs, each stored in ``out`` as it
    finishes. Returns the results (validated where asked)."""
    from tqdm import tqdm

    from fishdrake.study import DEFAULT_PARETO_FRACTIONS, link_study, solve_count, validate_study
    from fishdrake.study.solve import DEFAULT_BUDGET_RANDOM_STARTS, DEFAULT_RANDOM_STARTS
    from fishdrake.study.solve import polishes

    per_design = solve_count(options.get("pareto_fractions", DEFAULT_PARETO_FRACTIONS),
                             options.get("speed_design", True), polished=polishes(options),
                             budget=options.get("s_sum_budget_factor") is not None,
                             starts=options.get("random_starts_per_point", DEFAULT_RANDOM_STARTS),
                             budget_starts=options.get("budget_random_starts", DEFAULT_BUDGET_RANDOM_STARTS))
    with tqdm(total=len(names) * len(counts) * per_design, desc="link study", unit="solve", file=sys.stderr,
              disable=args.quiet, dynamic_ncols=True) as bar:
        results = link_study(names, counts, solve_progress=bar, executor=executor, store=out / "designs.jsonl",
                             **options)
    if args.validate:
        total = sum(len(r.designs) for r in results if r.fits)
        with tqdm(total=total, desc="swim-diagram validation", unit="run", file=sys.stderr,
                  disable=args.quiet) as bar:
            validate_study(results, progress=bar, executor=executor, store=out / "validations.jsonl",
                           **_validation_options(args))
    return results


def _study_links_report(args, results, out, options, partial=False):
    """Tables on stdout, the plots and the designs' files in ``out``."""
    from fishdrake.study import format_study, plot_front, plot_study, write_outputs

    limits, factors = options["limits"], options["frequency_factors"]
    frequency = "each species' drive frequency" if args.frequency is None else f"{args.frequency:g} Hz"
    title = (f"link-length study under the XM430-W350 limits (stall {limits.torque_nm} N·m, no-load "
             f"{limits.speed_rad_s:.2f} rad/s, {limits.line_margin * 100:g} % of the motor line left as margin) at "
             f"{frequency}; pinned base, joint pitch ≥ {args.min_pitch:g} mm, S_sum budget {args.s_sum_budget:g} × "
             f"the S_sum optimum, {args.samples} samples per period")
    if partial:
        title = "PARTIAL (interrupted: finished designs only) " + title
    print(format_study(results, title=title, idle_threshold_rad=float(np.deg2rad(args.idle_threshold)),
                       objective=args.recommend))
    for r in results:
        if r.fits:
            print(f"{r.species}, N = {r.num_links}: {r.solver} {r.solver_status}, "
                  f"{sum(d.solver_success for d in r.designs)}/{len(r.designs)} solves with a solution status, "
                  f"{r.wall_time_s:.1f} s")
    for r in results:
        if r.fits and r.warning:
            print(f"warning: {r.warning}", file=sys.stderr)
    files = write_outputs(results, out, partial=partial)
    if results:
        files.append(plot_study(results, out / "link_study.png", limits, title=title))
    if any(r.front for r in results if r.fits):
        files.append(plot_front(results, out / "link_front.png",
                                title=f"S_sum against thrust where the servos bind ({frequency} × "
                                      f"{factors[0]:g}–{factors[1]:g} allowed)"))
    print(f"wrote {', '.join(str(p) for p in files)}")


def run_study_links(args):
    """``fishdrake study links``: the link-count study under the servos' limits into its output
    folder (resumable). Returns the exit status."""
    from fishdrake.report import output_folder

    names, counts, options = _study_links_options(args)
    executor = executor_from_args(args)
    with output_folder(args.out if args.out is not None else pathlib.Path("runs") / f"study-links-{_stamp()}") as out:
        return _study_links_into(args, names, counts, options, executor, out)


def _study_links_into(args, names, counts, options, executor, out):
    """The study into the checked folder ``out``: stored as it goes, reported at the end or on Ctrl-C."""
    from fishdrake.study import stored_study

    try:
        with executor:
            results = _study_links_run(args, names, counts, options, out, executor)
    except KeyboardInterrupt:
        results = stored_study(out, names, counts, options, _validation_options(args))
        runs = sum(d.validation is not None for r in results if r.fits for d in r.designs)
        print(f"fishdrake study links: interrupted; {len(results)} finished design(s) are in "
              f"{out / 'designs.jsonl'} and {runs} validation run(s) in {out / 'validations.jsonl'}; "
              f"rerun the same command with --out {out} to compute the rest", file=sys.stderr)
        _study_links_report(args, results, out, options, partial=True)
        return 130
    _study_links_report(args, results, out, options)
    return 0


# ----------------------------------------------------------------------------- analyze


def run_analyze(args):
    """``fishdrake analyze RUN_FOLDER``: the thesis's semi-empirical analysis (§5.1) of a rig run's
    folder, printed and written as ``analysis.json`` and ``analysis.png`` beside the run."""
    from fishdrake.analysis import analysis_rows, analyze_run, plot_analysis
    from fishdrake.report import format_key_values

    folder = pathlib.Path(args.run_folder)
    if not folder.is_dir():
        raise ValueError(f"{folder} is not a folder; give a run folder written by hw/run_tail.py")
    result = analyze_run(folder, laser_csv=args.laser, virtual_mass_kg_m=args.virtual_mass)
    print(f"fishdrake analyze: {folder} ({result.species}), semi-empirical method of thesis §5.1")
    print(format_key_values(analysis_rows(result)))
    if not args.no_write:
        write_json_atomic(folder / "analysis.json", result.as_dict(), indent=2, default=float)
        plot_analysis(result, folder / "analysis.png")
        print(f"wrote {folder / 'analysis.json'} and {folder / 'analysis.png'}")
    return 0


# ----------------------------------------------------------------------------- register


def register(subparsers):
    """Adds ``sweep``, ``study links`` and ``analyze`` to the ``fishdrake`` subparsers."""
    _register_sweep(subparsers)
    _register_study(subparsers)
    _register_analyze(subparsers)


def _register_sweep(subparsers):
    sweep = subparsers.add_parser(
        "sweep", help="sweep scenario parameters on a Dask cluster (thrust, speed, tracking)",
        description="Run the swim diagram over a grid of scenario parameters on Dask worker processes (a local "
                    "cluster, one worker per core, or an existing cluster with --scheduler), resuming from the "
                    "results file of an interrupted sweep.")
    sweep.add_argument("--species", default=None,
                       help=f"a shipped scenario: one of {', '.join(SPECIES_NAMES)} (default {DEFAULT_SPECIES}; "
                            "not with --scenario or --scenario-name)")
    sweep.add_argument("--param", action="append", default=[], metavar="PATH=START:STOP:COUNT",
                       help="a scenario field by dotted path and its values: START:STOP:COUNT, V1,V2,... or a "
                            "YAML list; repeat for a grid (e.g. frequency_hz=0.2:0.8:13, amplitude_scale=0.2:1.0:5, "
                            "species=trevally,boxfish, caudal_amplitude_deg=10:40:7 with --caudal-only)")
    sweep.add_argument("--band", action="store_true",
                       help="each point with its prediction band (the run under each calibration and model choice: "
                            "about 8 more runs a point)")
    sweep.add_argument("--caudal-only", action="store_true",
                       help="the thesis's Fig. 5.2 set-up: θ3 alone at 30°, θ1 = θ2 = 0, 0.55 Hz")
    add_executor_arguments(sweep)
    sweep.add_argument("--duration", type=float, help="simulated time per point [s] (default: the scenario's)")
    sweep.add_argument("--time-step", type=float, help="plant time step [s] (default: the scenario's)")
    sweep.add_argument("--min-periods", type=int, default=5, metavar="N",
                       help="whole drive periods after the ramp every point's duration must hold (default 5: what "
                            "a summary averages over, as simulate requires; a point with fewer averages fewer, and "
                            "its record's window_periods says how many)")
    sweep.add_argument("--scenario", help="scenario YAML file (default: the shipped species scenarios)")
    sweep.add_argument("--scenario-name", help="child of the scenario file to load (without --scenario: a shipped "
                                               "one, e.g. trevally_free)")
    sweep.add_argument("--out", help="folder for results.jsonl, results.csv (.parquet with pyarrow), sweep.png "
                                     "and the run record (default runs/sweep-…-<time>); rerun with the same folder to "
                                     "resume")
    sweep.add_argument("--quiet", action="store_true", help="no progress bar")
    sweep.set_defaults(func=run_sweep_command)


def _register_study(subparsers):
    study = subparsers.add_parser("study", help="design studies (links: link lengths under the servo limits)")
    study_sub = study.add_subparsers(dest="study", metavar="STUDY")
    links = study_sub.add_parser(
        "links", help="optimize link lengths and joint harmonics for N links under the servos' limits",
        description="For each species and N: the S_sum-optimal wave-following chain, the best chain the "
                    "XM430-W350 servos can drive, and the front of S_sum against thrust with the drive (amplitudes, "
                    "phases, frequency) free, each with the constraints that bind (MathematicalProgram with SNOPT; "
                    "torques from the closed-form planar inverse dynamics under the hydrodynamic loads, checked "
                    "against MultibodyPlant in the tests).")
    links.add_argument("--species", default=None, help=f"one of {', '.join(SPECIES_NAMES)} (default: all)")
    links.add_argument("--n-links", default="2:6", metavar="COUNTS",
                       help="numbers of links N, LOW:HIGH or a list (default 2:6)")
    links.add_argument("--links", default=None, help=argparse.SUPPRESS)  # lengths in mm elsewhere: refused here
    links.add_argument("--frequency", type=float, help="drive frequency [Hz] (default: each species')")
    links.add_argument("--frequency-factors", default="0.5:2", metavar="LOW:HIGH",
                       help="the thrust and speed designs' frequency range, × the species' frequency (default 0.5:2)")
    links.add_argument("--max-heading", type=float, default=75.0,
                       help="every link within ± this angle of the body axis [deg] (default 75)")
    links.add_argument("--samples", type=int, default=32, help="samples per period (default 32)")
    links.add_argument("--iterations", type=int, default=None,
                       help="SNOPT major-iteration limit (default: fishdrake.study.DEFAULT_MAJOR_ITERATIONS, 300)")
    links.add_argument("--virtual-mass", type=float, help="Lighthill virtual mass m [kg/m] (default: the joint "
                       "fit of one coefficient for every species, as simulate uses)")
    links.add_argument("--line-margin", type=float, default=10.0, metavar="PERCENT",
                       help="share of the XM430's torque–speed line every design leaves unused, for a warm servo or "
                            "a sagging supply [%%] (default 10)")
    links.add_argument("--min-pitch", type=float, default=61.0, metavar="MM",
                       help="minimum joint pitch, axis to axis [mm] (default 61: the 46.5 mm case and half its "
                            "28.5 mm width for the hinge; ≥ 46.5)")
    links.add_argument("--s-sum-budget", type=float, default=1.5, metavar="FACTOR",
                       help="the recommendation's biomimicry budget: S_sum ≤ FACTOR × the S_sum optimum at each N "
                            "(default 1.5)")
    links.add_argument("--recommend", default="thrust", choices=RECOMMENDATION_OBJECTIVES,
                       help="what the recommended design of each N maximizes within the S_sum budget: the Lighthill "
                            "thrust (default), the free swimming speed, the speed per electrical watt of the servos "
                            "(speed_per_watt, docs/energy.md) or the least S_sum")
    links.add_argument("--idle-threshold", type=float, default=3.0, metavar="DEG",
                       help="a joint moving less than this is idle: the design is in effect a smaller tail "
                            "(default 3°)")
    links.add_argument("--no-front", action="store_true",
                       help="only the S_sum designs (no thrust front, no speed optimum)")
    links.add_argument("--validate", action="store_true",
                       help="run every optimum in the swim diagram, tethered (simulate.run: thrust and the rig's speed) "
                            "and free swimming (settled: the swimming speed), and compare with the study")
    links.add_argument("--validation-duration", type=float, default=60.0,
                       help="simulated time of each validation run [s] (default 60)")
    add_executor_arguments(links)
    links.add_argument("--out", help="folder for designs.csv/.json, validation.json, the plots and the stores of "
                                     "finished solves and runs (default runs/study-links-…); rerun with the same "
                                     "folder to resume")
    links.add_argument("--quiet", action="store_true", help="no progress bar")
    links.set_defaults(func=run_study_links)
    study.set_defaults(func=lambda args: (study.print_help(), 2)[1])


def _register_analyze(subparsers):
    analyze = subparsers.add_parser(
        "analyze", help="semi-empirical Lighthill thrust and speed of a rig run (thesis §5.1)",
        description="From a run folder of hw/run_tail.py: the tip velocity, the Lighthill mean thrust from it, "
                    "the measured mean thrust, and the forward speed each implies (eq. 22–28).")
    analyze.add_argument("run_folder", metavar="RUN_FOLDER", help="a folder written by hw/run_tail.py")
    analyze.add_argument("--laser", help="the laser's tip-displacement CSV (default: the tip from the measured "
                                         "joint angles)")
    analyze.add_argument("--virtual-mass", type=float, help="Lighthill virtual mass m [kg/m] (default: the "
                         "species' fitted value, as simulate uses; eq. 21 if it has none)")
    analyze.add_argument("--no-write", action="store_true", help="print only; write no analysis.json / .png")
    analyze.set_defaults(func=run_analyze)
