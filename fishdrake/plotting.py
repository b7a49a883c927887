"""Figures for fishdrake's results (matplotlib, Agg backend: no display needed).

Each ``plot_…`` function is independent: it takes results, draws one figure and writes
it to ``path`` (the format follows the file's extension). The ``draw_…`` helpers draw
one panel on a given Axes, so notebooks can compose their own figures. Plots are in
the thesis's units: lengths in mm, time in s, areas in mm².
"""

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

M_TO_MM = 1e3
M2_TO_MM2 = 1e6


def _wave_of(species_or_wave):
    return getattr(species_or_wave, "wave", species_or_wave)


def _new_figure(width_in, height_in):
    figure = Figure(figsize=(width_in, height_in), layout="constrained")
    FigureCanvasAgg(figure)  # Agg explicitly: never the interactive backend
    return figure


def instant_indices(times, count):
    """Indices of ``count`` samples spread evenly over ``times`` (the first included)."""
    times = np.asarray(times)
    count = max(1, min(int(count), times.size))
    return np.unique(np.linspace(0, times.size, count, endpoint=False).astype(int))


def wave_envelope(wave, x, samples=400):
    """max over one period of |h(x, t)| [m]: the envelope of any wave, numerically."""
    t = np.arange(samples) * wave.period_s / samples
    return np.max(np.abs(wave.h(np.asarray(x)[None, :], t[:, None])), axis=0)


def _instant_colors(count):
    from matplotlib import colormaps

    return colormaps["viridis"](np.linspace(0.0, 0.9, max(count, 1)))


def draw_wave_instants(ax, wave, times, x_start_m=0.0, points=400, colors=None, envelope=True,
                       linewidth=1.2, label_times=True, label="wave h(x, t)"):
    """The wave h(x, t) at each of ``times`` over [x_start_m, wave.domain_end_m], and its envelope."""
    x = np.linspace(x_start_m, wave.domain_end_m, points)
    colors = _instant_colors(len(times)) if colors is None else colors
    for n, (t, color) in enumerate(zip(times, colors)):
        text = f"t = {t:.3f} s" if label_times else (label if n == 0 else None)
        ax.plot(x * M_TO_MM, wave.h(x, t) * M_TO_MM, color=color, lw=linewidth, label=text)
    if envelope:
        env = wave_envelope(wave, x) * M_TO_MM
        ax.plot(x * M_TO_MM, env, "k--", lw=1.0, label="envelope max$_t$|h|")
        ax.plot(x * M_TO_MM, -env, "k--", lw=1.0)
    ax.set_xlabel("x along the body [mm]")
    ax.set_ylabel("lateral displacement h [mm]")


def draw_chain_instants(ax, chain, indices, colors=None, label="links"):
    """The discretized chain (base, joints, tip) at the given time-sample indices."""
    colors = _instant_colors(len(indices)) if colors is None else colors
    for n, (j, color) in enumerate(zip(indices, colors)):
        p = chain.points[j] * M_TO_MM
        ax.plot(p[:, 0], p[:, 1], "-o", color=color, lw=2.4, ms=4.5, mfc="white", mec=color,
                label=label if n == 0 else None)
    ax.set_xlabel("x along the body [mm]")
    ax.set_ylabel("lateral position y [mm]")


def draw_error_area(ax, wave, chain, index, points_per_link=80):
    """One instant: the wave, the chain and the error area S_sum between them (eq. 7)."""
    t = chain.times[index]
    p = chain.points[index]
    x = np.linspace(p[0, 0], p[-1, 0], 400)
    ax.plot(x * M_TO_MM, wave.h(x, t) * M_TO_MM, color="tab:blue", lw=1.5, label="wave h(x, t)")
    ax.plot(p[:, 0] * M_TO_MM, p[:, 1] * M_TO_MM, "-o", color="tab:red", lw=2.0, ms=4.5,
            mfc="white", label="links g(x)")
    for i in range(p.shape[0] - 1):
        xs = np.linspace(p[i, 0], p[i + 1, 0], points_per_link)
        g = p[i, 1] + (xs - p[i, 0]) / (p[i + 1, 0] - p[i, 0]) * (p[i + 1, 1] - p[i, 1])
        ax.fill_between(xs * M_TO_MM, wave.h(xs, t) * M_TO_MM, g * M_TO_MM, color="tab:orange",
                        alpha=0.5, lw=0, label="|h − g| (S_sum)" if i == 0 else None)
    ax.set_title(f"error area at t = {t:.3f} s: S_sum = {chain.s_sum[index] * M2_TO_MM2:.1f} mm²",
                 fontsize="medium")
    ax.set_xlabel("x along the body [mm]")
    ax.set_ylabel("lateral position [mm]")


