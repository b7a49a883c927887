"""The study's report in the thesis's units: the S_sum designs (``study_table``), the design
question's optima with what binds (``front_table``), the swim-diagram check
(``validation_table``), all three as text (``format_study``)."""

import numpy as np

from fishdrake.study.answer import short_binding
from fishdrake.study.designs import check_flags
from fishdrake.study.validation import (DEFAULT_VALIDATION_TIME_STEP_S, FREE_VALIDATION_STEPS_PER_PERIOD,
                                        VALIDATION_TOLERANCE)
from fishdrake.study.problem import ACTIVE_TOLERANCE, CONSTRAINT_TORQUE_FRACTION, LAST_LINK_SHELL_M


def _list(values, scale=1.0, fmt=".1f"):
    return ", ".join(format(v * scale, fmt) for v in values)


def warnings_of(results):
    """The warnings of the results whose designs fit the tail."""
    return [r.warning for r in results if r.fits and r.warning]


def study_table(results):
    """(headers, rows, notes) in the thesis's units: the wave-following chain and the S_sum
    optimum under the servos at the species' frequency."""
    headers = ["species", "N", "design", "lengths (mm)", "S_sum (mm²)", "peak τ (N·m)", "peak ω (rad/s)",
               "motor duty", "thrust (mN)", "speed (cm/s)", "servos"]
    rows, notes = [], []
    bases = sorted({r.base for r in results})
    if bases:
        notes.append(f"both designs of every row scored with the {' and '.join(bases)} base: the wave-following "
                     f"chain has its joints on the wave (eq. 8), the drivable optimum's joints are free, so its "
                     f"S_sum can be lower")
    masses = {(r.species, r.virtual_mass_kg_m, r.virtual_mass_source) for r in results
              if r.virtual_mass_source}
    if masses:
        notes.append("Lighthill's virtual mass m: " + "; ".join(
            f"{name} {m:.4g} kg/m from {source}" for name, m, source in sorted(masses)))
    bounds = [r.lower_bounds_m for r in results if r.fits and r.lower_bounds_m is not None]
    if bounds:
        servo_min, fin_min = min(float(b[:-1].min()) if b.size > 1 else np.inf for b in bounds), \
            max(float(b[-1]) for b in bounds)
        if np.isfinite(servo_min):
            notes.append(f"links ≥ {servo_min * 1e3:.1f} mm (the minimum joint pitch; optimize-links holds the "
                         f"46.5 mm case length) and the fin link ≥ {fin_min * 1e3:.1f} mm (the pitch, and at least the "
                         f"50 mm fin chord + {LAST_LINK_SHELL_M * 1e3:.1f} mm shell, which optimize-links does not "
                         f"require)")
    notes.append("wave-following: the lengths `fishdrake optimize-links --n-links N --base pinned` finds (joints "
                 "on the wave, S_sum-optimal; optimize-links' default base follows the wave, which the rig's pinned "
                 "first joint cannot); drivable opt.: the joints free to leave the wave under the servos' limits, a "
                 "different question, so shorter first links")
    notes.append("motor duty: the peak of |τ|/τ_stall + |ω|/ω₀ (the XM430's torque–speed line; > 1: the servo "
                 "cannot follow); thrust: eq. (20)'s period mean at U = 0; speed: the free swimmer's at its own speed U "
                 "(thrust and drag at U, measures.swimming_speed)")
    for warning in warnings_of(results):
        notes.append("WARNING: " + warning)
    for r in results:
        if not r.fits:
            rows.append([r.species, r.num_links, "—", "does not fit (see below)"])
            notes.append(f"{r.species}, N = {r.num_links}: {r.infeasible_reason}")
            continue
        for label, check in (("wave-following", r.kinematic), ("drivable opt.", r.drivable)):
            verdict = "; ".join(check_flags(check)) or "ok"
            rows.append([r.species, r.num_links, label, _list(check.lengths_m, 1e3), check.s_sum_m2 * 1e6,
                         float(check.peak_torque_nm.max()), float(check.peak_speed_rad_s.max()),
                         float(check.peak_motor_duty.max()), check.mean_thrust_n * 1e3, check.speed_m_s * 100,
                         verdict])
            if not check.feasible:
                notes.append(f"{r.species}, N = {r.num_links}, {label}: {check.reason}")
    return headers, rows, notes


