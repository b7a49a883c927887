"""``fishdrake simulate`` and ``fishdrake table``: the swim diagram against Table 5.1."""

import dataclasses
import datetime
import json
import pathlib

import numpy as np

from fishdrake.report import format_table
from fishdrake.scenarios import default_path as default_scenarios_path
from fishdrake.scenarios import names as scenario_names
from fishdrake.species import DEFAULT_SPECIES, SPECIES_NAMES, get_species
from fishdrake.tail_design import BODY_LENGTH_M


def _relative(ours, theirs):
    if theirs is None or theirs == 0 or not np.isfinite(ours):
        return None
    return 100.0 * (ours - theirs) / abs(theirs)


def load_scenario(*args, **kwargs):
    from fishdrake.scenario import load_scenario as load  # pydrake: only when a command runs

    return load(*args, **kwargs)


def _load(args, species, child=None):
    overrides = {}
    if getattr(args, "duration", None) is not None:
        overrides["duration_s"] = args.duration
    if getattr(args, "virtual_mass", None) is not None:
        overrides["hydro"] = {"virtual_mass_kg_m": args.virtual_mass}
    text = json.dumps(overrides)
    if args.scenario:
        return load_scenario(args.scenario, child or args.scenario_name, text)
    # Without --scenario, --scenario-name (or --species) picks a shipped scenario.
    return load_scenario(scenario_name=child or getattr(args, "scenario_name", None) or species, scenario_text=text)


def summary_rows(summary):
    """(quantity, ours, thesis, difference %) in the thesis's units. "[fitted]" marks the
    figure the scenario's virtual mass was fitted to; every other figure is predicted."""
    ref = get_species(summary.species).reference
    comparable = not ref.note  # the boxfish's printed max/min cannot be compared
    fitted = " [fitted]" if summary.virtual_mass_source == "scenario" else ""
    if summary.coupling == "free":  # the fit is tethered; a free body's mean force balances its drag
        first = ("mean force on the body (mN), free: balances its drag", summary.mean_thrust_n * 1e3, None, None)
    else:
        first = (f"mean thrust (mN){fitted}", summary.mean_thrust_n * 1e3, ref.mean_thrust_mN,
                 _relative(summary.mean_thrust_n * 1e3, ref.mean_thrust_mN))
    rows = [
        first,
        ("sensed max thrust (mN)", summary.sensed_max_thrust_n * 1e3, ref.max_thrust_mN if comparable else None,
         _relative(summary.sensed_max_thrust_n * 1e3, ref.max_thrust_mN) if comparable else None),
        ("sensed min thrust (mN)", summary.sensed_min_thrust_n * 1e3, ref.min_thrust_mN if comparable else None,
         _relative(summary.sensed_min_thrust_n * 1e3, ref.min_thrust_mN) if comparable else None),
        ("  raw reaction max / min (mN)", f"{summary.max_thrust_n * 1e3:.1f} / {summary.min_thrust_n * 1e3:.1f}",
         None, None),
        ("  sensed mean (mN)", summary.sensed_mean_thrust_n * 1e3, None, None),
        ("Lighthill mean thrust (mN)", summary.mean_lighthill_thrust_n * 1e3, None, None),
        ("steady forward speed (cm/s)", summary.steady_speed_m_s * 100, ref.forward_speed_cm_s,
         _relative(summary.steady_speed_m_s * 100, ref.forward_speed_cm_s)),
        (f"  in body lengths/s (L = {BODY_LENGTH_M * 1e3:.0f} mm)", summary.speed_body_lengths_s, None, None),
        ("  within-cycle swing, peak to peak (cm/s)", summary.speed_oscillation_m_s * 100, None, None),
        ("  eq. (28) from the mean thrust (cm/s)", summary.speed_from_mean_thrust_m_s * 100, None, None),
        ("Strouhal number St = f·A_pp/U", summary.strouhal_number, None, None),
    ]
    thesis_errors = (0.86, 1.76, 4.25)  # §3.2.1, Fig. 3.8 (the thesis does not name the species)
    for i, (amp, lag, rms) in enumerate(zip(summary.amplitude_error_percent, summary.phase_lag_deg,
                                            summary.tracking_error_percent)):
        thesis = thesis_errors[i] if i < 3 else None
        if not np.isfinite(amp):  # a joint the drive leaves still
            rows.append((f"joint {i + 1} amplitude error (%)", "still", thesis, None))
            continue
        rows.append((f"joint {i + 1} amplitude error (%)", amp, thesis, None))
        rows.append((f"joint {i + 1} phase lag (deg) / RMS error (%)", f"{lag:.1f} / {rms:.1f}", None, None))
    return rows


