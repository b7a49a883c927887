"""``fishdrake waves`` and ``fishdrake optimize-links``: the kinematic half of the thesis
(§3.1, eq. 1–13, Tables 3.1 and 5.1) from the command line.

Reports are in the thesis's units (mm, degrees, mm²); the library underneath is SI.
Bad input raises ValueError, which ``fishdrake.cli.main`` prints before exiting with 2.
"""

import argparse
import sys
import time

import numpy as np

from fishdrake.kinematics import BASE_MODES, discretize, fit_first_harmonic, period_times
from fishdrake.report import format_key_values, format_table
from fishdrake.species import DEFAULT_SPECIES, SPECIES_NAMES, get_species
from fishdrake.tail_design import (DEFAULT_LINK_LENGTHS_M, MIN_LINK_LENGTH_M,
                                   THESIS_OPTIMIZED_LENGTHS_M)

MM = 1e-3  # m per mm
MM2 = 1e-6  # m² per mm²
STUDY_LINK_COUNTS = range(1, 7)
DEFAULT_LINK_COUNT = 3  # the built tail


def _wrap_deg(angle_deg):
    """Wrap to (−180°, 180°]."""
    return -((-np.asarray(angle_deg, dtype=float) + 180.0) % 360.0 - 180.0)


def parse_link_lengths_mm(text):
    """'107.52,77.56,67.46' (mm) → link lengths [m]. Raises ValueError naming the bad item."""
    items = [item.strip() for item in str(text).split(",")]
    lengths = []
    for i, item in enumerate(items):
        try:
            value = float(item)
        except ValueError:
            raise ValueError(f"--links: link {i + 1} is {item!r}, not a number; give lengths in mm "
                             "separated by commas, e.g. 107.52,77.56,67.46") from None
        if not np.isfinite(value) or value <= 0:
            raise ValueError(f"--links: link {i + 1} is {item} mm; link lengths must be finite and > 0 mm")
        lengths.append(value * MM)
    return np.array(lengths)


def _check_samples(samples):
    if samples < 2:
        raise ValueError(f"--samples must be at least 2 (samples over one period), got {samples}")


def _check_base(base):
    if base not in BASE_MODES:
        raise ValueError(f"--base must be one of {', '.join(BASE_MODES)}, got {base!r}")


def _species_lines(species):
    return [
        ("species", f"{species.name}: {species.scientific_name}, {species.motion_form}"),
        ("source", species.source),
        ("wave", species.wave.describe()),
    ]


# --------------------------------------------------------------------------- waves


def joint_fit_table(species, chain):
    """Rows comparing the chain's first-harmonic joint fit with the species' drive."""
    wave = species.wave
    offset, amplitude, phase = fit_first_harmonic(chain.times, chain.theta, wave.frequency_hz)
    model = offset + amplitude * np.sin(2 * np.pi * wave.frequency_hz * chain.times[:, None] + phase)
    residual = np.sqrt(np.mean((chain.theta - model) ** 2, axis=0))
    amplitude_deg, phase_deg = np.rad2deg(amplitude), _wrap_deg(np.rad2deg(phase))
    # The absolute phase depends on where t = 0 falls; only the phase lags between joints
    # are physical, so both are reported relative to joint 1 as well.
    lag_deg = _wrap_deg(phase_deg - phase_deg[0])
    n = chain.link_lengths.size
    drive = species.drive if species.drive.num_joints == n else None
    if drive is not None:
        drive_amp = np.rad2deg(drive.amplitudes_rad)
        drive_phase = np.rad2deg(drive.phases_rad)
        drive_lag = _wrap_deg(drive_phase - drive_phase[0])
    rows = []
    for i in range(n):
        rows.append([
            i + 1, chain.link_lengths[i] / MM,
            amplitude_deg[i], None if drive is None else drive_amp[i],
            phase_deg[i], lag_deg[i],
            None if drive is None else drive_phase[i], None if drive is None else drive_lag[i],
            np.rad2deg(offset[i]), np.rad2deg(residual[i]),
        ])
    headers = ["joint", "L (mm)", "A fit (°)", "A T5.1 (°)", "φ fit (°)", "φ−φ1 fit (°)",
               "φ T5.1 (°)", "φ−φ1 T5.1 (°)", "θ̄ fit (°)", "fit rms (°)"]
    return headers, rows


