"""``fishdrake simulate`` and ``fishdrake table``: the swim diagram against Table 5.1."""

import dataclasses
import datetime
import json
import pathlib
import sys

import numpy as np

from fishdrake.atomic_io import atomic_path, write_json_atomic
from fishdrake.report import SPEED_SETTLED_PERCENT, format_table
from fishdrake.scenarios import default_path as default_scenarios_path
from fishdrake.scenarios import names as scenario_names
from fishdrake.species import DEFAULT_SPECIES, SPECIES_NAMES, get_species
from fishdrake.tail_design import BODY_LENGTH_M


def _relative(ours, theirs):
    if theirs is None or theirs == 0 or not np.isfinite(ours):
        return None
    return 100.0 * (ours - theirs) / abs(theirs)


def load_scenario(*args, **kwargs):
    """``fishdrake.scenario.load_scenario``, imported when a command runs (pydrake loads then, not
    for ``--help``)."""
    from fishdrake.scenario import load_scenario as load  # pydrake: only when a command runs

    return load(*args, **kwargs)


def _check_flag_conflicts(args):
    """Refuses flags that would silently override one another (before anything loads)."""
    if getattr(args, "first_principles", False) and args.virtual_mass is not None:
        raise ValueError(f"--first-principles runs eq. (21)'s virtual mass, --virtual-mass {args.virtual_mass:g} sets "
                         "one: give one of them")
    if getattr(args, "calibration", None) and args.virtual_mass is not None:
        raise ValueError(f"--calibration {args.calibration} picks how m is calibrated, --virtual-mass "
                         f"{args.virtual_mass:g} sets it: give one of them")
    if getattr(args, "calibration", None) and getattr(args, "first_principles", False) and args.calibration != "eq21":
        raise ValueError(f"--first-principles is --calibration eq21, not --calibration {args.calibration}: give one")
    species = getattr(args, "species", None)
    if species is not None and getattr(args, "scenario", None):
        raise ValueError(f"--species {species} picks a shipped scenario; with --scenario FILE the species is the "
                         "file's `species` field: leave out --species (pick the file's child with --scenario-name)")
    if species is not None and getattr(args, "scenario_name", None):
        raise ValueError(f"--species {species} and --scenario-name {args.scenario_name} both pick a shipped "
                         "scenario: give one of them")


def _load(args, species, child=None, overrides=None):
    """The scenario that ``--scenario``, ``--scenario-name`` and ``--species`` name, with
    ``--duration``, ``--virtual-mass`` (and ``overrides``, a dict of fields) applied: the one
    way every command resolves them (``simulate``, ``table``, ``sweep``). ``--scenario FILE``
    loads the file (its child ``--scenario-name``); without it ``--scenario-name`` or else
    ``species`` picks a shipped scenario. Conflicting flags are refused
    (``_check_flag_conflicts``)."""
    _check_flag_conflicts(args)
    for flag, value in (("--duration", getattr(args, "duration", None)),
                        ("--virtual-mass", getattr(args, "virtual_mass", None))):
        if value is not None and not np.isfinite(value):
            raise ValueError(f"{flag} {value} must be a finite number")
    overrides = dict(overrides or {})
    if getattr(args, "duration", None) is not None:
        overrides["duration_s"] = args.duration
    if getattr(args, "virtual_mass", None) is not None:
        overrides["hydro"] = {"virtual_mass_kg_m": args.virtual_mass}
    calibration = "eq21" if getattr(args, "first_principles", False) else getattr(args, "calibration", None)
    if calibration:
        overrides["hydro"] = {"calibration": calibration}
    text = json.dumps(overrides)
    if "driver" in overrides:  # the driver is a tagged union: name the simulated tail
        text = text.replace('"driver": {', '"driver": !SimulatedTail {')
    if getattr(args, "scenario", None):
        return load_scenario(args.scenario, child or args.scenario_name, text)
    # Without --scenario, --scenario-name (or --species) picks a shipped scenario.
    return load_scenario(scenario_name=child or getattr(args, "scenario_name", None) or species, scenario_text=text)


def _calibration_label(scenario):
    from fishdrake.scenario import calibration_label

    return calibration_label(scenario) if scenario is not None else ""


def _ratio(ours, theirs):
    """ours / theirs as "×r" (the extremes: only the means are comparable, so no percent)."""
    if theirs is None or theirs == 0 or not np.isfinite(ours):
        return None
    return f"×{ours / theirs:.2g} (ratio)"


