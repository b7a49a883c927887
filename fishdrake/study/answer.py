"""The study's answer for a builder: one recommended design per species and N
(``recommended_designs``, the "Recommended designs" table) and the paragraph on the
thesis's question, how many links and which lengths (``links_paragraph``).

Which optimum to recommend is not in the thesis. The answer is taken at a stated biomimicry
budget: among the optima of one species × N whose verdict is "ok" (a solution status,
drivable within the motor line's margin, net thrust > 0) and whose S_sum is within the
budget (``DesignResult.s_sum_budget_m2``: DEFAULT_S_SUM_BUDGET_FACTOR = 1.5 × the S_sum
optimum's at that N, and at least 10 mm² above it, S_SUM_BUDGET_FLOOR_M2: a parameter of the
solve, which puts a front point there), the best by
``objective`` (DEFAULT_RECOMMENDATION = "thrust": Lighthill's mean, eq. 20, the thesis's figure
of merit, which does not depend on the drag coefficients eq. 19 leaves open), preferring
those the swim diagram confirmed and those with no idle joint. The unbounded thrust optimum
(10–36 × the S_sum optimum's S_sum) is no longer the answer: it follows the fish's wave no
better than a 2-link chain.

A joint whose motion amplitude (the first harmonic the design sets) is below
``idle_threshold_rad`` (DEFAULT_IDLE_JOINT_RAD = 3°) is idle: the design is in effect a tail of
fewer links (its "effective N"), and "how many links?" never answers with it over the smaller
tail. 3° is a choice: the idle joints of the unbudgeted study moved ≤ 1.8°, the working
joints of every design ≥ 8°; at a 61 mm pitch 3° moves the next joint by 3 mm.

Each row carries the calibration band (``DesignResult.band_labels``: the joint fit and each
species' own fit of the added-mass coefficient), the motion held fixed: Lighthill's mean
thrust is linear in m at a fixed motion, so the band is the thrust and speed each calibration
gives that motion (the servos' response to the loads of another m is not re-solved). A
design whose tip RMS lateral velocity is outside [1/EXTRAPOLATION_FACTOR, EXTRAPOLATION_FACTOR]
× that of the drive its own species' fit was made on (Table 5.1's) is flagged "extrapolated":
the fit says nothing about a tip that much faster or slower (the boxfish's fit is on a drive
moving its caudal joint alone).
"""

import numpy as np

#: The recommended optimum of each species × N maximizes this (see the module docstring).
DEFAULT_RECOMMENDATION = "thrust"
#: A joint whose motion amplitude is below this [rad] is idle (see the module docstring).
DEFAULT_IDLE_JOINT_RAD = np.deg2rad(3.0)
#: A design's tip RMS lateral velocity this many times its species' fitted drive's (or
#: 1/this) is outside what that fit was made on: its thrust extrapolates the fit (2.25× in
#: thrust, eq. 20 being quadratic in the tip's velocity).
EXTRAPOLATION_FACTOR = 1.5
_KEYS = {"speed": lambda d: d.check.speed_m_s, "thrust": lambda d: d.check.mean_thrust_n,
         "S_sum": lambda d: -d.check.s_sum_m2,
         # the most speed per electrical watt (``study.energy``; needs the design's result: ``_key``)
         "speed_per_watt": lambda d: d.speed_per_watt}
#: The objectives a recommendation can rank by (``fishdrake study links --recommend``).
RECOMMENDATION_OBJECTIVES = tuple(_KEYS)
#: (name, value in its unit, unit) of each objective's figure in ``links_paragraph``.
_FIGURES = {"speed": ("speed", lambda d: d.check.speed_m_s * 100, "cm/s"),
            "thrust": ("Lighthill thrust", lambda d: d.check.mean_thrust_n * 1e3, "mN"),
            "S_sum": ("S_sum", lambda d: d.check.s_sum_m2 * 1e6, "mm²"),
            "speed_per_watt": ("speed per electrical watt", lambda d: d.speed_per_watt * 100, "cm/s per W")}