def draw_s_sum(ax, chain, indices=(), colors=None):
    """S_sum over the sampled times [mm²], its mean, and markers at ``indices``."""
    s = chain.s_sum * M2_TO_MM2
    ax.plot(chain.times, s, color="tab:orange", lw=1.5, label="S_sum(t)")
    ax.axhline(chain.mean_s_sum * M2_TO_MM2, color="k", ls="--", lw=1.0,
               label=f"mean {chain.mean_s_sum * M2_TO_MM2:.1f} mm²")
    colors = _instant_colors(len(indices)) if colors is None else colors
    for n, (j, color) in enumerate(zip(indices, colors)):
        ax.plot(chain.times[j], s[j], "o", color=color, ms=5,
                label="instants drawn in (a), (b)" if n == 0 else None)
    ax.set_xlabel("time t [s]")
    ax.set_ylabel("S_sum [mm²]")
    ax.set_ylim(0.0, max(1.08 * s.max(), 1.0))  # ≥ 1 mm²: rounding noise of an exact fit reads as 0


def plot_wave_discretization(species, chain, path, instants=6, title=None, dpi=120):
    """The thesis's Figs. 3.2–3.5 in one figure, written to ``path``:

    (a) the body wave at several instants over the whole body, with its envelope and the
        tail's base; (b) the chain of links fitted to the wave at those instants; (c) the
        error area between links and wave at the instant of largest S_sum; (d) S_sum over
        the sampled period. ``species`` is a Species (or a bare BodyWave); ``chain`` a
        ``fishdrake.kinematics.DiscretizedChain`` of that wave. Returns ``path``.
    """
    wave = _wave_of(species)
    name = getattr(species, "name", type(wave).__name__)
    indices = instant_indices(chain.times, instants)
    colors = _instant_colors(len(indices))
    times = chain.times[indices]

    figure = _new_figure(11.0, 10.0)
    grid = figure.add_gridspec(3, 2, height_ratios=[1.0, 0.9, 1.0])
    ax_wave = figure.add_subplot(grid[0, :])
    ax_chain = figure.add_subplot(grid[1, :])
    ax_area = figure.add_subplot(grid[2, 0])
    ax_ssum = figure.add_subplot(grid[2, 1])

    x_head = min(0.0, wave.tail_start_m)
    draw_wave_instants(ax_wave, wave, times, x_start_m=x_head, colors=colors)
    ax_wave.axvline(wave.tail_start_m * M_TO_MM, color="0.4", lw=1.0, ls=":")
    ax_wave.axvspan(wave.tail_start_m * M_TO_MM, wave.domain_end_m * M_TO_MM, color="0.93", zorder=0,
                    label="robotic tail")
    ax_wave.set_title(f"(a) {name}: body wave over one period (T = {wave.period_s:.3f} s)",
                      fontsize="medium")
    low, high = ax_wave.get_ylim()
    ax_wave.set_ylim(low, high + 0.3 * (high - low))  # headroom for the legend
    ax_wave.legend(fontsize="small", ncol=4, loc="upper left")

    draw_wave_instants(ax_chain, wave, times, x_start_m=wave.tail_start_m, colors=colors,
                       linewidth=0.8, label_times=False)
    draw_chain_instants(ax_chain, chain, indices, colors=colors,
                        label=f"{chain.link_lengths.size} links (base {chain.base})")
    margin = 0.03 * wave.tail_length_m * M_TO_MM
    ax_chain.set_xlim(wave.tail_start_m * M_TO_MM - margin, wave.domain_end_m * M_TO_MM + margin)
    ax_chain.set_aspect("equal", adjustable="box")  # to scale, so the links' lengths read true
    lengths_mm = ", ".join(f"{v * M_TO_MM:.1f}" for v in chain.link_lengths)
    ax_chain.set_title(f"(b) the chain on the wave, true aspect ratio; L = {lengths_mm} mm",
                       fontsize="medium")
    ax_chain.legend(fontsize="small", loc="upper left", bbox_to_anchor=(1.02, 1.0))  # beside: the panel is to scale

    worst = int(np.argmax(chain.s_sum))
    draw_error_area(ax_area, wave, chain, worst)
    ax_area.set_title("(c) " + ax_area.get_title(), fontsize="medium")
    ax_area.legend(fontsize="small", loc="best")

    draw_s_sum(ax_ssum, chain, indices, colors)
    ax_ssum.set_title("(d) S_sum over the period (eq. 7)", fontsize="medium")
    ax_ssum.legend(fontsize="small", loc="lower right")

    if title:
        figure.suptitle(title)
    figure.savefig(path, dpi=dpi)
    return path