def print_summary(result, first_principles=None):
    s, sc = result.summary, result.scenario
    print(f"fishdrake simulate: {s.species}, {sc.trajectory} drive, {s.coupling} coupling, "
          f"thrust form '{s.thrust_form}', virtual mass m = {s.virtual_mass_kg_m:.3f} kg/m")
    print(f"simulated {s.duration_s:g} s in {s.wall_time_s:.1f} s wall ({s.duration_s / s.wall_time_s:.1f}× real time); "
          f"window {s.window_s[0]:.2f}–{s.window_s[1]:.2f} s")
    if s.path == "periodic":
        print(f"periodic path: the tail was simulated for {s.tail_simulated_s:.2f} s, until a period repeated the "
              "one before it; the rest of the run is that period repeated and the swim dynamics are integrated "
              "over all of it (--full simulates every second)")
    print(format_table(["quantity", "fishdrake", "thesis (Table 5.1)", "difference %"], summary_rows(s),
                       float_format=".2f"))
    print(f"load cell: {s.sensor} (scenario load_cell); the raw reaction includes the links' inertial swing "
          "at twice the tail frequency, which the sensor averages")
    print(f"St: A_pp = {s.tip_excursion_m * 1e3:.0f} mm peak-to-peak tip excursion, f = the drive frequency, "
          "U = the steady speed")
    ref = get_species(s.species).reference
    if ref.note:
        print(f"note: {ref.note}")
    if s.virtual_mass_source == "scenario" and first_principles is not None:
        print(f"m = {s.virtual_mass_kg_m:.4g} kg/m is set in the scenario (the shipped species' values are fitted to "
              "Table 5.1's mean thrust; see fishdrake/scenarios/species.yaml). First principles, eq. (21) with the "
              f"fin's width: m = {first_principles.virtual_mass_kg_m:.2f} kg/m predicts "
              f"{first_principles.mean_thrust_n * 1e3:.1f} mN and {first_principles.steady_speed_m_s * 100:.1f} cm/s "
              "(--first-principles runs that model).")
    if sc.hydro.virtual_mass_kg_m is None:
        print(f"note: m = {s.virtual_mass_kg_m:.2f} kg/m is eq. (21) with the fin's {sc.tail.fin_width_m * 1e3:.1f} mm width "
              "and β = 1, the model's least certain input; `fishdrake table` fits the value the rig's measured "
              "thrusts imply (pass it with --virtual-mass).")
    print("tracking: the thesis's errors (0.86, 1.76, 4.25 %, §3.2.1 Fig. 3.8) name no species or definition;"
          " ours: amplitude error of first-harmonic fits, then phase lag and RMS error over the window.")