def _key(objective, result, design):
    """The value ``objective`` ranks ``design`` by; "speed_per_watt" is computed from its
    result (``study.energy.speed_per_watt``) and kept on the design for the paragraph."""
    if objective == "speed_per_watt":
        from fishdrake.study.energy import speed_per_watt

        design.speed_per_watt = speed_per_watt(result, design)
    return _KEYS[objective](design)


def _confirmed(design):
    """Not contradicted by the swim diagram: tethered within tolerance, and free where run."""
    v = design.validation
    return v is None or (v.within_tolerance and (not np.isfinite(v.free_speed_m_s) or v.free_within_tolerance))


def idle_joints(design, threshold_rad=DEFAULT_IDLE_JOINT_RAD):
    """The joints (1-based) whose motion amplitude is below ``threshold_rad``."""
    return tuple(int(j) + 1 for j in np.flatnonzero(np.asarray(design.drive.amplitudes_rad) < threshold_rad))


def effective_links(design, threshold_rad=DEFAULT_IDLE_JOINT_RAD):
    """The design's link count less its idle joints: the tail it is in effect."""
    return len(design.lengths_m) - len(idle_joints(design, threshold_rad))


def within_budget(result, design):
    """Whether ``design``'s S_sum is within the study's biomimicry budget (always, without one)."""
    return bool(design.check.s_sum_m2 <= result.s_sum_budget_m2 * (1 + 1e-6))


def front_knee(result):
    """The front's knee: of the S_sum optimum and the thrust front (S_sum ascending), the point
    farthest above the chord between the two ends once S_sum and thrust are each scaled to
    [0, 1] (the most thrust gained per S_sum given up). None with fewer than three points."""
    points = sorted([d for d in [result.s_sum_design, *result.front] if d is not None and d.check.feasible],
                    key=lambda d: d.check.s_sum_m2)
    if len(points) < 3:
        return None
    s = np.array([d.check.s_sum_m2 for d in points])
    t = np.array([d.check.mean_thrust_n for d in points])
    if s[-1] <= s[0] or t[-1] <= t[0]:
        return None
    lift = (t - t[0]) / (t[-1] - t[0]) - (s - s[0]) / (s[-1] - s[0])
    return points[int(np.argmax(lift))]


def recommended_designs(results, objective=DEFAULT_RECOMMENDATION, idle_threshold_rad=DEFAULT_IDLE_JOINT_RAD):
    """[(DesignResult, OptimalDesign)] per species and N: among the optima whose verdict is
    "ok" and whose S_sum is within the budget, the best by ``objective``, those the swim
    diagram confirmed (or did not run) first, then those with no idle joint; rows with no
    such optimum are left out."""
    if objective not in _KEYS:
        raise ValueError(f"objective {objective!r}: choose one of {', '.join(_KEYS)}")
    chosen = []
    for r in results:
        candidates = [d for d in (r.designs if r.fits else []) if d.verdict == "ok" and within_budget(r, d)]
        if candidates:
            chosen.append((r, max(candidates, key=lambda d: (_confirmed(d), not idle_joints(d, idle_threshold_rad),
                                                             _key(objective, r, d)))))
    return chosen


_SHORT_BINDING = (("motor line, joint ", "line "), ("command range, joint ", "command "), ("joint range, joint ", "range "), ("heading, link ", "heading "),
                  ("frequency max", "f max"), ("frequency min", "f min"), (" idle (A = 0)", " idle"),
                  ("link ", "L"), (" minimum", " min"), ("S_sum bound", "ε"))


def short_binding(names):
    """The binding constraints in a table cell's words ("line 2, f max, L1 min, ε")."""
    out = []
    for name in names:
        for long, short in _SHORT_BINDING:
            name = name.replace(long, short)
        out.append(name)
    return ", ".join(out) if out else "none"


def _band(values, scale, fmt):
    if values is None or not len(values):
        return "—"
    return f"{np.min(values) * scale:{fmt}}–{np.max(values) * scale:{fmt}}"


