"""The study's figures: the S_sum designs against N (``plot_study``) and S_sum against thrust
where the servos bind (``plot_front``)."""

import numpy as np

from fishdrake.study.answer import recommended_designs
from fishdrake.study.models import ServoLimits
from fishdrake.study.report import warnings_of



def _unique_legend(axes):
    """(handles, labels) of every axis' legend entries, each label once, in first-seen order."""
    handles, labels = [], []
    for ax in axes:
        for h, l in zip(*ax.get_legend_handles_labels()):
            if l not in labels:
                handles.append(h)
                labels.append(l)
    return handles, labels

def _wrapped_title(figure, title, width_in, results=()):
    """The title wrapped to the figure's width (a long single line is cut at the edges),
    with a WARNING line when any solve of ``results`` ended without a solution status."""
    import textwrap

    characters = max(40, int(width_in * 11))  # ~11 characters per inch at the suptitle's 11 pt
    lines = textwrap.wrap(title or "", characters)
    warnings = warnings_of(results)
    if warnings:
        lines.append(f"WARNING: {len(warnings)} row(s) have solves without a solution status (red rings); "
                     f"see the table")
    if lines:
        figure.suptitle("\n".join(lines), fontsize=11)


def plot_study(results, path, limits=ServoLimits(), title=None, dpi=110):
    """S_sum, peak torque, peak speed, and predicted thrust and speed against N, per species;
    filled markers: the drivable optimum; open: the wave-following chain, crossed out (×)
    where the servos cannot drive it."""
    from fishdrake.plotting import _new_figure

    width = 13
    figure = _new_figure(width, 8)
    axes = figure.subplots(2, 3).ravel()
    quantities = [("S_sum (mm²)", lambda c: c.s_sum_m2 * 1e6),
                  ("peak joint torque (N·m)", None),
                  ("peak joint speed (rad/s)", lambda c: float(c.peak_speed_rad_s.max())),
                  ("predicted mean thrust (mN)", lambda c: c.mean_thrust_n * 1e3),
                  ("predicted speed (cm/s)", lambda c: c.speed_m_s * 100),
                  ("peak motor duty (torque–speed line)", lambda c: float(c.peak_motor_duty.max()))]
    species = list(dict.fromkeys(r.species for r in results))
    for ax, (label, get) in zip(axes, quantities):
        if get is None:
            _joint_torque_panel(ax, results, species, limits)
            continue
        for s_index, name in enumerate(species):
            color = f"C{s_index}"
            rows = [r for r in results if r.species == name and r.fits]
            ns = [r.num_links for r in rows]
            ax.plot(ns, [get(r.drivable) for r in rows], "o-", color=color, label=f"{name}, drivable optimum")
            ax.plot(ns, [get(r.kinematic) for r in rows], "o--", color=color, mfc="none",
                    label=f"{name}, wave-following")
            bad = [r for r in rows if not r.kinematic.feasible]
            if bad:
                ax.plot([r.num_links for r in bad], [get(r.kinematic) for r in bad], "x", color="k", ms=10,
                        mew=2, label="servos cannot drive" if s_index == 0 else None)
            failed = [r for r in rows if not r.solver_success]
            if failed:
                ax.plot([r.num_links for r in failed], [get(r.drivable) for r in failed], "o", mfc="none",
                        mec="tab:red", ms=12, mew=1.5, label="no solution status" if s_index == 0 else None)
        if "speed (rad" in label:
            ax.axhline(limits.speed_rad_s, color="tab:red", ls=":", label="no-load speed")
        if "duty" in label:
            ax.axhline(1.0, color="tab:red", ls=":", label="motor line")
        ax.set(xlabel="number of links N", ylabel=label)
        ax.set_xticks(sorted({r.num_links for r in results}))
    handles, labels = _unique_legend(axes)
    figure.legend(handles, labels, loc="outside lower center", ncol=4, fontsize=8)
    _wrapped_title(figure, title, width, results)
    figure.savefig(path, dpi=dpi)
    return path