def species_period(scenario):
    """The period of the scenario's drive [s]."""
    from fishdrake.station import desired_trajectory

    return desired_trajectory(scenario).period_s


def _period_running_mean(values, per):
    """The mean of ``values`` over the ``per`` samples up to each one (one drive period)."""
    return np.convolve(values, np.ones(per) / per, mode="full")[: values.size]


def _draw_thrust(figure, slot, scenario, logs, summary, species):
    """The thrust panel in two axes sharing time: above, the instantaneous forces (the load
    cell's ±0.7 N inertial swing at 2f, the Lighthill term, the sensor's samples) against
    Table 5.1's max/min; below, their one-period running means on a scale of their own against
    the run's and the thesis's means, which the swing would squash onto zero."""
    from fishdrake import ports
    from fishdrake.sensors import sense_load_cell

    spec = slot.get_subplotspec().subgridspec(2, 1, height_ratios=(3, 2), hspace=0.08)
    slot.remove()
    ax = figure.add_subplot(spec[0])
    ax_mean = figure.add_subplot(spec[1], sharex=ax)
    t = logs.time_s
    window = t >= summary.window_s[0] - 1e-9  # the analysis window: whole periods at the end
    per = max(1, int(round(species_period(scenario) / (t[1] - t[0])))) if t.size > 1 else 1
    load = logs[ports.THRUST_MEASURED][:, 0]
    ax.plot(t[window], load[window] * 1e3, lw=1.0, label="load cell (net force on the rig)")
    ax_mean.plot(t[window], _period_running_mean(load, per)[window] * 1e3, lw=1.2,
                 label="load cell, 1-period running mean")
    if "sim.lighthill_thrust" in logs.signals:
        lighthill = logs["sim.lighthill_thrust"][:, 0]
        ax.plot(t[window], lighthill[window] * 1e3, lw=0.8, alpha=0.8, label="Lighthill term")
        ax_mean.plot(t[window], _period_running_mean(lighthill, per)[window] * 1e3, color="tab:orange", ls="-.",
                     lw=1.2, label="Lighthill term, 1-period running mean")
    sensed_t, sensed = sense_load_cell(t, load, scenario.load_cell)
    inside = sensed_t >= summary.window_s[0] - 1e-9
    ax.step(sensed_t[inside], sensed[inside] * 1e3, where="post", color="tab:purple", lw=1.0,
            label=f"sensed: {summary.sensor.split(',')[0]}")  # the full description is in the summary
    ref = species.reference
    if not ref.note:  # Table 5.1's max/min, where they can be compared
        for value in (ref.max_thrust_mN, ref.min_thrust_mN):
            ax.axhline(value, color="tab:red", ls="-.", lw=0.8)
        ax.plot([], [], color="tab:red", ls="-.", lw=0.8,
                label=f"thesis max/min {ref.max_thrust_mN:g} / {ref.min_thrust_mN:g} mN")
    ax_mean.axhline(summary.mean_thrust_n * 1e3, color="k", ls="--", label=f"mean {summary.mean_thrust_n*1e3:.1f} mN")
    ax_mean.axhline(ref.mean_thrust_mN, color="tab:red", ls=":", label=f"thesis mean {ref.mean_thrust_mN} mN")
    ax.set(ylabel="thrust (mN)",
           title=f"thrust, analysis window {summary.window_s[0]:.1f}–{summary.window_s[1]:.1f} s (cf. Fig. 5.5)")
    ax.tick_params(labelbottom=False)
    ax_mean.set(xlabel="time (s)", ylabel="period mean (mN)")
    # Below the axes: the legend never covers the peaks.
    handles, labels = ax.get_legend_handles_labels()
    mean_handles, mean_labels = ax_mean.get_legend_handles_labels()
    ax_mean.legend(handles + mean_handles, labels + mean_labels, fontsize=7, loc="upper center",
                   bbox_to_anchor=(0.5, -0.45), ncol=2, frameon=False, columnspacing=1.0, handlelength=1.6)


