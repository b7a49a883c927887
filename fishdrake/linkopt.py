"""Link-length optimization: minimize the period-averaged error area S_sum (eq. 7).

    minimize   mean_t S_sum(L, t)
    subject to Σ L_i = L_total,   L_i ≥ L_min

Solver: scipy's SLSQP. Why not Drake's MathematicalProgram here: the cost is a
black-box numeric function (a circle–wave root search per link and sample) with no
AutoDiffXd path through numpy's bisection, so Drake's solvers would only see finite
differences of the same function, and the problem is a small, smooth, equality- and
bound-constrained NLP — exactly what SLSQP solves in a few dozen cost evaluations.
(The servo-limit study, which adds dynamics, uses MathematicalProgram.)

SLSQP is local. Starts: equal lengths, the thesis's Table 4.1 ratios stretched to N
links, and the (N−1)-link optimum with a short link added at the tip, which makes the
optimum non-increasing in N when the minimum length allows it. The best is kept.
"""

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from fishdrake.kinematics import discretize, period_times
from fishdrake.tail_design import DEFAULT_LINK_LENGTHS_M, MIN_LINK_LENGTH_M


#: A chain with S_sum at or below this [mm²] matches its wave: S_sum ≥ 0, so no start does
#: better, and a start stops there. (At an exact match |h − g| has a kink where SLSQP's
#: finite differences never settle: the boxfish's 3 links ran 200 iterations, 2,804
#: evaluations and 6.6 s, for 6e-12 mm².)
MATCHED_S_SUM_MM2 = 1e-6


class _Matched(Exception):
    """Raised by the cost at a chain that matches its wave (``MATCHED_S_SUM_MM2``)."""

    def __init__(self, lengths):
        super().__init__()
        self.lengths = np.array(lengths, dtype=float)


class InfeasibleDesign(ValueError):
    """N links of at least L_min do not fit in the tail."""


@dataclass
class LinkOptimum:
    """The result of one link-length optimization: the species, link count, tail length, minimum
    link, the optimal lengths with their S_sum, and S_sum of the equal-length chain for
    comparison."""
    species: str
    num_links: int
    total_length_m: float
    min_link_length_m: float
    lengths_m: np.ndarray
    mean_s_sum_m2: float
    equal_s_sum_m2: float  # equal-length chain, for comparison
    evaluations: int
    base: str

    @property
    def ratios(self):
        return self.lengths_m / self.lengths_m.sum()


def mean_s_sum(wave, lengths, samples=64, base="follow"):
    """Period-averaged S_sum [m²] of a chain with these link lengths."""
    return discretize(wave, lengths, period_times(wave, samples), base=base).mean_s_sum


def optimize_link_lengths(wave, num_links, total_length_m=None, min_link_length_m=MIN_LINK_LENGTH_M,
                          samples=64, base="follow", species_name="", warm_start=None):
    """Optimal link lengths for ``wave`` (see the module docstring)."""
    n, total, lower = _checked_design(wave, num_links, total_length_m, min_link_length_m, samples, base)
    evaluations = [0]
    floor = np.maximum(lower, 1e-9)

    def project(lengths):
        """Onto Σ L = total, L ≥ lower: SLSQP may step a hair outside the bounds. The cost and
        the returned lengths both go through it, so the reported S_sum is that of the lengths."""
        slack = np.maximum(np.asarray(lengths, dtype=float), floor) - floor
        spare = total - floor.sum()
        return floor + (slack * (spare / slack.sum()) if slack.sum() > 0 else spare / n)

    def cost(lengths):
        evaluations[0] += 1
        return mean_s_sum(wave, project(lengths), samples, base) * 1e6  # mm²: well-scaled for SLSQP

    equal = np.full(n, total / n)
    equal_cost = cost(equal)
    if n == 1:
        return LinkOptimum(species_name, 1, total, min_link_length_m, equal, equal_cost * 1e-6,
                           equal_cost * 1e-6, evaluations[0], base)
    best_x, best_f = equal, equal_cost
    for start in _starting_points(n, total, min_link_length_m, warm_start):
        if best_f <= MATCHED_S_SUM_MM2:
            break
        for x in (project(start), project(_slsqp(cost, project(start), lower, total))):
            f = cost(x)
            if f < best_f:
                best_x, best_f = x, f
    return LinkOptimum(species_name, n, total, min_link_length_m, best_x, best_f * 1e-6,
                       equal_cost * 1e-6, evaluations[0], base)