def fit_note(result, design):
    """"within" or "EXTRAPOLATED ×r": the design's tip RMS velocity over its species' fitted drive's."""
    fitted = result.fitted_tip_rms_m_s
    if not (np.isfinite(fitted) and fitted > 0 and np.isfinite(design.check.tip_rms_m_s)):
        return "—"
    ratio = design.check.tip_rms_m_s / fitted
    inside = 1 / EXTRAPOLATION_FACTOR <= ratio <= EXTRAPOLATION_FACTOR
    return f"within (×{ratio:.2f})" if inside else f"EXTRAPOLATED ×{ratio:.2f}"


def _sensitivity_cells(result, design):
    """(Δ thrust with the margin raised, Δ thrust with the pitch raised) as text, relative to the
    budget point the re-solves started from."""
    base = result.budget_design
    cells = []
    for i in range(2):
        other = result.sensitivity[i] if len(result.sensitivity) > i else None
        if base is None or len(result.sensitivity) <= i:
            cells.append("not run")
        elif other is None:
            cells.append(f"N = {result.num_links} does not fit")
        elif other.verdict != "ok":
            cells.append(f"{other.perturbation}: {other.verdict}")
        else:
            change = other.check.mean_thrust_n / base.check.mean_thrust_n - 1
            cells.append(f"{change * 100:+.1f} %")
    return cells


def recommended_table(results, objective=DEFAULT_RECOMMENDATION, idle_threshold_rad=DEFAULT_IDLE_JOINT_RAD):
    """(headers, rows, notes) of ``recommended_designs``: lengths, the command sent to the
    servos (amplitudes, phases, frequency), S_sum against the budget, thrust and speed with
    their calibration bands, the fit's reach, effective N, motor duty, what binds, the
    answer's sensitivity to the margin and the pitch, the front's knee."""
    from fishdrake.study.solve import SENSITIVITY_MARGIN_STEP, SENSITIVITY_PITCH_STEP_M

    headers = ["species", "N", "effective N", "design", "lengths (mm)", "command amplitudes (°)",
               "command phases (°)", "f (Hz)", "S_sum (mm²)", "S_sum budget (mm²)", "thrust (mN)",
               "thrust band (mN)", "speed (cm/s)", "speed band (cm/s)", "fit", "motor duty", "binds",
               f"Δ thrust, margin +{SENSITIVITY_MARGIN_STEP * 100:g} %",
               f"Δ thrust, pitch +{SENSITIVITY_PITCH_STEP_M * 1e3:g} mm", "front knee (S_sum mm², thrust mN)",
               "swim diagram"]
    chosen = recommended_designs(results, objective, idle_threshold_rad)
    rows = [_recommended_row(r, d, idle_threshold_rad) for r, d in chosen]
    return headers, rows, _recommended_notes(results, chosen, objective, idle_threshold_rad)


def _recommended_row(r, d, idle_threshold_rad):
    """One row of ``recommended_table``: design ``d`` of study result ``r``."""
    c, drive, v = d.check, d.sent, d.validation
    check = "not run" if v is None else (f"{v.thrust_difference * 100:+.1f} % thrust, "
                                         f"{v.speed_difference * 100:+.1f} % rig speed"
                                         + ("" if not np.isfinite(v.free_speed_m_s) else
                                            f", {v.free_speed_difference * 100:+.1f} % free speed")
                                         + ("" if _confirmed(d) else ": MISS, see the validation notes"))
    idle = idle_joints(d, idle_threshold_rad)
    effective = f"{r.num_links - len(idle)}" + (f" (joint {', '.join(map(str, idle))} idle)" if idle else "")
    knee = front_knee(r)
    knee_text = "—" if knee is None else f"{knee.check.s_sum_m2 * 1e6:.0f}, {knee.check.mean_thrust_n * 1e3:.3g}"
    budget = "none" if not np.isfinite(r.s_sum_budget_m2) else f"{r.s_sum_budget_m2 * 1e6:.0f}"
    return [r.species, r.num_links, effective, d.label, ", ".join(f"{x * 1e3:.1f}" for x in c.lengths_m),
                 ", ".join(f"{x:.1f}" for x in np.rad2deg(drive.amplitudes_rad)),
                 ", ".join(f"{x:.1f}" for x in np.rad2deg(drive.phases_rad)), d.frequency_hz,
                 c.s_sum_m2 * 1e6, budget, c.mean_thrust_n * 1e3, _band(d.band_thrust_n, 1e3, ".3g"),
                 c.speed_m_s * 100, _band(d.band_speed_m_s, 100, ".3g"), fit_note(r, d),
                 ", ".join(f"{x:.2f}" for x in c.peak_motor_duty), short_binding(d.binding),
                 *_sensitivity_cells(r, d), knee_text, check]