def plot_run(result, path, periods_shown=3, dpi=110):
    """The four views of a simulated run: thrust over time with its mean (Fig. 5.5),
    the joints' and tip's paths against the ideal wave (Fig. 3.10), commanded vs
    measured joint angles (Fig. 3.8) and the forward speed over time."""
    from fishdrake import ports
    from fishdrake.kinematics import discretize, period_times, planar_chain_points
    from fishdrake.species import get_species

    scenario, logs, summary = result.scenario, result.logs, result.summary
    species = get_species(scenario.species)
    t = logs.time_s
    figure = _new_figure(12, 8.5)
    axes = figure.subplots(2, 2)
    title = (f"{species.name}: {scenario.trajectory} drive, {scenario.coupling}, "
             f"m = {summary.virtual_mass_kg_m:.2f} kg/m")
    figure.suptitle(title)

    _draw_thrust(figure, axes[0, 0], scenario, logs, summary, species)

    ax = axes[0, 1]
    lengths = np.asarray(scenario.tail.link_lengths_m)
    x0 = species.wave.tail_start_m
    ideal_t = period_times(species.wave, 200)
    try:
        ideal = discretize(species.wave, lengths, ideal_t, base=scenario.discretization_base)
        ideal_points = ideal.points
    except ValueError:
        ideal_points = None
    last = t >= t[-1] - species.drive.period_s * 1.0
    measured = planar_chain_points(logs[ports.POSITION_MEASURED][last], lengths, (x0, 0.0))
    colors = ["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown"]
    for j in range(1, lengths.size + 1):
        c = colors[(j - 1) % len(colors)]
        name = "tip" if j == lengths.size else f"joint {j + 1}"
        ax.plot(measured[:, j, 0] * M_TO_MM, measured[:, j, 1] * M_TO_MM, color=c, lw=1.2,
                label=f"{name}, simulated")
        if ideal_points is not None:
            ax.plot(ideal_points[:, j, 0] * M_TO_MM, ideal_points[:, j, 1] * M_TO_MM, color=c, ls="--", lw=0.9,
                    label=f"{name}, ideal wave")
    ax.set(xlabel="x along the body (mm)", ylabel="lateral h (mm)",
           title=f"joint and tip paths, last period {t[last][0]:.1f}–{t[-1]:.1f} s (cf. Fig. 3.10)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=7, ncol=2)

    ax = axes[1, 0]
    shown = t >= t[-1] - periods_shown * species.drive.period_s
    from fishdrake.simulate import reference_positions

    commanded = np.rad2deg(reference_positions(scenario, t[shown]))  # the drive itself, not the lead-shifted goal
    measured_q = np.rad2deg(logs[ports.POSITION_MEASURED][shown])
    for j in range(commanded.shape[1]):
        c = colors[j % len(colors)]
        ax.plot(t[shown], commanded[:, j], color=c, ls="--", lw=1, label=f"θ{j + 1} commanded")
        ax.plot(t[shown], measured_q[:, j], color=c, lw=1.2, label=f"θ{j + 1} measured")
    ax.set(xlabel="time (s)", ylabel="joint angle (deg)",
           title=f"joint tracking, last {periods_shown} periods {t[shown][0]:.1f}–{t[-1]:.1f} s (cf. Fig. 3.8)")
    ax.legend(fontsize=7, ncol=2)

    ax = axes[1, 1]
    ax.plot(t, logs["swim_state"][:, 3] * 100, lw=0.6, alpha=0.7, label="surge speed u")
    if t.size > 1:
        per = max(1, int(round(species_period(scenario) / (t[1] - t[0]))))
        mean_u = np.convolve(logs["swim_state"][:, 3], np.ones(per) / per, mode="valid")
        ax.plot(t[per - 1:], mean_u * 100, color="tab:blue", lw=1.6, label="period mean of u")
    ax.axhline(summary.steady_speed_m_s * 100, color="tab:blue", ls="--", lw=0.8,
               label=f"steady speed (last period's mean): {summary.steady_speed_m_s*100:.1f} cm/s")
    ax.axhline(summary.speed_from_mean_thrust_m_s * 100, color="k", ls="--",
               label=f"eq. (28) with the mean thrust: {summary.speed_from_mean_thrust_m_s*100:.1f} cm/s")
    ax.axhline(species.reference.forward_speed_cm_s, color="tab:red", ls=":", label=f"thesis {species.reference.forward_speed_cm_s} cm/s")
    ax.set(xlabel="time (s)", ylabel="forward speed (cm/s)", title=f"swim speed (eq. 22–28), whole run 0–{t[-1]:.0f} s")
    ax.legend(fontsize=7, loc="lower right")
    figure.savefig(path, dpi=dpi)
    return path


def plot_energy(result, path, periods_shown=2, dpi=110):
    """Where each servo's energy goes (``fishdrake.energy``): per joint, the window's mean
    electrical input stacked by standby, copper loss, friction loss and the shaft's
    mechanical power (with the part that reaches the water through that joint marked),
    and the electrical power per joint over the last ``periods_shown`` periods."""
    account = result.summary.energy
    if not account:
        return None
    logs, summary = result.logs, result.summary
    n = len(account["electrical_power_per_joint_w"])
    figure = _new_figure(12, 4.8)
    axes = figure.subplots(1, 2)
    figure.suptitle(f"{summary.species} ({summary.coupling}): power, window {summary.window_s[0]:.1f}–"
                    f"{summary.window_s[1]:.1f} s; P_el total {account['electrical_power_w']:.2f} W")
    ax = axes[0]
    joints = np.arange(1, n + 1)
    bottom = np.zeros(n)
    for key, label, color in (("standby", "standby V·I_sb", "tab:gray"), ("copper", "copper loss R·i²", "tab:orange"),
                              ("friction", "friction loss b·ω²", "tab:red"),
                              ("mechanical", "shaft power τ·ω", "tab:blue")):
        values = np.array(account[f"{key}_power_per_joint_w"])
        ax.bar(joints, values, bottom=bottom, color=color, label=label, width=0.6)
        bottom = bottom + values
    water = np.array(account["water_power_per_joint_w"])
    ax.scatter(joints, bottom - np.array(account["mechanical_power_per_joint_w"]) + water, marker="_", s=600,
               color="k", zorder=3, label="of which into the water through the joint")
    ax.set(xticks=joints, xticklabels=[f"joint {j}" for j in joints], ylabel="period-mean power (W)",
           title="mean electrical input per joint, stacked by where it goes")
    ax.legend(fontsize=7, loc="upper left")
    ax = axes[1]
    t = logs.time_s
    shown = t >= t[-1] - periods_shown * species_period(result.scenario)
    if "energy.electrical" in logs.signals:
        power = logs["energy.electrical"][shown]
        for j in range(n):
            ax.plot(t[shown], power[:, j], lw=1.0, label=f"joint {j + 1}")
        ax.plot(t[shown], power.sum(axis=1), color="k", lw=1.4, label="total")
        ax.axhline(account["electrical_power_w"], color="k", ls="--", lw=0.8,
                   label=f"window mean {account['electrical_power_w']:.2f} W")
    ax.set(xlabel="time (s)", ylabel="electrical input (W)", title=f"electrical power, last {periods_shown} periods")
    ax.legend(fontsize=7, ncol=2)
    figure.savefig(path, dpi=dpi)
    return path