def front_table(results):
    """(headers, rows, notes): every optimum of the design question per species and N."""
    headers = ["species", "N", "design", "lengths (mm)", "f (Hz)", "joint amplitudes (°)", "S_sum (mm²)", "thrust (mN)",
               "net thrust (mN)", "speed (cm/s)", "motor duty", "binds", "status"]
    rows, notes = [], []
    for r in results:
        if not r.fits or not r.designs:
            continue
        for d in r.designs:
            c = d.check
            status = "; ".join(([] if d.solver_success else ["WARNING " + d.solver_status]) + check_flags(c)) or "ok"
            rows.append([r.species, r.num_links, d.label, _list(c.lengths_m, 1e3), d.frequency_hz,
                         _list(np.rad2deg(d.drive.amplitudes_rad), 1.0, ".0f"), c.s_sum_m2 * 1e6,
                         c.mean_thrust_n * 1e3, c.net_thrust_n * 1e3, c.speed_m_s * 100,
                         float(c.peak_motor_duty.max()), short_binding(d.binding), status])
    if rows:
        ranges = sorted({(round(lo, 3), round(hi, 3)) for r in results if r.frequency_bounds_hz
                         for lo, hi in [r.frequency_bounds_hz]})
        notes.append("the front: max thrust subject to S_sum ≤ ε (ε-constraint; ε spread between the S_sum optimum "
                     "and the unbounded thrust optimum), lengths, amplitudes, phases and frequency free; "
                     f"frequency within {', '.join(f'{lo:g}–{hi:g} Hz' for lo, hi in ranges)}")
        notes.append(f"binds: constraints within {ACTIVE_TOLERANCE:g} of their bound at the solution — line j: "
                     f"the motor line |τ|/τ_stall + |ω|/ω₀ ≤ {CONSTRAINT_TORQUE_FRACTION} on joint j; range j: "
                     f"|θ_j| ≤ the joint range; heading j: |γ_j| ≤ the heading limit; f max/min: the frequency "
                     f"bounds; Lj min: link j at its minimum; ε: the S_sum bound; j idle: A_j = 0")
        notes.append("speed: the free swimmer's at its own speed U, the thrust and the drag at U (measures."
                     "swimming_speed); thrust and net thrust: the tethered rig's (U = 0); max speed: the maximum of "
                     "that swimming speed")
    return headers, rows, notes


def validation_table(results):
    """(headers, rows, notes) of the optimum runs in the swim diagram, where validated."""
    headers = ["species", "N", "design", "thrust study (mN)", "thrust sim (mN)", "Δ thrust", "net study (mN)",
               "net sim (mN)", "rig speed study (cm/s)", "rig speed sim (cm/s)", "Δ rig speed",
               "Δ thrust, tracked motion", "free speed study (cm/s)", "free speed sim (cm/s)", "Δ free speed",
               "verdict"]
    rows, notes = [], []
    for r in results:
        for d in (r.designs if r.fits else []):
            v = d.validation
            if v is None:
                continue
            tracked = v.tracked_thrust_difference
            rows.append([r.species, r.num_links, d.label, v.predicted_lighthill_thrust_n * 1e3,
                         v.lighthill_thrust_n * 1e3, f"{v.thrust_difference * 100:+.1f} %",
                         v.predicted_net_thrust_n * 1e3, v.net_thrust_n * 1e3, v.predicted_speed_m_s * 100,
                         v.speed_m_s * 100, f"{v.speed_difference * 100:+.1f} %", f"{tracked * 100:+.1f} %",
                         v.predicted_free_speed_m_s * 100, v.free_speed_m_s * 100,
                         f"{v.free_speed_difference * 100:+.1f} %",
                         _verdict(v)])
            if not v.within_tolerance:
                notes.append(f"{r.species}, N = {r.num_links}, {d.label}: {v.reason}")
            if np.isfinite(v.free_speed_m_s) and not v.free_within_tolerance:
                notes.append(f"{r.species}, N = {r.num_links}, {d.label}: the free swimmer's settled speed "
                             f"{v.free_speed_m_s * 100:.3g} cm/s is {v.free_speed_difference * 100:+.1f} % off the "
                             f"study's {v.predicted_free_speed_m_s * 100:.3g} cm/s"
                             + ("" if v.free_converged else " (settle_free_speed did not converge)"))
    if rows:
        step = "the scenario's step" if DEFAULT_VALIDATION_TIME_STEP_S is None else \
            f"{DEFAULT_VALIDATION_TIME_STEP_S * 1e3:g} ms steps"
        notes.insert(0, f"sim: simulate.run (tethered, the servos' PID on the MultibodyPlant, {step}) with the "
                        f"optimum's lengths and its command "
                        f"to the servos; the study predicts the motion the servos produce from it (servo_model). "
                        f"'tracked motion': the study's model on the joint motion the simulated servos produced; "
                        f"rig speed: the tethered rig's body driven by the load cell (U = 0 loads); free speed: the "
                        f"same tail and command in the free swim diagram (coupling: free, surge only, "
                        f"{FREE_VALIDATION_STEPS_PER_PERIOD} steps per period), settled by "
                        f"steady_state.settle_free_speed, against the study's swimming speed")
        tethered = sum(row[-1].startswith("within") or row[-1].startswith("free miss") for row in rows)
        free = [d.validation for r in results for d in (r.designs if r.fits else [])
                if d.validation is not None and np.isfinite(d.validation.free_speed_m_s)]
        notes.insert(1, f"within {VALIDATION_TOLERANCE * 100:g} %: tethered (thrust and rig speed) {tethered}/{len(rows)}"
                        + (f", free speed {sum(v.free_within_tolerance for v in free)}/{len(free)}" if free else ""))
    return headers, rows, notes