def print_free_summary(result, tethered_thrust_n=None, rows=None):
    """What a free run is: its mean speed, swing, St and whether it settled, beside the
    thesis's method (eq. 28 from the tethered mean thrust), and the range the model choices
    the thesis leaves open span (``simulate.free_model_range``)."""
    from fishdrake.station import swim_params_from
    from fishdrake.swim_dynamics import steady_speed

    s, sc = result.summary, result.scenario
    ref = get_species(s.species).reference
    if rows is not None:
        own = [r for r in rows if (r.thrust_form, r.dh_dt_reading) == (s.thrust_form, s.dh_dt_reading)]
        tethered_thrust_n = own[0].tethered_mean_thrust_n if own else tethered_thrust_n
    print(f"\nfree swimming ({s.thrust_form} thrust form, ∂h/∂t read {s.dh_dt_reading}, fin normal force: the "
          f"reactive term{'' if sc.hydro.fin_normal_cd == 0 else f' plus eq. (19) drag C_n {sc.hydro.fin_normal_cd:g}'}"
          f", sway/yaw {'on' if sc.swim.lateral_dynamics else 'off (surge only, as the thesis)'}):")
    settled = abs(s.speed_drift_m_s) <= 0.01 * abs(s.steady_speed_m_s)
    print(f"  mean speed {s.steady_speed_m_s * 100:.2f} cm/s over the last period, within-cycle swing "
          f"{s.speed_oscillation_m_s * 100:.2f} cm/s peak to peak, St = {s.strouhal_number:.2f}; across the window "
          f"the mean speed changed by {s.speed_drift_m_s * 100:+.2f} cm/s "
          f"({'settled' if settled else 'NOT settled: run longer, --duration'})")
    if tethered_thrust_n is not None:
        thesis = float(steady_speed(tethered_thrust_n, swim_params_from(sc)))
        print(f"  the thesis's method (§5.1): eq. (28) with the tethered mean thrust {tethered_thrust_n * 1e3:.2f} mN "
              f"gives {thesis * 100:.1f} cm/s (Table 5.1 prints {ref.forward_speed_cm_s:g} cm/s); a free swimmer of "
              "this size cruises at St 0.2-0.4")
    if rows:
        table = [[r.thrust_form, r.dh_dt_reading, r.virtual_mass_kg_m, "refitted" if r.fitted_here else "scenario",
                  r.tethered_mean_thrust_n * 1e3, r.speed_m_s * 100, r.speed_oscillation_m_s * 100, r.strouhal_number,
                  r.speed_drift_m_s * 100] for r in rows]
        print("  the range the thesis leaves open: each row's m fitted so the tethered mean is Table 5.1's "
              "(the datum fixes the thrust at U = 0, not its slope in U):")
        print(format_table(["thrust form", "∂h/∂t reading", "m (kg/m)", "m from", "tethered mean (mN)",
                            "free speed (cm/s)", "swing (cm/s)", "St", "drift (cm/s)"], table, float_format=".3g"))
        speeds = [r.speed_m_s * 100 for r in rows]
        print(f"  free speeds span {min(speeds):.1f}-{max(speeds):.1f} cm/s across these choices")


def run_simulate(args):
    from fishdrake.plotting import plot_run
    from fishdrake.simulate import check_window, run

    scenario = _load(args, args.species)
    if args.first_principles:
        scenario = dataclasses.replace(scenario, hydro=dataclasses.replace(scenario.hydro, virtual_mass_kg_m=None))
    check_window(scenario)
    from fishdrake.scenario import HardwareTail

    if isinstance(scenario.driver, HardwareTail):
        # The rig needs run_tail's drive checks, real-time pacing, streamed log and
        # torque-off on every way out; simulate has none of them, so it never opens the bus.
        raise ValueError("the scenario's driver is !HardwareTail (the rig): `fishdrake simulate` only "
                           "simulates. Drive the rig with `python hw/run_tail.py --rig RIG.yaml` "
                           "(or --dry-run against the emulators)")
    meshcat = None
    if args.meshcat:
        from pydrake.geometry import Meshcat, MeshcatParams

        meshcat = Meshcat(MeshcatParams(host=args.meshcat_host))
        print(f"Meshcat listening on {meshcat.web_url()} (--meshcat-host to serve another interface)")
    path = "full" if args.full else "auto"
    result = run(scenario, meshcat=meshcat, progress=not args.quiet, realtime_rate=1.0 if args.meshcat else 0.0,
                 path=path)
    first_principles = None
    if scenario.hydro.virtual_mass_kg_m is not None:  # the eq. (21) prediction beside the fitted run
        first_principles = run(dataclasses.replace(scenario, hydro=dataclasses.replace(
            scenario.hydro, virtual_mass_kg_m=None)), path=path).summary
    print_summary(result, first_principles)
    if scenario.coupling == "free":
        from fishdrake.simulate import free_model_range, tethered_mean_thrust

        rows = None if args.no_range else free_model_range(scenario, progress=not args.quiet)
        print_free_summary(result, tethered_mean_thrust(scenario) if rows is None else None, rows)
    out = pathlib.Path(args.out) if args.out else pathlib.Path("runs") / (
        f"simulate-{scenario.species}-{datetime.datetime.now().strftime('%Y%m%d-%H%M%S')}")
    out.mkdir(parents=True, exist_ok=True)
    result.logs.write_csv(out / "timeseries.csv")
    (out / "summary.json").write_text(json.dumps(dataclasses.asdict(result.summary), default=_jsonable, indent=2))
    plot_run(result, out / "simulate.png")
    print(f"wrote {out / 'timeseries.csv'}, {out / 'summary.json'} and {out / 'simulate.png'}")
    return 0