def run_waves(args):
    """``fishdrake waves``: prints a species' wave, the first-harmonic fit of each joint of its
    discretization onto the links next to the Table 5.1 drive, and S_sum per period; ``--plot``
    draws them."""
    species = get_species(args.species)
    _check_base(args.base)
    _check_samples(args.samples)
    wave = species.wave
    if not np.isfinite(args.min_link) or args.min_link < 0:
        raise ValueError(f"--min-link must be a finite length ≥ 0 mm, got {args.min_link}")
    if args.links is None:
        lengths, lengths_source = np.array(DEFAULT_LINK_LENGTHS_M), "Table 4.1 (the built tail)"
    else:
        lengths, lengths_source = parse_link_lengths_mm(args.links), "--links"
        short = np.flatnonzero(lengths < args.min_link * MM * (1 - 1e-12))
        if short.size:
            i = int(short[0])
            metres = (f"; lengths are in mm, and {lengths[i] / MM:g} looks like metres ({lengths[i] / MM * 1e3:g} mm)"
                      if lengths.max() < 1.0 * MM else "")
            raise ValueError(f"--links: link {i + 1} is {lengths[i] / MM:g} mm, shorter than --min-link "
                             f"{args.min_link:g} mm (the XM430-W350 servo's length){metres}; --min-link 0 allows "
                             "any length")
    if args.plot:
        from fishdrake.report import check_output_file

        check_output_file(args.plot, "--plot")
    times = period_times(wave, args.samples)
    chain = discretize(wave, lengths, times, base=args.base)

    print(format_key_values(_species_lines(species) + [
        ("tail", f"x = {wave.tail_start_m / MM:.2f} … {wave.domain_end_m / MM:.2f} mm "
                 f"({wave.tail_length_m / MM:.2f} mm of body)"),
        ("links", f"{', '.join(f'{v / MM:.2f}' for v in lengths)} mm, from {lengths_source}"),
        ("sampling", f"{args.samples} samples over one period T = {wave.period_s:.4f} s "
                     f"(f = {wave.frequency_hz} Hz); first base: {args.base}"),
    ]))
    print()
    headers, rows = joint_fit_table(species, chain)
    drive_note = ("Table 5.1 drive: " + ", ".join(
        f"{a:.1f}° ∠{p:.0f}°" for a, p in zip(np.rad2deg(species.drive.amplitudes_rad),
                                              np.rad2deg(species.drive.phases_rad)))
                  + f" at {species.drive.frequency_hz[0]} Hz")
    if species.drive.num_joints != lengths.size:
        drive_note += f" (not compared: it has {species.drive.num_joints} joints, the chain {lengths.size})"
    print(format_table(headers, rows, title=(
        "servo angles θ_i(t) of the discretized wave (eq. 8–13), first-harmonic fit "
        "θ ≈ θ̄ + A sin(2πft + φ), vs the robot's drive")))
    print(drive_note)
    print()
    s = chain.s_sum / MM2
    print(f"S_sum (eq. 7): mean over the period {chain.mean_s_sum / MM2:.2f} mm² "
          f"(min {s.min():.2f}, max {s.max():.2f} mm² over the {args.samples} samples)")
    if args.plot:
        from fishdrake.plotting import plot_wave_discretization

        plot_wave_discretization(species, chain, args.plot)
        print(f"figure written to {args.plot}")
    return 0


# ------------------------------------------------------------------ optimize-links


def thesis_comparison_rows(lengths_m):
    """Rows: our lengths and ratios next to Table 3.1's and Table 4.1's, as ratios of the total.

    The differences are in percentage points of the total length (ours − thesis)."""
    ours = np.asarray(lengths_m) / np.sum(lengths_m)
    t31 = np.array(THESIS_OPTIMIZED_LENGTHS_M)
    t41 = np.array(DEFAULT_LINK_LENGTHS_M)
    r31, r41 = t31 / t31.sum(), t41 / t41.sum()
    rows = []
    for i in range(len(ours)):
        rows.append([i + 1, lengths_m[i] / MM, ours[i] * 100,
                     t31[i] * 100, r31[i] * 100, (ours[i] - r31[i]) * 100,
                     t41[i] / MM, r41[i] * 100, (ours[i] - r41[i]) * 100])
    headers = ["link", "optimum (mm)", "ratio (%)", "T3.1 (cm)", "T3.1 ratio (%)", "Δ (pp)",
               "T4.1 (mm)", "T4.1 ratio (%)", "Δ (pp)"]
    return headers, rows