def speed_unsettled(summary):
    """Whether the summary's steady speed still changed by more than ``SPEED_SETTLED_PERCENT`` over
    its last period."""
    change = getattr(summary, "speed_change_percent", float("nan"))
    return bool(np.isfinite(change) and abs(change) > SPEED_SETTLED_PERCENT)


def summary_rows(summary, scenario=None):
    """(quantity, ours, thesis, difference %) in the thesis's units. The mean thrust is
    marked "[fitted per species]" when the run reproduces its own species' fit (a number
    its calibration was fitted on, not a test) and "[joint fit]" when it is a datum of the
    three-species joint fit (its difference is that fit's residual); the ``scenario`` tells
    (``scenario.calibration_label``). Every other figure is predicted. The sensed max/min
    are shown beside Table 5.1's with their ratio, not a percent difference: the thesis's
    load-cell filter is undocumented, so only the means are comparable. A steady speed still
    changing over the last period is marked unsettled."""
    ref = get_species(summary.species).reference
    comparable = not ref.note  # the boxfish's printed max/min cannot be compared
    label = _calibration_label(scenario)
    fitted = f" [{label}]" if label else ""
    unsettled = " [unsettled]" if speed_unsettled(summary) else ""
    if summary.coupling == "free":  # the fit is tethered; a free body's mean force balances its drag
        first = ("mean force on the body (mN), free: balances its drag", summary.mean_thrust_n * 1e3, None, None)
    else:
        first = (f"mean thrust (mN){fitted}", summary.mean_thrust_n * 1e3, ref.mean_thrust_mN,
                 _relative(summary.mean_thrust_n * 1e3, ref.mean_thrust_mN))
    rows = [
        first,
        ("sensed max thrust (mN), not comparable", summary.sensed_max_thrust_n * 1e3,
         ref.max_thrust_mN if comparable else None,
         _ratio(summary.sensed_max_thrust_n * 1e3, ref.max_thrust_mN) if comparable else None),
        ("sensed min thrust (mN), not comparable", summary.sensed_min_thrust_n * 1e3,
         ref.min_thrust_mN if comparable else None,
         _ratio(summary.sensed_min_thrust_n * 1e3, ref.min_thrust_mN) if comparable else None),
        ("  raw reaction max / min (mN)", f"{summary.max_thrust_n * 1e3:.1f} / {summary.min_thrust_n * 1e3:.1f}",
         None, None),
        ("  sensed mean (mN)", summary.sensed_mean_thrust_n * 1e3, None, None),
        ("Lighthill mean thrust (mN)", summary.mean_lighthill_thrust_n * 1e3, None, None),
        (f"steady forward speed (cm/s){unsettled}", summary.steady_speed_m_s * 100, ref.forward_speed_cm_s,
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


def _virtual_mass_line(result):
    """Where the run's m comes from, and what its mean thrust therefore is."""
    from fishdrake.calibration_table import coefficient_for, joint_residuals
    from fishdrake.scenario import calibration_label, virtual_mass_fit_differences

    s, sc = result.summary, result.scenario
    hydro = sc.hydro
    if hydro.virtual_mass_kg_m is not None:
        return (f"m = {s.virtual_mass_kg_m:.4g} kg/m is set (hydro.virtual_mass_kg_m), not calibrated: the mean thrust "
                "is a prediction of that m (the band below varies the model choices, not m).")
    coefficient, note = coefficient_for(hydro, sc.species)
    head = f"m = {s.virtual_mass_kg_m:.4g} kg/m = C_m·πρb²/4 with C_m = {coefficient:.4g}"
    if note:
        head += f" ({note})"
    if hydro.calibration == "eq21":
        return head + " (eq. 21, first principles, β): the mean thrust is a first-principles prediction."
    label = calibration_label(sc)
    if hydro.calibration == "per_species":
        what = ("fitted per species: this run reproduces the value it was fitted on, by construction (not a test)"
                if label else f"the {sc.species}'s own fit, applied to another run "
                f"({'; '.join(virtual_mass_fit_differences(sc))}): a prediction")
        return f"{head}, the {sc.species}'s own fit ({what})."
    residuals = joint_residuals(hydro) or {}
    spread = ", ".join(f"{k} {v:+.0f} %" for k, v in residuals.items())
    what = ("this run is one of the fit's data, so its difference is the fit's residual, not a test" if label
            else f"a prediction ({'; '.join(virtual_mass_fit_differences(sc))})")
    return (f"{head}, the joint fit of one coefficient to the three species' Table 5.1 means ({what}); the fit misses "
            f"them by {spread}: no single coefficient fits all three (docs/model.md, 'One force model'); "
            "--calibration per_species fits this species alone.")


def print_summary(result):
    """Prints the run's summary; returns every line it printed besides the heading and the
    table (the notes, caveats and warnings), which the run folder's summary.json keeps."""
    s, sc = result.summary, result.scenario
    print(f"fishdrake simulate: {s.species}, {sc.trajectory} drive, {s.coupling} coupling, "
          f"thrust form '{s.thrust_form}', virtual mass m = {s.virtual_mass_kg_m:.3f} kg/m")
    print(f"simulated {s.duration_s:g} s in {s.wall_time_s:.1f} s wall ({s.duration_s / s.wall_time_s:.1f}× real time); "
          f"window {s.window_s[0]:.2f}–{s.window_s[1]:.2f} s")
    before, after = [], []
    if s.time_step_s == s.time_step_s:  # a simulated tail: the step that ran (simulate.commensurate_scenario)
        period = 1.0 / s.window_periods * (s.window_s[1] - s.window_s[0]) if s.window_periods else float("nan")
        steps = f", {period / s.time_step_s:.0f} steps per {period:.4g} s period" if period == period else ""
        floor = sc.driver.min_steps_per_period
        if period == period and period / s.time_step_s < floor - 0.5:  # commensurate_scenario left it as given
            how = (f"driver.time_step_s as given: the {sc.trajectory} drive is not shortened to a whole fraction of "
                   f"its period, so driver.min_steps_per_period = {floor} does not apply")
        else:
            how = (f"driver.time_step_s shortened to a whole fraction of the period, at least "
                   f"driver.min_steps_per_period = {floor}")
        before.append(f"plant step {s.time_step_s * 1e3:.3f} ms{steps} ({how})")
    if s.path == "periodic" and s.periodic_settled != "no":
        before.append(f"periodic path: the tail was simulated for {s.tail_simulated_s:.2f} s, until a period repeated "
                      "the one before it; the rest of the run is that period repeated and the swim dynamics are "
                      "integrated over all of it (--full simulates every second)")
    if s.speed_basis:
        settled = (f"; settled (steady path): {s.settled_speed_m_s * 100:.2f} cm/s, residual "
                   f"{s.settled_speed_residual_percent:.3f} %" if s.settled_speed_m_s == s.settled_speed_m_s else
                   ("; --settled finds the settled speed" if s.coupling == "free" else ""))
        before.append(f"steady speed {s.steady_speed_m_s * 100:.2f} cm/s is {s.speed_basis}{settled}")
    if s.servo_pd:
        before.append(f"servo PD: {s.servo_pd} (driver.servo_pd), the law's largest |τ| {s.servo_torque_peak_nm:.2f} "
                      "N·m" + (f"; {s.servo_pd_reason}" if s.servo_pd_reason else ""))
    before += [f"note: {note}" for note in s.notes]
    after.append(f"load cell: {s.sensor} (scenario load_cell); the raw reaction includes the links' inertial swing "
                 "at twice the tail frequency, which the sensor averages")
    ref = get_species(s.species).reference
    if not ref.note and sc.load_cell.lowpass_hz == 0:
        after.append("max/min: the model's sensed extremes swing far wider than Table 5.1's because a 10 samples/s "
                     "average passes the links' inertial swing at 2f; the thesis's printed extremes need a strong "
                     "low-pass it does not document, so only the means are comparable (a filter: load_cell: "
                     "{lowpass_hz: 0.5} in a scenario)")
    after.append(f"St: A_pp = {s.tip_excursion_m * 1e3:.0f} mm peak-to-peak tip excursion, f = the drive frequency, "
                 "U = the steady speed")
    if ref.note:
        after.append(f"note: {ref.note}")
    after.append(_virtual_mass_line(result))
    if speed_unsettled(s):
        after.append(f"warning: the steady speed is not settled: its period mean changed {s.speed_change_percent:+.1f} "
                     f"% over the last period (settled: within ±{SPEED_SETTLED_PERCENT:g} %); simulate longer "
                     "(--duration, the default 60 s settles the shipped species)")
    after.append("tracking: the thesis's errors (0.86, 1.76, 4.25 %, §3.2.1 Fig. 3.8) name no species or definition;"
                 " ours: amplitude error of first-harmonic fits, then phase lag and RMS error over the window.")
    for line in before:
        print(line)
    print(format_table(["quantity", "fishdrake", "thesis (Table 5.1)", "difference %"], summary_rows(s, sc),
                       float_format=".2f"))
    for line in after:
        print(line)
    from fishdrake.energy import energy_lines, energy_rows

    if s.energy:  # where the servos' power goes (fishdrake.energy; docs/energy.md)
        print(format_table(*energy_rows(s.energy), float_format=".3f"))
        for line in energy_lines(s.energy):
            print(line)
        after += energy_lines(s.energy)
    return before + after


def print_free_summary(result, tethered_thrust_n=None):
    """What a free run is: its mean speed, swing, St and whether it settled, beside the
    thesis's method (eq. 28 from the tethered mean thrust); the band of the model choices
    is ``print_band``'s."""
    from fishdrake.station import swim_params_from
    from fishdrake.swim_dynamics import steady_speed

    s, sc = result.summary, result.scenario
    ref = get_species(s.species).reference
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


def check_meshcat_host(host):
    """Refuses a --meshcat-host this machine cannot listen on (before Meshcat tries)."""
    import ipaddress
    import re
    import socket

    if re.fullmatch(r"[0-9.]+", host):  # an IPv4 address: parsed here, never looked up as a name
        try:
            ipaddress.IPv4Address(host)
        except ValueError:
            raise ValueError(f"--meshcat-host {host!r} is not an IPv4 address (four numbers 0-255); use localhost, "
                             "0.0.0.0 (every interface) or one of this machine's addresses") from None
    try:
        family, _, _, _, address = socket.getaddrinfo(host, None, type=socket.SOCK_STREAM)[0]
        with socket.socket(family, socket.SOCK_STREAM) as probe:
            probe.bind((address[0], 0))
    except (OSError, UnicodeError) as error:
        raise ValueError(f"--meshcat-host {host!r}: this machine cannot listen there ({getattr(error, 'strerror', None) or error}); "
                         "use localhost, 0.0.0.0 (every interface) or one of this machine's addresses") from None


def _default_out(kind, species=None):
    stamp = datetime.datetime.now().strftime('%Y%m%d-%H%M%S')
    return pathlib.Path("runs") / (f"{kind}-{species}-{stamp}" if species else f"{kind}-{stamp}")


def write_partial_run(out, stop, scenario):
    """What an interrupted ``simulate`` computed: the logs up to the interrupt in
    ``timeseries.csv`` and a ``summary.json`` that says ``partial: true`` and where it stopped."""
    written = []
    if stop.logs is not None and stop.logs.time_s is not None and len(stop.logs.time_s):
        with atomic_path(out / "timeseries.csv") as temporary:
            stop.logs.write_csv(temporary)
        written.append(out / "timeseries.csv")
    write_json_atomic(out / "summary.json", {
        "partial": True, "reason": f"interrupted ({_signal_text(stop)})", "species": scenario.species,
        "simulated_s": float(stop.time_s), "duration_s": scenario.duration_s,
        "note": "the tail's logs up to the interrupt, as logged (no swim speed, no summary)"}, indent=2)
    written.append(out / "summary.json")
    return written


def _signal_text(stop):
    """"Ctrl-C" for SIGINT, else the signal's name (SIGTERM, SIGHUP) that stopped the run."""
    name = getattr(stop, "signal_name", None) or "SIGINT"
    return "Ctrl-C" if name == "SIGINT" else name


def summary_record(summary, notes=None):
    """summary.json's content: every field of the summary, the load cell's extremes under
    the names the screen uses (``sensed_max_thrust_n``, and the raw reaction's as
    ``raw_reaction_max_thrust_n``, ``raw_reaction_min_thrust_n``), ``notes``: every note,
    caveat and warning the command printed (default the summary's own notes)."""
    record = dataclasses.asdict(summary)
    record["raw_reaction_max_thrust_n"] = record.pop("max_thrust_n")
    record["raw_reaction_min_thrust_n"] = record.pop("min_thrust_n")
    if notes is not None:
        record["notes"] = list(notes)
    return dict(record, partial=False, status="completed")


def write_run_record(out, scenario, command=None):
    """The run folder's record of what ran, written before the run starts: ``scenario.yaml``
    (the scenario as run, loadable with ``--scenario``) and ``run.json`` (the package version,
    the commit when run from a checkout, Drake, Python, the command line)."""
    from fishdrake.provenance import run_record, write_record_json, write_record_text
    from fishdrake.sweep import scenario_file_text

    written = [write_record_text(out / "scenario.yaml", "# the scenario as run (fishdrake simulate --scenario THIS)\n"
                                 + scenario_file_text(scenario))]
    written.append(write_record_json(out / "run.json", dict(run_record(command), scenario="scenario.yaml"), indent=2))
    return written


def write_diverged_run(out, error, scenario):
    """A run that diverged: its logs (when it got that far) and a summary.json with status
    ``diverged`` and the reason; no figures."""
    written = []
    logs = getattr(error, "logs", None)
    if logs is not None and logs.time_s is not None and len(logs.time_s):
        logs.write_csv(out / "timeseries.csv")
        written.append(out / "timeseries.csv")
    write_json_atomic(out / "summary.json", {
        "partial": True, "status": "diverged", "reason": str(error), "species": scenario.species,
        "duration_s": scenario.duration_s, "note": "the run diverged: its logs as computed, no summary"}, indent=2)
    return written + [out / "summary.json"]


def run_simulate(args):
    """``fishdrake simulate``: checks the arguments and the scenario before any work, runs the swim
    diagram with its prediction band, prints the Table 5.1 summary and writes the run folder.
    Returns the exit status."""
    from fishdrake.report import output_folder
    from fishdrake.scenario import HardwareTail, check_run_limits
    from fishdrake.simulate import check_window

    _check_flag_conflicts(args)
    scenario = _load(args, args.species or DEFAULT_SPECIES)
    if args.first_principles or args.calibration:  # a file's own m gives way to the asked calibration
        scenario = dataclasses.replace(scenario, hydro=dataclasses.replace(scenario.hydro, virtual_mass_kg_m=None))
    if isinstance(scenario.driver, HardwareTail):
        # The rig needs run_tail's drive checks, real-time pacing, streamed log and
        # torque-off on every way out; simulate has none of them, so it never opens the bus.
        raise ValueError("the scenario's driver is !HardwareTail (the rig): `fishdrake simulate` only "
                           "simulates. Drive the rig with `python hw/run_tail.py --rig RIG.yaml` "
                           "(or --dry-run against the emulators)")
    check_window(scenario)
    check_run_limits(scenario)
    if getattr(args, "settled", False):
        if scenario.coupling != "free":
            raise ValueError(f"--settled finds a free swimmer's settled speed; this scenario is {scenario.coupling} "
                             "(its speed is the swim dynamics fed the load cell; eq. (28) gives the settled value)")
        from fishdrake.steady_state import check_settle_scenario

        check_settle_scenario(scenario)
    if args.meshcat:
        check_meshcat_host(args.meshcat_host)
    with output_folder(args.out if args.out is not None else _default_out("simulate", scenario.species)) as out:
        return _simulate_into(args, scenario, out)


def _simulate_into(args, scenario, out):
    from fishdrake.plotting import plot_energy, plot_run
    from fishdrake.simulate import RunInterrupted, run

    meshcat = None
    if args.meshcat:
        from pydrake.geometry import Meshcat, MeshcatParams

        meshcat = Meshcat(MeshcatParams(host=args.meshcat_host))
        print(f"Meshcat listening on {meshcat.web_url()} (--meshcat-host to serve another interface)")
    path = "full" if args.full else "auto"
    from fishdrake.plausibility import RunDiverged

    records = write_run_record(out, scenario, getattr(args, "command_line", None))
    try:
        result = run(scenario, meshcat=meshcat, progress=not args.quiet, realtime_rate=1.0 if args.meshcat else 0.0,
                     path=path)
    except RunInterrupted as stop:
        written = records + write_partial_run(out, stop, scenario)
        print(f"fishdrake simulate: interrupted at t = {stop.time_s:.2f} s of {scenario.duration_s:g} s; "
              f"wrote what was computed, marked partial: {', '.join(map(str, written))}", file=sys.stderr)
        return 130
    except ValueError:  # refused while the diagram was built (a gain out of range…): nothing ran
        for path in records:
            path.unlink(missing_ok=True)
        raise
    except RunDiverged as error:
        written = records + write_diverged_run(out, error, scenario)
        print(f"fishdrake simulate: failed: {error}; wrote {', '.join(map(str, written))}", file=sys.stderr)
        return 3
    if getattr(args, "settled", False) and scenario.coupling == "free":
        from fishdrake.steady_state import settle_free_speed

        settled = settle_free_speed(scenario)
        result.summary.settled_speed_m_s = settled.speed_m_s
        result.summary.settled_speed_residual_percent = settled.residual_percent
    with atomic_path(out / "timeseries.csv") as temporary:
        result.logs.write_csv(temporary)
    plot_run(result, out / "simulate.png")
    energy_plot = plot_energy(result, out / "energy.png")
    band = None
    if not args.no_band:
        from fishdrake.prediction_band import prediction_band

        if not args.quiet:
            print("the prediction band: the same run under each calibration and model choice (--no-band skips it)",
                  file=sys.stderr)
        try:
            band = prediction_band(scenario, result.summary, progress=not args.quiet)
        except RunInterrupted:
            print("fishdrake simulate: interrupted during the prediction band's runs; the run itself is complete "
                  f"in {out} (its summary has no band)", file=sys.stderr)
    written = (f"wrote {out / 'timeseries.csv'}, {out / 'summary.json'}, {out / 'simulate.png'}, "
               + (f"{energy_plot}, " if energy_plot else "") + f"{out / 'scenario.yaml'} and {out / 'run.json'}")
    notes = print_summary(result)
    _write_summary(out, result, band, notes)  # every note printed, in the run folder too
    if band is not None:
        print_band(band, result)
    if scenario.coupling == "free":
        from fishdrake.simulate import tethered_mean_thrust

        print_free_summary(result, tethered_mean_thrust(scenario))
    print(written)
    return 0 if band is not None or args.no_band else 130


def _write_summary(out, result, band, notes=None):
    from fishdrake.scenario import calibration_label

    record = dict(summary_record(result.summary, notes),
                  calibration=result.scenario.hydro.calibration if result.scenario.hydro.virtual_mass_kg_m is None
                  else "set", mean_thrust_is=calibration_label(result.scenario) or "predicted")
    if band is not None:
        record["prediction_band"] = band
    write_json_atomic(out / "summary.json", record, default=_jsonable, indent=2)


def print_band(band, result):
    """The prediction band's table: each figure, its low and high, and what gives each."""
    from fishdrake.prediction_band import band_rows

    print("\nprediction band: this run's figures under each calibration (joint fit, each species' own fit, eq. 21) "
          "and model choice (link shells' C_D 0.6-2.0, the other thrust form, the other ∂h/∂t reading"
          f"{', the forebody mass, yaw inertia, centre of mass and sway added mass ×½-×2' if result.scenario.swim.lateral_dynamics and result.scenario.coupling == 'free' else ''}), "
          "each refitted to the tethered data:")
    print(format_table(["quantity", "this run", "low (fits)", "high (fits)", "low", "high", "low from", "high from"],
                       band_rows(band, result.summary),
                       float_format=".3g"))
    for failure in band["failed"]:
        print(f"note: the band's run with {failure['source']} failed ({failure['error']}); left out")
    print(f"  {len(band['variants'])} runs; low/high (fits): without eq. (21)'s first-principles C_m; summary.json "
          "holds each run (prediction_band.variants)")


def _jsonable(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    raise TypeError(type(value))


def _side_by_side(results):
    """One row per quantity, one 'thesis / ours / diff %' cell per species."""
    per = [{row[0]: row[1:] for row in summary_rows(r.summary, r.scenario)} for r in results]
    labels = []
    for table in per:
        labels += [label for label in table if label not in labels and "phase lag" not in label]
    rows = [[label] + [" / ".join(_cell(v) for v in (t[label][1], t[label][0], t[label][2])) if label in t else "—"
                       for t in per] for label in labels]
    headers = ["quantity"] + [f"{r.summary.species}: thesis / ours / diff %" for r in results]
    return headers, rows


def _write_table(out, headers, rows, partial, note=""):
    """``table.json``: the side-by-side rows, ``partial`` true when the run was cut short."""
    path = out / "table.json"
    write_json_atomic(path, {"partial": partial, "note": note, "headers": headers, "rows": rows}, indent=2,
                      default=str)
    return path


def run_table(args):
    """``fishdrake table``: the three species side by side with Table 5.1, then each species'
    virtual-mass fit (and with ``--study`` the fits' sensitivity); writes ``table.json`` and
    ``calibration.jsonl`` under ``--out``. Returns the exit status."""
    from fishdrake.executor import parse_scheduler_address, plain_tcp_allowed
    from fishdrake.report import output_folder
    from fishdrake.scenario import check_run_limits
    from fishdrake.simulate import check_window

    from fishdrake.executor import check_workers

    _check_flag_conflicts(args)
    if args.scheduler is not None:  # checked before any run
        parse_scheduler_address(args.scheduler, True if args.allow_plain_tcp else None)
    if args.workers is not None and args.scheduler is not None:
        raise ValueError("give --workers (a local cluster) or --scheduler (an existing one), not both")
    check_workers(args.workers)
    if args.no_calibration and args.study:
        raise ValueError("--study refits the virtual mass under other drag coefficients and derivative units, "
                         "--no-calibration skips the fit: give one of them")
    species = list(SPECIES_NAMES)
    scenarios = [_load(args, name, name) for name in species]
    for scenario in scenarios:
        check_window(scenario)
        check_run_limits(scenario)
    # the calibration study's executor reads --allow-plain-tcp from the environment
    with plain_tcp_allowed(args.allow_plain_tcp), \
            output_folder(args.out if args.out is not None else _default_out("table")) as out:
        return _table_into(args, scenarios, out)


def _table_into(args, scenarios, out):
    from fishdrake.calibration import calibration_study, plot_study
    from fishdrake.hydrodynamics import fin_width_for_virtual_mass
    from fishdrake.simulate import run

    results = []
    try:
        for s in scenarios:
            results.append(run(s, progress=not args.quiet))
    except KeyboardInterrupt:
        done = ", ".join(r.summary.species for r in results) or "none"
        if results:
            print(format_table(*_side_by_side(results)))
        path = _write_table(out, *_side_by_side(results) if results else ([], []), partial=True,
                            note=f"interrupted (Ctrl-C) after {len(results)} of {len(scenarios)} species")
        print(f"fishdrake table: interrupted after {len(results)} of {len(scenarios)} species ({done}); "
              f"the finished rows are in {path} (partial: true)", file=sys.stderr)
        return 130
    m_now = ", ".join(f"{r.summary.species} {r.summary.virtual_mass_kg_m:.4g}" for r in results)
    print(f"Table 5.1 side by side (thesis / fishdrake / difference %), virtual mass m [kg/m]: {m_now}")
    headers, rows = _side_by_side(results)
    print(format_table(headers, rows))
    for r in results:
        if get_species(r.summary.species).reference.note:
            print(f"note ({r.summary.species}): {get_species(r.summary.species).reference.note}")
    table_path = _write_table(out, headers, rows, partial=False)
    if args.no_calibration:
        print(f"wrote {table_path}")
        return 0
    options = {} if args.study else {"drag_coefficients": (), "derivative_units_s": ()}
    # Three fits are quicker here than a cluster's start; the study's 24 go to the executor.
    workers = args.workers if args.workers is not None or args.study or args.scheduler else 0
    store = out / "calibration.jsonl"
    try:
        study = calibration_study(scenarios, workers=workers, scheduler=args.scheduler, progress=not args.quiet,
                                  store=store, **options)
    except KeyboardInterrupt:
        from fishdrake.executor import ResultStore

        done = len(ResultStore(store).records()[0])
        print(f"fishdrake table: interrupted during the calibration; the table is complete in {table_path}, and "
              f"{done} finished fit(s) are in {store} (rerun with --out {out} to compute only the rest)",
              file=sys.stderr)
        return 130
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
          "drive has no mean link drag by symmetry, so its fit equals the Lighthill term's alone.")
    print(_joint_fit_line(scenarios[0]))
    written = [table_path, store]
    if args.study:
        write_json_atomic(out / "calibration.json", dataclasses.asdict(study), indent=2)
        plot_study(study, out / "calibration.png")
        written += [out / "calibration.json", out / "calibration.png"]
    print(f"wrote {', '.join(map(str, written))}")
    return 0


def _joint_fit_line(scenario):
    """The shipped joint fit of the scenario's model and its residual per species."""
    from fishdrake.calibration_table import eq21_mass_per_coefficient, joint_residuals, load_table, model_of

    entry = load_table().get(model_of(scenario.hydro))
    if entry is None:
        return "The shipped calibration has no joint fit of this model (python -m fishdrake.calibration refits)."
    m = entry["joint"] * eq21_mass_per_coefficient(scenario.tail.fin_width_m, scenario.hydro.water_density_kg_m3)
    residuals = ", ".join(f"{s} {r:+.0f} %" for s, r in joint_residuals(scenario.hydro).items())
    return (f"The shipped runs take ONE coefficient for all three (hydro.calibration: joint): C_m = {entry['joint']:.4g}, "
            f"m = {m:.4g} kg/m, fitted on the three means together (calibration.yaml); it misses them by {residuals}. "
            "--calibration per_species runs each species on its own fit (labelled 'fitted per species').")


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
        m = f"{s.hydro.calibration} calibration" if s.hydro.virtual_mass_kg_m is None else \
            f"{s.hydro.virtual_mass_kg_m:g} kg/m (set)"
        rows.append([name, s.species, s.trajectory, s.coupling, m, f"{s.duration_s:g} s"])
    print(format_table(["scenario", "species", "drive", "coupling", "virtual mass", "duration"], rows))
    print(f"from {default_scenarios_path()}; run one with `fishdrake simulate --scenario-name NAME`, or copy the "
          "file and pass --scenario FILE --scenario-name NAME")
    return 0


def register(subparsers):
    """Adds ``scenarios``, ``simulate`` and ``table`` to the ``fishdrake`` subparsers."""
    from fishdrake.commands.options import add_executor_arguments

    scenarios = subparsers.add_parser("scenarios", help="list the shipped scenarios")
    scenarios.set_defaults(func=run_scenarios)

    sim = subparsers.add_parser("simulate", help="simulate a species' tail and swim speed in Drake")
    sim.add_argument("--species", default=None,
                     help=f"a shipped scenario: {', '.join(scenario_names())} (`fishdrake scenarios` lists them; "
                          f"default {DEFAULT_SPECIES}; not with --scenario or --scenario-name)")
    sim.add_argument("--scenario", help="scenario YAML file (default: the shipped species scenarios)")
    sim.add_argument("--scenario-name", help="child of the scenario file to load (without --scenario: a shipped one)")
    sim.add_argument("--duration", type=float, help="simulated time [s] (default: the scenario's, 60 s)")
    sim.add_argument("--virtual-mass", type=float,
                     help="Lighthill virtual mass m [kg/m] (default: calibrated, see --calibration)")
    sim.add_argument("--first-principles", action="store_true",
                     help="run with eq. (21)'s virtual mass from the fin's width (--calibration eq21)")
    sim.add_argument("--out", help="folder for the time series and plots (default runs/simulate-…)")
    sim.add_argument("--meshcat", action="store_true", help="show the tail live in Meshcat (real time)")
    sim.add_argument("--meshcat-host", default="localhost",
                     help="interface Meshcat listens on (default localhost; 0.0.0.0 for all)")
    sim.add_argument("--full", action="store_true",
                     help="simulate the tail for the whole duration (tethered runs otherwise stop once periodic)")
    sim.add_argument("--calibration", choices=("joint", "per_species", "eq21"), default=None,
                     help="how m is calibrated (default: the scenario's, joint: one coefficient fitted on the three "
                          "species together; per_species: this species alone; eq21: first principles)")
    sim.add_argument("--no-band", "--no-range", "--no-comparison", dest="no_band", action="store_true",
                     help="skip the prediction band (the same run under each calibration and model choice, eq. "
                          "(21)'s among them: ~8 more runs)")
    sim.add_argument("--settled", action="store_true",
                     help="free coupling: also find the settled speed by the steady path (fishdrake.steady_state)")
    sim.add_argument("--quiet", action="store_true", help="no progress bar")
    sim.set_defaults(func=run_simulate)

    table = subparsers.add_parser("table", help="all three species against the thesis's Table 5.1")
    table.add_argument("--duration", type=float, help="simulated time per species [s]")
    table.add_argument("--virtual-mass", type=float,
                       help="Lighthill virtual mass m [kg/m] for every species (default: the joint calibration)")
    table.add_argument("--calibration", choices=("joint", "per_species", "eq21"), default=None,
                       help="how m is calibrated (default joint: one coefficient for the three species)")
    table.add_argument("--scenario", help="scenario YAML file with one child per species")
    table.add_argument("--no-calibration", action="store_true", help="skip fitting the virtual mass")
    table.add_argument("--study", action="store_true",
                       help="also refit with the drag coefficients at 0.8-2.0 and the servo's derivative unit at "
                            "0.5-2 ms, with a plot")
    add_executor_arguments(table)
    table.add_argument("--out", help="folder for table.json, the fits (calibration.jsonl; a rerun with the same "
                                     "folder reuses them) and the study's table and plot (default runs/table-…)")
    table.add_argument("--quiet", action="store_true", help="no progress bar")
    table.set_defaults(func=run_table, scenario_name=None)