def _recommended_notes(results, chosen, objective, idle_threshold_rad):
    """The notes under ``recommended_table``: how the designs were chosen, the budget, the
    margin and pitch, effective N, the bands, the frequency bound, the N − 1 seeding and the
    species × N with no acceptable optimum."""
    from fishdrake.study.solve import SENSITIVITY_MARGIN_STEP, SENSITIVITY_PITCH_STEP_M

    notes = [f"per species and N the {objective} optimum among those with a solution status, drivable within the "
             f"motor line's margin, net thrust > 0 and S_sum within the budget, preferring those the swim diagram "
             f"confirmed, then those with no idle joint (designs.csv holds every optimum unrounded); command: the goal "
             f"positions g_i = B_i sin(2π f t + ψ_i) sent to the servos with the gains of the swim diagram "
             f"(designs.csv: gains, offsets, the motion they produce); motor duty per joint, of the full line"]
    fitted = [r for r in results if r.fits]
    if fitted:
        margins = sorted({round(r.line_margin, 6) for r in fitted if np.isfinite(r.line_margin)})
        pitches = sorted({round(r.min_pitch_m * 1e3, 3) for r in fitted if np.isfinite(r.min_pitch_m)})
        factors = sorted({r.s_sum_budget_factor for r in fitted if np.isfinite(r.s_sum_budget_factor)})
        if factors:
            notes.append(f"S_sum budget: S_sum ≤ {', '.join(f'{x:g}' for x in factors)} × the S_sum optimum's (at least 10 mm² above it) at the "
                         f"same N (the front has a point there); front knee: the front's point farthest above the "
                         f"chord between its ends, S_sum and thrust each scaled to [0, 1]")
        if margins:
            notes.append(f"motor-line margin: {', '.join(f'{m * 100:g} %' for m in margins)} of the XM430's "
                         f"torque–speed line left unused (duty ≤ {', '.join(f'{1 - m:g}' for m in margins)})")
        if pitches:
            notes.append(f"minimum joint pitch: {', '.join(f'{p:g} mm' for p in pitches)} (the 46.5 mm case and half "
                         f"its 28.5 mm width for the hinge's clearance; the thesis built 67.5–107.5 mm links)")
        notes.append(f"effective N: N less the joints moving < {np.rad2deg(idle_threshold_rad):g}° (idle); Δ thrust: "
                     f"the budget point solved again with the margin +{SENSITIVITY_MARGIN_STEP * 100:g} % of the line "
                     f"or the pitch +{SENSITIVITY_PITCH_STEP_M * 1e3:g} mm, at the same budget, against the budget point")
        labels = next((r.band_labels for r in fitted if r.band_labels), ())
        masses = next((r.band_virtual_masses_kg_m for r in fitted if r.band_labels), None)
        if labels:
            notes.append("bands: Lighthill's thrust and the speed of the same motion under each calibration of the "
                         "added mass (" + ", ".join(f"{label} m = {m:.3g} kg/m" for label, m in zip(labels, masses))
                         + "), the motion held fixed (thrust linear in m at fixed motion; the servos' answer to "
                           "another m's loads not re-solved)")
            notes.append(f"fit: the tip's RMS lateral velocity over that of the Table 5.1 drive its species' fit was "
                         f"made on; EXTRAPOLATED outside ×{1 / EXTRAPOLATION_FACTOR:.2f}–×{EXTRAPOLATION_FACTOR:g}")
        bound = [(r, d) for r, d in chosen if "frequency max" in d.binding or "frequency min" in d.binding]
        if chosen:
            at_max = sum("frequency max" in d.binding for _, d in chosen)
            at_min = sum("frequency min" in d.binding for _, d in chosen)
            notes.append(f"frequency: {at_max} of {len(chosen)} recommended designs at the upper bound "
                         f"({'f max' if at_max else 'none'}), {at_min} at the lower, "
                         f"{len(chosen) - len(bound)} interior")
    seeded = [f"{r.species}, N = {r.num_links}: " + "; ".join(r.seeded) for r in fitted if r.seeded]
    tried = sum(1 for r in fitted if r.num_links - 1 in {x.num_links for x in fitted if x.species == r.species})
    if tried:
        notes.append(f"seeded from N − 1 (its design cut at one link with that joint idle, solved again): "
                     f"{len(seeded)} of {tried} species × N improved" + (": " + " | ".join(seeded) if seeded else ""))
    missing = sorted({(r.species, r.num_links) for r in results if r.fits} - {(r.species, r.num_links)
                                                                               for r, _ in chosen})
    for species, n in missing:
        notes.append(f"{species}, N = {n}: no optimum is acceptable within the budget (see the verdicts above)")
    return notes