def _print_single_optimization(args, species):
    from fishdrake.linkopt import mean_s_sum, optimize_link_lengths  # scipy: only when a command runs

    wave = species.wave
    start = time.perf_counter()
    optimum = optimize_link_lengths(wave, args.n_links, None, args.min_link * MM, args.samples,
                                    args.base, species.name)
    elapsed = time.perf_counter() - start
    print(format_key_values(_species_lines(species) + [
        ("problem", f"minimize the period-mean S_sum over {args.n_links} link lengths, "
                    f"Σ L = {optimum.total_length_m / MM:.2f} mm, L_i ≥ {args.min_link:.2f} mm"),
        ("sampling", f"{args.samples} samples per period; first base: {args.base}"),
        ("solver", f"scipy SLSQP, {optimum.evaluations} cost evaluations, {elapsed:.2f} s"),
    ]))
    print()
    if optimum.num_links == 3:
        headers, rows = thesis_comparison_rows(optimum.lengths_m)
        print(format_table(headers, rows, title=(
            "optimal link lengths vs the thesis (Table 3.1: 13.5, 9.72, 8.77 cm; "
            "Table 4.1: 107.52, 77.56, 67.46 mm), as ratios of the total")))
    else:
        rows = [[i + 1, v / MM, r * 100] for i, (v, r) in enumerate(zip(optimum.lengths_m, optimum.ratios))]
        print(format_table(["link", "optimum (mm)", "ratio (%)"], rows,
                           title="optimal link lengths (the thesis's Tables 3.1 and 4.1 are for 3 links)"))
    print()
    summary = [("optimum", optimum.mean_s_sum_m2), ("equal lengths", optimum.equal_s_sum_m2)]
    if optimum.num_links == 3 and abs(optimum.total_length_m - sum(DEFAULT_LINK_LENGTHS_M)) < 1e-9:
        summary.append(("Table 4.1 lengths", mean_s_sum(wave, DEFAULT_LINK_LENGTHS_M, args.samples, args.base)))
    if optimum.num_links == 3:
        t31 = np.array(THESIS_OPTIMIZED_LENGTHS_M)
        summary.append(("Table 3.1 ratios × tail",
                        mean_s_sum(wave, t31 / t31.sum() * optimum.total_length_m, args.samples, args.base)))
    print(format_table(["chain", "S_sum mean (mm²)"], [[k, v / MM2] for k, v in summary],
                       title="S_sum (eq. 7), mean over one period"))


def _print_study(args, species_list):
    from fishdrake.linkopt import link_count_study

    from tqdm import tqdm

    rows, notes = [], []
    with tqdm(total=len(species_list) * len(STUDY_LINK_COUNTS), desc="N-link study", unit="opt",
              file=sys.stderr) as bar:
        for species in species_list:
            bar.set_postfix_str(species.name)
            study = link_count_study(species.wave, STUDY_LINK_COUNTS, args.min_link * MM, args.samples,
                                     args.base, species.name, progress=bar)
            for row in study:
                if row.optimum is None:
                    rows.append([species.name, row.num_links, "does not fit (see below)"])
                    notes.append(f"{species.name}, N = {row.num_links} does not fit: {row.infeasible_reason}")
                    continue
                o = row.optimum
                rows.append([species.name, o.num_links,
                             ", ".join(f"{v / MM:.1f}" for v in o.lengths_m),
                             ", ".join(f"{r * 100:.1f}" for r in o.ratios),
                             o.mean_s_sum_m2 / MM2, o.equal_s_sum_m2 / MM2,
                             (1 - o.mean_s_sum_m2 / o.equal_s_sum_m2) * 100 if o.equal_s_sum_m2 > 0 else None])
    print(format_table(
        ["species", "N", "lengths (mm)", "ratios (%)", "S_sum opt (mm²)", "S_sum equal (mm²)", "gain (%)"],
        rows,
        title=(f"N-link study: optimal lengths for N = 1…6, L_i ≥ {args.min_link:.1f} mm "
               f"(XM430: {MIN_LINK_LENGTH_M / MM:.1f} mm), {args.samples} samples per period, "
               f"first base: {args.base}")))
    for note in notes:
        print(note)


