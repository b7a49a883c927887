"""The study's answer for a builder: one recommended design per species and N
(``recommended_designs``, the "Recommended designs" table) and the paragraph on the
thesis's question, how many links and which lengths (``links_paragraph``).

Which optimum to recommend is not in the thesis; it is the parameter ``objective`` with the
default DEFAULT_RECOMMENDATION = "thrust": the optimum with the most Lighthill mean thrust
(eq. 20) whose verdict is "ok" (a solution status, drivable, net thrust > 0), preferring
those the swim diagram confirmed within its tolerance: Lighthill's reactive thrust is the
thesis's figure of merit (eq. 20, Table 5.1) and does not depend on the drag coefficients the
thesis does not give (eq. 19's C_n, C_a: parameters here). "speed" takes the fastest optimum
(the net thrust's, which does carry them), "S_sum" the one closest to the wave.
"""

import numpy as np

#: The recommended optimum of each species × N maximizes this (see the module docstring).
DEFAULT_RECOMMENDATION = "thrust"
_KEYS = {"speed": lambda d: d.check.speed_m_s, "thrust": lambda d: d.check.mean_thrust_n,
         "S_sum": lambda d: -d.check.s_sum_m2}
#: (name, value in its unit, unit) of each objective's figure in ``links_paragraph``.
_FIGURES = {"speed": ("speed", lambda d: d.check.speed_m_s * 100, "cm/s"),
            "thrust": ("Lighthill thrust", lambda d: d.check.mean_thrust_n * 1e3, "mN"),
            "S_sum": ("S_sum", lambda d: d.check.s_sum_m2 * 1e6, "mm²")}


def _confirmed(design):
    v = design.validation
    return v is None or v.within_tolerance


def recommended_designs(results, objective=DEFAULT_RECOMMENDATION):
    """[(DesignResult, OptimalDesign)] per species and N: among the optima whose verdict is
    "ok", the best by ``objective`` of those the swim diagram confirmed (or did not run),
    else the best of the rest (the table's last column shows the miss); rows with no "ok"
    optimum are left out."""
    if objective not in _KEYS:
        raise ValueError(f"objective {objective!r}: choose one of {', '.join(_KEYS)}")
    chosen = []
    for r in results:
        candidates = [d for d in (r.designs if r.fits else []) if d.verdict == "ok"]
        if candidates:
            chosen.append((r, max(candidates, key=lambda d: (_confirmed(d), _KEYS[objective](d)))))
    return chosen


def recommended_table(results, objective=DEFAULT_RECOMMENDATION):
    """(headers, rows, notes) of ``recommended_designs``: lengths, the command sent to the
    servos (amplitudes, phases, frequency), thrust, speed, motor duty and what binds."""
    from fishdrake.study.report import short_binding

    headers = ["species", "N", "design", "lengths (mm)", "command amplitudes (°)", "command phases (°)", "f (Hz)",
               "thrust (mN)",
               "net thrust (mN)", "speed (cm/s)", "motor duty", "binds", "swim diagram"]
    rows = []
    for r, d in recommended_designs(results, objective):
        c, drive, v = d.check, d.sent, d.validation
        check = "not run" if v is None else (f"{v.thrust_difference * 100:+.1f} % thrust, "
                                             f"{v.speed_difference * 100:+.1f} % speed"
                                             + ("" if v.within_tolerance else ": MISS, see the validation notes"))
        rows.append([r.species, r.num_links, d.label, ", ".join(f"{x * 1e3:.1f}" for x in c.lengths_m),
                     ", ".join(f"{x:.1f}" for x in np.rad2deg(drive.amplitudes_rad)),
                     ", ".join(f"{x:.1f}" for x in np.rad2deg(drive.phases_rad)), d.frequency_hz,
                     c.mean_thrust_n * 1e3, c.net_thrust_n * 1e3, c.speed_m_s * 100,
                     ", ".join(f"{x:.2f}" for x in c.peak_motor_duty), short_binding(d.binding), check])
    notes = [f"per species and N the {objective} optimum among those with a solution status, drivable and with net "
             f"thrust > 0, preferring those the swim diagram confirmed (designs.csv holds every optimum unrounded); "
             f"command: the goal positions g_i = B_i sin(2π f t + ψ_i) sent to the servos with the gains of the "
             f"swim diagram (designs.csv: gains, offsets, the motion they produce); motor duty per joint"]
    missing = sorted({(r.species, r.num_links) for r in results if r.fits} - {(r.species, r.num_links)
                                                                               for r, _ in recommended_designs(results, objective)})
    for species, n in missing:
        notes.append(f"{species}, N = {n}: no optimum is acceptable (see the verdicts above)")
    return headers, rows, notes


def _by_n(results, species, pick):
    rows = {r.num_links: r for r in results if r.species == species and r.fits and r.designs}
    return {n: pick(r) for n, r in sorted(rows.items())}


def _s_sum_steps(s_sum):
    """"N a→b: S_sum ±x mm² (±y %)" for consecutive N (the relative change where S_sum ≥ 1 mm²)."""
    ns = list(s_sum)
    return ", ".join(f"N {a}→{b}: S_sum {s_sum[b] - s_sum[a]:+.3g} mm²"
                     + (f" ({(s_sum[b] / s_sum[a] - 1) * 100:+.0f} %)" if s_sum[a] >= 1.0 else "")
                     for a, b in zip(ns[:-1], ns[1:]))


def links_paragraph(results, objective=DEFAULT_RECOMMENDATION):
    """The thesis's question in numbers: per species, how the S_sum optimum and the
    recommended design's figure (its objective's) change with N, and where three links stand."""
    chosen = {(r.species, r.num_links): d for r, d in recommended_designs(results, objective)}
    name, figure, unit = _FIGURES[objective]
    lines = []
    for species in dict.fromkeys(r.species for r in results):
        s_sum = _by_n(results, species, lambda r: r.s_sum_design.check.s_sum_m2 * 1e6)
        if len(s_sum) < 2:
            continue
        values = {n: figure(chosen[species, n]) for n in s_sum if (species, n) in chosen}
        text = f"{species}: the S_sum optimum under the servos, {_s_sum_steps(s_sum)}"
        if values:
            best = max(values, key=values.get)
            text += (f"; the recommended design's {name} " + ", ".join(f"N = {n}: {v:.3g} {unit}"
                                                                      for n, v in values.items())
                     + f", most at N = {best}")
            if 3 in values and best != 3:
                text += f" (N = 3 reaches {values[3] / values[best] * 100:.0f} % of it)"
        lines.append(text + ".")
    return lines