def _jsonable(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    raise TypeError(type(value))


def _side_by_side(results):
    """One row per quantity, one 'thesis / ours / diff %' cell per species."""
    per = [{row[0]: row[1:] for row in summary_rows(r.summary)} for r in results]
    labels = []
    for table in per:
        labels += [label for label in table if label not in labels and "phase lag" not in label]
    rows = [[label] + [" / ".join(_cell(v) for v in (t[label][1], t[label][0], t[label][2])) if label in t else "—"
                       for t in per] for label in labels]
    headers = ["quantity"] + [f"{r.summary.species}: thesis / ours / diff %" for r in results]
    return format_table(headers, rows)


def run_table(args):
    from fishdrake.calibration import calibration_study, plot_study
    from fishdrake.hydrodynamics import fin_width_for_virtual_mass
    from fishdrake.simulate import check_window, run

    from fishdrake.executor import parse_scheduler_address

    if args.scheduler is not None:  # checked before any run
        parse_scheduler_address(args.scheduler)
    species = list(SPECIES_NAMES)
    scenarios = [_load(args, name, name) for name in species]
    for scenario in scenarios:
        check_window(scenario)
    results = [run(s) for s in scenarios]
    m_now = ", ".join(f"{r.summary.species} {r.summary.virtual_mass_kg_m:.4g}" for r in results)
    print(f"Table 5.1 side by side (thesis / fishdrake / difference %), virtual mass m [kg/m]: {m_now}")
    print(_side_by_side(results))
    for r in results:
        if get_species(r.summary.species).reference.note:
            print(f"note ({r.summary.species}): {get_species(r.summary.species).reference.note}")
    if args.no_calibration:
        return 0
    options = {} if args.study else {"drag_coefficients": (), "derivative_units_s": ()}
    # Three fits are quicker here than a cluster's start; the study's 24 go to the executor.
    workers = args.workers if args.workers is not None or args.study or args.scheduler else 0
    study = calibration_study(scenarios, workers=workers, scheduler=args.scheduler, progress=not args.quiet,
                              **options)
    rows = []
    for name, fit in study.fits.items():
        row = [name, fit["m_kg_m"], fin_width_for_virtual_mass(fit["m_kg_m"]) * 1e3, fit["m_lighthill_only_kg_m"],
               fit["drag_and_inertia_n"] * 1e3]
        if args.study:
            row += [" / ".join(f"{study.drag[name][cd]:.3g}" for cd in sorted(study.drag[name])),
                    " / ".join(f"{study.derivative[name][u]:.3g}" for u in sorted(study.derivative[name]))]
        rows.append(row)
    headers = ["species", "m fitted (kg/m)", "equivalent b (mm)", "m, Lighthill term alone", "drag + inertia mean (mN)"]
    if args.study:
        headers += [f"m at C_D = {' / '.join(f'{c:g}' for c in sorted(next(iter(study.drag.values()))))}",
                    f"m at ė unit = {' / '.join(f'{u * 1e3:g}' for u in sorted(next(iter(study.derivative.values()))))} ms"]
    print("\nThe virtual mass each species' measured mean thrust implies, fitted with the full model (eq. 21 "
          "with the fin's 188.6 mm width gives 27.85 kg/m):")
    print(format_table(headers, rows, float_format=".4g"))
    print(f"No single m fits: the fitted values span {study.spread:.1f}×. The fitted m absorbs the links' mean "
          "drag (the 'drag + inertia' column, which depends on drag coefficients the thesis does not give and on "
          "the tracking phase) and whatever the elongated-body thrust misses for each gait; the boxfish's one-joint "
          "drive has no mean link drag by symmetry, so its fit equals the Lighthill term's alone. Each species' "
          "shipped scenario carries its own fitted m; none is recommended for all.")
    if args.study:
        out = pathlib.Path(args.out) if args.out else pathlib.Path("runs") / (
            f"table-{datetime.datetime.now().strftime('%Y%m%d-%H%M%S')}")
        out.mkdir(parents=True, exist_ok=True)
        (out / "calibration.json").write_text(json.dumps(dataclasses.asdict(study), indent=2))
        plot_study(study, out / "calibration.png")
        print(f"wrote {out / 'calibration.json'} and {out / 'calibration.png'}")
    return 0


def _cell(value):
    if value is None:
        return "—"
    if isinstance(value, str):
        return value
    return f"{value:.2f}"


def run_scenarios(args):
    """One line per shipped scenario: name, species, drive, coupling, virtual mass."""
    rows = []
    for name in scenario_names():
        s = load_scenario(scenario_name=name)
        m = "eq. (21)" if s.hydro.virtual_mass_kg_m is None else f"{s.hydro.virtual_mass_kg_m:g} kg/m"
        rows.append([name, s.species, s.trajectory, s.coupling, m, f"{s.duration_s:g} s"])
    print(format_table(["scenario", "species", "drive", "coupling", "virtual mass", "duration"], rows))
    print(f"from {default_scenarios_path()}; run one with `fishdrake simulate --scenario-name NAME`, or copy the "
          "file and pass --scenario FILE --scenario-name NAME")
    return 0


def register(subparsers):
    from fishdrake.commands.studies import add_executor_arguments

    scenarios = subparsers.add_parser("scenarios", help="list the shipped scenarios")
    scenarios.set_defaults(func=run_scenarios)

    sim = subparsers.add_parser("simulate", help="simulate a species' tail and swim speed in Drake")
    sim.add_argument("--species", default=DEFAULT_SPECIES,
                     help=f"a shipped scenario: {', '.join(scenario_names())} (`fishdrake scenarios` lists them)")
    sim.add_argument("--scenario", help="scenario YAML file (default: the shipped species scenarios)")
    sim.add_argument("--scenario-name", help="child of the scenario file to load (without --scenario: a shipped one)")
    sim.add_argument("--duration", type=float, help="simulated time [s] (default: the scenario's, 60 s)")
    sim.add_argument("--virtual-mass", type=float,
                     help="Lighthill virtual mass m [kg/m] (default: the species' value fitted to Table 5.1)")
    sim.add_argument("--first-principles", action="store_true",
                     help="run with eq. (21)'s virtual mass from the fin's width instead of the fitted one")
    sim.add_argument("--out", help="folder for the time series and plots (default runs/simulate-…)")
    sim.add_argument("--meshcat", action="store_true", help="show the tail live in Meshcat (real time)")
    sim.add_argument("--meshcat-host", default="localhost",
                     help="interface Meshcat listens on (default localhost; 0.0.0.0 for all)")
    sim.add_argument("--full", action="store_true",
                     help="simulate the tail for the whole duration (tethered runs otherwise stop once periodic)")
    sim.add_argument("--no-range", action="store_true",
                     help="free scenarios: skip the table of the speed under each thrust form × ∂h/∂t reading "
                          "(each refitted to Table 5.1; ~4 free runs and their fits)")
    sim.add_argument("--quiet", action="store_true", help="no progress bar")
    sim.set_defaults(func=run_simulate)

    table = subparsers.add_parser("table", help="all three species against the thesis's Table 5.1")
    table.add_argument("--duration", type=float, help="simulated time per species [s]")
    table.add_argument("--virtual-mass", type=float, help="Lighthill virtual mass m [kg/m] (default: eq. 21)")
    table.add_argument("--scenario", help="scenario YAML file with one child per species")
    table.add_argument("--no-calibration", action="store_true", help="skip fitting the virtual mass")
    table.add_argument("--study", action="store_true",
                       help="also refit with the drag coefficients at 0.8-2.0 and the servo's derivative unit at "
                            "0.5-2 ms, with a plot")
    add_executor_arguments(table)
    table.add_argument("--out", help="folder for the study's table and plot (default runs/table-…)")
    table.add_argument("--quiet", action="store_true", help="no progress bar")
    table.set_defaults(func=run_table, scenario_name=None)