def run_optimize_links(args):
    """``fishdrake optimize-links``: the S_sum-optimal link lengths (eq. 7) for one link count, or
    with ``--study`` for N = 1…6, printed beside Table 3.1 and Table 4.1. Bad input raises
    ``ValueError`` before any work."""
    if args.links_mm is not None:  # one meaning per flag: --links is lengths in mm everywhere
        raise ValueError(f"--links {args.links_mm}: --links takes link lengths in mm (as in "
                         "`fishdrake waves --links 107.52,77.56,67.46`); give a number of links "
                         f"with --n-links, e.g. --n-links 3")
    _check_base(args.base)
    _check_samples(args.samples)
    if not np.isfinite(args.min_link) or args.min_link < 0:
        raise ValueError(f"--min-link must be a finite length ≥ 0 mm, got {args.min_link}")
    if args.study:
        if args.n_links is not None:
            raise ValueError(f"--n-links {args.n_links} does not apply with --study, which runs "
                             f"N = {STUDY_LINK_COUNTS.start}…{STUDY_LINK_COUNTS.stop - 1}; leave one of them out")
        names = SPECIES_NAMES if args.species is None else (args.species,)
        _print_study(args, [get_species(name) for name in names])
        return 0
    if args.n_links is None:
        args.n_links = DEFAULT_LINK_COUNT
    if args.n_links < 1:
        raise ValueError(f"--n-links must be a number of links ≥ 1, got {args.n_links}")
    _print_single_optimization(args, get_species(args.species or DEFAULT_SPECIES))
    return 0


# ------------------------------------------------------------------------ register


def register(subparsers):
    """Adds ``waves`` and ``optimize-links`` to the ``fishdrake`` subparsers."""
    waves = subparsers.add_parser(
        "waves", help="a species' body wave, its N-link discretization and S_sum (eq. 1–13)",
        description="Print a species' body wave, the joint amplitudes and phases of its "
                    "discretization onto rigid links next to the thesis's Table 5.1 drive, "
                    "and the error area S_sum (eq. 7).")
    waves.add_argument("--species", default=DEFAULT_SPECIES,
                       help=f"one of {', '.join(SPECIES_NAMES)} (default {DEFAULT_SPECIES})")
    waves.add_argument("--links", default=None, metavar="L1,L2,...",
                       help="link lengths in mm, comma-separated (default: Table 4.1, 107.52,77.56,67.46)")
    waves.add_argument("--base", default="follow", metavar="|".join(reversed(BASE_MODES)),
                       help="the first link's base follows the wave (default) or is pinned at the rig base")
    waves.add_argument("--samples", type=int, default=200, help="time samples over one period (default 200)")
    waves.add_argument("--min-link", type=float, default=MIN_LINK_LENGTH_M / MM, metavar="MM",
                       help=f"shortest link --links may give, in mm (default {MIN_LINK_LENGTH_M / MM}: the XM430 "
                            "servo; 0: any)")
    waves.add_argument("--plot", default=None, metavar="FILE.png",
                       help="also draw the wave, the chain at several instants, the envelope and S_sum")
    waves.set_defaults(func=run_waves)

    optimize = subparsers.add_parser(
        "optimize-links", help="optimal link lengths minimizing S_sum, and the N = 1…6 study",
        description="Minimize the period-mean S_sum (eq. 7) over the link lengths (scipy SLSQP) "
                    "and compare with the thesis's Tables 3.1 and 4.1.")
    optimize.add_argument("--species", default=None,
                          help=f"one of {', '.join(SPECIES_NAMES)} (default {DEFAULT_SPECIES}; "
                               "with --study, default all)")
    optimize.add_argument("--n-links", type=int, default=None, metavar="N",
                          help=f"number of links N (default {DEFAULT_LINK_COUNT}; not with --study)")
    # --links is link lengths in mm in every command; here it only earns a pointer to --n-links.
    optimize.add_argument("--links", dest="links_mm", default=None, help=argparse.SUPPRESS)
    optimize.add_argument("--min-link", type=float, default=MIN_LINK_LENGTH_M / MM, metavar="MM",
                          help=f"minimum link length in mm (default {MIN_LINK_LENGTH_M / MM}: the XM430 servo)")
    optimize.add_argument("--base", default="follow", metavar="|".join(reversed(BASE_MODES)),
                          help="the first link's base follows the wave (default) or is pinned")
    optimize.add_argument("--samples", type=int, default=64,
                          help="time samples per period in the cost (default 64)")
    optimize.add_argument("--study", action="store_true",
                          help="run N = 1…6 for each species (or --species) and print a table")
    optimize.set_defaults(func=run_optimize_links)