def _checked_design(wave, num_links, total_length_m, min_link_length_m, samples, base):
    """(N, the total length [m], each link's lower bound [m]) of a link-length problem, or
    ValueError naming a bad argument, or InfeasibleDesign when N links cannot fit."""
    if int(num_links) != num_links or num_links < 1:
        raise ValueError(f"num_links must be an integer ≥ 1, got {num_links!r}")
    n = int(num_links)
    total = wave.tail_length_m if total_length_m is None else float(total_length_m)
    if not np.isfinite(total) or total <= 0:
        raise ValueError(f"total_length_m must be finite and > 0, got {total_length_m!r}")
    if total > wave.tail_length_m * (1 + 1e-12):
        raise ValueError(f"total_length_m = {total*1e3:.2f} mm exceeds the tail's "
                         f"{wave.tail_length_m*1e3:.2f} mm of body")
    if not np.isfinite(min_link_length_m) or min_link_length_m < 0:
        raise ValueError(f"min_link_length_m must be finite and ≥ 0, got {min_link_length_m!r}")
    if n * min_link_length_m > total * (1 + 1e-12):
        raise InfeasibleDesign(
            f"{n} links of at least {min_link_length_m*1e3:.1f} mm need {n*min_link_length_m*1e3:.1f} mm "
            f"but the tail is {total*1e3:.1f} mm long: at most {int(total // min_link_length_m)} links fit")
    # A pinned first link must reach the wave from the rig's axis: L_1 ≥ max_t |h(x_0, t)|.
    lower = np.full(n, float(min_link_length_m))
    if base == "pinned":
        offset = np.max(np.abs(wave.h(wave.tail_start_m, period_times(wave, samples))))
        lower[0] = max(lower[0], 1.001 * offset)
        if lower.sum() > total * (1 + 1e-12):
            raise InfeasibleDesign(
                f"with a pinned base the first link must be ≥ {lower[0]*1e3:.1f} mm to reach the wave; "
                f"with {n - 1} more of at least {min_link_length_m*1e3:.1f} mm the links need "
                f"{lower.sum()*1e3:.1f} mm but the tail is {total*1e3:.1f} mm long")
    return n, total, lower


def _starting_points(n, total, min_link_length_m, warm_start):
    """Equal links, the thesis's three-link proportions stretched to N, and (``warm_start``,
    the N − 1 optimum) that optimum with a short tip link added."""
    starts = [np.full(n, total / n)]
    thesis = np.interp(np.linspace(0, 1, n), np.linspace(0, 1, 3), DEFAULT_LINK_LENGTHS_M)
    starts.append(thesis * total / thesis.sum())
    if warm_start is not None and len(warm_start) == n - 1:
        tip = max(min_link_length_m, 1e-3 * total)
        grown = np.append(np.asarray(warm_start, dtype=float), tip)
        grown[:-1] *= (total - tip) / grown[:-1].sum()
        starts.append(grown)
    return starts


def _slsqp(cost, start, lower, total):
    """SLSQP on Σ L = total within the bounds from ``start``; stops early (returning those
    lengths) once the cost is at or below ``MATCHED_S_SUM_MM2``."""
    def cost_until_matched(lengths):
        f = cost(lengths)
        if f <= MATCHED_S_SUM_MM2:
            raise _Matched(lengths)
        return f

    try:
        return minimize(cost_until_matched, start, method="SLSQP", bounds=[(low, total) for low in lower],
                        constraints=[{"type": "eq", "fun": lambda L: (L.sum() - total) * 1e3}],
                        options={"ftol": 1e-10, "maxiter": 200}).x
    except _Matched as matched:
        return matched.lengths


@dataclass
class StudyRow:
    """One N of the N = 1…6 study: its optimum, or the reason N links of the minimum length do not
    fit."""
    num_links: int
    optimum: LinkOptimum = None
    infeasible_reason: str = ""


def link_count_study(wave, link_counts=range(1, 7), min_link_length_m=MIN_LINK_LENGTH_M,
                     samples=64, base="follow", species_name="", progress=None):
    """Optimum for each N. Rows whose N links cannot fit say so instead of a result."""
    rows, previous = [], None
    for n in link_counts:
        try:
            optimum = optimize_link_lengths(wave, n, None, min_link_length_m, samples, base,
                                            species_name, warm_start=previous)
            rows.append(StudyRow(n, optimum))
            previous = optimum.lengths_m
        except InfeasibleDesign as error:
            rows.append(StudyRow(n, None, str(error)))
            previous = None
        if progress is not None:
            progress.update(1)
    return rows