def _by_n(results, species, pick):
    rows = {r.num_links: r for r in results if r.species == species and r.fits and r.designs}
    return {n: pick(r) for n, r in sorted(rows.items())}


def _s_sum_steps(s_sum):
    """"N a→b: S_sum ±x mm² (±y %)" for consecutive N (the relative change where S_sum ≥ 1 mm²)."""
    ns = list(s_sum)
    return ", ".join(f"N {a}→{b}: S_sum {s_sum[b] - s_sum[a]:+.3g} mm²"
                     + (f" ({(s_sum[b] / s_sum[a] - 1) * 100:+.0f} %)" if s_sum[a] >= 1.0 else "")
                     for a, b in zip(ns[:-1], ns[1:]))


def links_paragraph(results, objective=DEFAULT_RECOMMENDATION, idle_threshold_rad=DEFAULT_IDLE_JOINT_RAD):
    """The thesis's question in numbers, one design per N at the budget: per species, how the
    S_sum optimum and the recommended design's figure (its objective's) change with N, which
    N has most of it among the designs with no idle joint (a design with idle joints is in
    effect the smaller tail and is never the answer over it), and where three links stand."""
    chosen = {(r.species, r.num_links): d for r, d in recommended_designs(results, objective, idle_threshold_rad)}
    name, figure, unit = _FIGURES[objective]
    lines = []
    for species in dict.fromkeys(r.species for r in results):
        s_sum = _by_n(results, species, lambda r: r.s_sum_design.check.s_sum_m2 * 1e6)
        values = {n: figure(chosen[species, n]) for n in s_sum if (species, n) in chosen}
        if not s_sum:
            continue
        text = f"{species}: " + (f"the S_sum optimum under the servos, {_s_sum_steps(s_sum)}" if len(s_sum) > 1 else
                                 f"the S_sum optimum under the servos {next(iter(s_sum.values())):.3g} mm²")
        if values:
            idle = {n: effective_links(chosen[species, n], idle_threshold_rad) for n in values}
            text += (f"; the recommended design's {name} at the S_sum budget "
                     + ", ".join(f"N = {n}: {v:.3g} {unit} at {chosen[species, n].check.s_sum_m2 * 1e6:.3g} mm²"
                                 + ("" if idle[n] == n else f" (in effect {idle[n]} link{'s' if idle[n] != 1 else ''})")
                                 for n, v in values.items()))
            whole = {n: v for n, v in values.items() if idle[n] == n}
            if whole:
                best = max(whole, key=whole.get)
                text += f"; build N = {best}"
                skipped = [n for n in values if n > best and values[n] > values[best]]
                if skipped:
                    text += f" (N = {', '.join(map(str, skipped))} only more with idle joints)"
                if 3 in whole and best != 3:
                    text += f" (N = 3 reaches {whole[3] / whole[best] * 100:.0f} % of it)"
            else:
                fewest = min(idle.values())
                text += (f"; every recommended design has an idle joint: in effect {fewest} link"
                         f"{'s' if fewest != 1 else ''} (the wave moves no more joints)")
        lines.append(text + ".")
    return lines
