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