def _joint_torque_panel(ax, results, species, limits):
    """Each joint's peak torque of the drivable optimum against its own limit, the stall
    torque, in per cent on a log scale: one digit marker per joint (1 at the base), the
    species side by side at each N."""
    width = 0.8 / max(len(species), 1)
    for s_index, name in enumerate(species):
        color = f"C{s_index}"
        for r in [r for r in results if r.species == name and r.fits]:
            share = r.drivable.peak_torque_nm / limits.torque_nm * 100
            n = share.size
            xs = r.num_links - 0.4 + width * (s_index + 0.5) + width * 0.8 * (np.arange(n) - (n - 1) / 2) / max(n, 1)
            ax.plot(xs, share, "-", color=color, lw=0.8, alpha=0.6,
                    label=f"{name}, drivable optimum" if r is not None else None)
            for j, (x, y) in enumerate(zip(xs, share)):
                ax.plot([x], [y], marker=f"${j + 1}$", color=color, ms=7, ls="none")
    ax.axhline(100.0, color="tab:red", ls=":", label="stall torque")
    ax.set_yscale("log")
    ax.set(xlabel="number of links N (digits: joint 1 at the base … N)",
           ylabel=f"peak torque per joint, % of stall ({limits.torque_nm:g} N·m)")
    ax.set_xticks(sorted({r.num_links for r in results}))
    ax.grid(True, which="both", alpha=0.3)


_MARKERS = (("motor line", "^", "motor line binds"), ("joint range", "D", "joint range binds"),
            ("heading", "v", "heading limit binds"), ("frequency", "s", "frequency bound binds"))


def _marker(binding):
    for key, marker, _ in _MARKERS:
        if any(name.startswith(key) for name in binding):
            return marker
    return "o"


def plot_front(results, path, title=None, dpi=110):
    """Per species: S_sum against Lighthill's mean thrust for each N — the thrust front
    (max thrust for S_sum ≤ ε), the S_sum optimum at its left end and the speed optimum —
    with the marker naming the first servo-side constraint that binds (the motor line
    before the joint range, the heading and the frequency bound). Crosses: the swim
    diagram's thrust where validated; hollow red rings: no solution status; stars: the
    recommended designs (``answer.recommended_designs``)."""
    from matplotlib.lines import Line2D

    from fishdrake.plotting import _new_figure

    species = list(dict.fromkeys(r.species for r in results if r.fits and r.designs))
    width = max(5.0 * len(species), 7.0)
    figure = _new_figure(width, 5.6)
    axes = np.atleast_1d(figure.subplots(1, max(len(species), 1), squeeze=False).ravel())
    counts = sorted({r.num_links for r in results if r.fits and r.designs})
    recommended = recommended_designs(results)
    for ax, name in zip(axes, species):
        for r in [r for r in results if r.species == name and r.fits and r.designs]:
            color = f"C{counts.index(r.num_links)}"
            chain = [r.s_sum_design, *r.front]
            ax.plot([d.check.mean_thrust_n * 1e3 for d in chain], [d.check.s_sum_m2 * 1e6 for d in chain], "-",
                    color=color, lw=1.2, label=f"N = {r.num_links}")
            for d in r.designs:
                x, y = d.check.mean_thrust_n * 1e3, d.check.s_sum_m2 * 1e6
                face = "white" if d.objective == "speed" else color
                ax.plot([x], [y], _marker(d.binding), color=color, mfc=face, ms=7)
                if not d.solver_success or not d.check.feasible:
                    ax.plot([x], [y], "o", mfc="none", mec="tab:red", ms=13, mew=1.5)
                if d.validation is not None:
                    ax.plot([d.validation.lighthill_thrust_n * 1e3], [y], "x", color=color, ms=7, mew=1.5)
                if any(d is chosen for _, chosen in recommended):
                    ax.plot([x], [y], "*", color=color, mec="k", ms=15, zorder=5)
        ax.set(xlabel="predicted mean thrust, eq. (20) at U = 0 (mN)", ylabel="S_sum (mm²)", title=name)
        ax.set_xscale("log")
        ax.grid(True, which="both", alpha=0.3)
    handles, labels = _unique_legend(axes)
    gray = dict(color="0.3", ls="none")
    handles += [Line2D([], [], marker=m, **gray, label=text) for _, m, text in _MARKERS]
    handles += [Line2D([], [], marker="o", **gray, label="no servo-side bind"),
                Line2D([], [], marker="o", mfc="white", **gray, label="max-speed design (open)"),
                Line2D([], [], marker="x", **gray, label="swim diagram (validated)"),
                Line2D([], [], marker="*", mec="k", ms=12, **gray, label="recommended design"),
                Line2D([], [], marker="o", mfc="none", mec="tab:red", ls="none", ms=11,
                       label="no solution status / cannot drive")]
    figure.legend(handles=handles, loc="outside lower center", ncol=max(2, min(6, int(width // 2.4))), fontsize=8)
    _wrapped_title(figure, title, width, results)
    figure.savefig(path, dpi=dpi)
    return path