def _verdict(v):
    """The validation's verdict cell: tethered and free within tolerance, or which missed."""
    tethered = v.within_tolerance
    free = v.free_within_tolerance if np.isfinite(v.free_speed_m_s) else True
    if tethered and free:
        return f"within {VALIDATION_TOLERANCE * 100:g} %"
    if tethered:
        return "free miss: see note"
    return "see note"


def format_study(results, title=None, idle_threshold_rad=None, objective=None):
    """The study's report as text: the S_sum designs, the front, the recommended designs (ranked
    by ``objective``, default ``answer.DEFAULT_RECOMMENDATION``) and the warnings."""
    from fishdrake.report import format_table

    headers, rows, notes = study_table(results)
    text = format_table(headers, rows, float_format=".2f", title=title)
    text += ("\n" + "\n".join(notes) if notes else "")
    headers, rows, notes = front_table(results)
    if rows:
        text += "\n\n" + format_table(headers, rows, float_format=".3g",
                                      title="the design question: S_sum against thrust where the servos bind")
        text += "\n" + "\n".join(notes)
    headers, rows, notes = validation_table(results)
    if rows:
        text += "\n\n" + format_table(headers, rows, float_format=".1f", title="the optima in the swim diagram")
        text += "\n" + "\n".join(notes)
    return text + format_answer(results, objective=objective, idle_threshold_rad=idle_threshold_rad)


def format_answer(results, objective=None, idle_threshold_rad=None):
    """The "Recommended designs" section: the table and the paragraph on N ("" without optima);
    ``idle_threshold_rad``: below it a joint is idle (default ``answer.DEFAULT_IDLE_JOINT_RAD``)."""
    from fishdrake.report import format_table
    from fishdrake.study.answer import DEFAULT_IDLE_JOINT_RAD, DEFAULT_RECOMMENDATION, links_paragraph, recommended_table

    objective = DEFAULT_RECOMMENDATION if objective is None else objective
    idle = DEFAULT_IDLE_JOINT_RAD if idle_threshold_rad is None else idle_threshold_rad
    headers, rows, notes = recommended_table(results, objective, idle)
    if not rows and not any(note.endswith("(see the verdicts above)") for note in notes):
        return ""
    text = "\n\nRecommended designs\n" + format_table(headers, rows, float_format=".3g") + "\n" + "\n".join(notes)
    paragraph = links_paragraph(results, objective, idle)
    if paragraph:
        text += "\n\nHow many links?\n" + "\n".join(paragraph)
    return text
