"""Discretization of a body wave onto N rigid links (thesis §3.1.2, eq. 7–13), the
planar chain, its Denavit–Hartenberg form (Table 3.2, eq. 18) and a first-harmonic fit.

Choices the thesis leaves open, each a parameter:
  * ``base``: "follow" (default) puts the first link's base on the wave,
    (x_tail_start, h(x_tail_start, t)), as eq. (8) reads (h_Base is a point of the wave)
    and as the thesis derived its drives; "pinned" puts it at the fixed rig base,
    (x_tail_start, 0), which is what the rig, whose base cannot move, can realize.
    The servo angles θ are the same kind of quantity either way; "pinned" fits the
    whole lateral offset with the links, "follow" only the wave's shape.
  * Which intersection of the circle (eq. 8) with the wave ends a link: the first one
    downstream of the link's base. F(x) = (x − x_b)² + (h(x) − y_b)² − L² is −L² < 0 at
    x = x_b for a base on the wave and ≥ 0 at x = x_b + L, so a root always exists in
    (x_b, x_b + L] when the wave is defined there; we scan that interval on ``scan_points``
    samples for the first sign change and bisect it to machine precision. A pinned base
    can sit off the wave by more than L (F(x_b) ≥ 0): then the first root is where the
    wave enters the circle, and if it never does, a ValueError names the link and sample. The first root moves continuously
    with t wherever the wave crosses the circle transversally.
  * Link angles: γ_i = atan2(Δy, Δx) (eq. 9 prints tan(Δx/Δy)); servo angles
    θ_1 = γ_1, θ_i = γ_i − γ_{i−1} (eq. 11–13), wrapped to (−π, π].
"""

from dataclasses import dataclass

import numpy as np

BASE_MODES = ("pinned", "follow")


def _wrap(angle):
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


def validate_link_lengths(link_lengths, available_length_m=None):
    """Returns the link lengths as a float array, or raises ValueError naming the link."""
    lengths = np.asarray(link_lengths, dtype=float).ravel()
    if lengths.size < 1:
        raise ValueError("at least one link length is needed (N ≥ 1)")
    for i, length in enumerate(lengths):
        if not np.isfinite(length) or length <= 0:
            raise ValueError(f"link {i + 1} has length {float(length)!r} m; link lengths must be finite and > 0")
    if available_length_m is not None and lengths.sum() > available_length_m * (1 + 1e-12):
        raise ValueError(
            f"the links total {lengths.sum()*1e3:.2f} mm but only {available_length_m*1e3:.2f} mm "
            "of body lie between the tail's start and the body's end")
    return lengths


def _validate_times(times):
    times = np.atleast_1d(np.asarray(times, dtype=float))
    if times.ndim != 1:
        raise ValueError(f"times must be a 1-D array, got shape {times.shape}")
    bad = np.flatnonzero(~np.isfinite(times))
    if bad.size:
        raise ValueError(f"time sample {bad[0]} is {float(times[bad[0]])!r}; times must be finite")
    return times


@dataclass
class DiscretizedChain:
    """The chain fitted to a wave at each time sample. Shapes: T time samples, N links."""

    times: np.ndarray  # (T,) [s]
    link_lengths: np.ndarray  # (N,) [m]
    points: np.ndarray  # (T, N+1, 2) base, joints and tip, world x/y [m]
    point_velocities: np.ndarray  # (T, N+1, 2) [m/s]
    gamma: np.ndarray  # (T, N) absolute link angles [rad], eq. (9) corrected
    gamma_dot: np.ndarray  # (T, N) [rad/s]
    theta: np.ndarray  # (T, N) relative servo angles [rad], eq. (11–13)
    theta_dot: np.ndarray  # (T, N) [rad/s]
    error_area: np.ndarray  # (T, N) ∫|h − g| dx per link [m²], eq. (7)
    base: str

    @property
    def tip(self):
        return self.points[:, -1, :]

    @property
    def tip_velocity(self):
        return self.point_velocities[:, -1, :]

    @property
    def s_sum(self):
        """S_sum per time sample [m²] (eq. 7)."""
        return self.error_area.sum(axis=1)

    @property
    def mean_s_sum(self):
        """S_sum averaged over the samples (a period when the samples span one) [m²]."""
        return float(self.s_sum.mean())


def period_times(wave, samples=200):
    """``samples`` uniform instants over one period of ``wave``, endpoint excluded."""
    if int(samples) != samples or samples < 1:
        raise ValueError(f"samples must be a positive integer, got {samples!r}")
    return np.arange(int(samples)) * wave.period_s / samples


def discretize(wave, link_lengths, times, base="follow", scan_points=64, area_points=65):
    """Fits N links of the given lengths to ``wave`` at each of ``times`` (eq. 8–13)
    and measures the error area (eq. 7). See the module docstring for the choices."""
    if base not in BASE_MODES:
        raise ValueError(f"base must be one of {BASE_MODES}, got {base!r}")
    if wave.frequency_hz <= 0 or not np.isfinite(wave.frequency_hz):
        raise ValueError(f"the wave's frequency must be > 0 Hz, got {wave.frequency_hz!r}")
    lengths = validate_link_lengths(link_lengths, wave.tail_length_m)
    times = _validate_times(times)
    T, N = times.size, lengths.size

    points = np.zeros((T, N + 1, 2))
    velocities = np.zeros((T, N + 1, 2))
    x0 = wave.tail_start_m
    points[:, 0, 0] = x0
    if base == "follow":
        points[:, 0, 1] = wave.h(x0, times)
        velocities[:, 0, 1] = wave.dh_dt(x0, times)

    fractions = np.linspace(0.0, 1.0, scan_points + 1)[1:]
    for i, length in enumerate(lengths):
        x_end = _link_end_on_wave(wave, times, points[:, i], length, i, fractions)
        points[:, i + 1] = np.stack([x_end, wave.h(x_end, times)], axis=-1)
        velocities[:, i + 1] = _link_end_velocity(wave, times, points[:, i], velocities[:, i], x_end)

    gamma, gamma_dot, theta, theta_dot = _link_and_joint_angles(points, velocities, lengths)
    error_area = link_error_areas(wave, points, times, area_points)
    return DiscretizedChain(times, lengths, points, velocities, gamma, gamma_dot, theta, theta_dot,
                            error_area, base)


def _link_end_on_wave(wave, times, base_points, length, link_index, fractions):
    """x of link ``link_index``'s far end at each time (eq. 8): the first point downstream
    of its base (``base_points`` [T, 2]) where the circle of radius ``length`` meets the wave,
    bracketed on a scan of ``fractions`` of L and bisected to 1e-15 m. ValueError naming the
    link and time sample when the circle never meets the wave inside the body."""
    xb, yb = base_points[:, 0], base_points[:, 1]
    T = times.size
    x_end_domain = wave.domain_end_m

    def residual(x):
        return (x - xb[:, None]) ** 2 + (wave.h(x, times[:, None]) - yb[:, None]) ** 2 - length**2

    xs = xb[:, None] + fractions[None, :] * length
    inside = xs <= x_end_domain * (1 + 1e-12)
    F = np.where(inside, residual(np.minimum(xs, x_end_domain)), -np.inf)
    # A root exactly at x_b + L (a straight wave, e.g. ending at the body's end) shows as
    # F ≈ −2L·1e-15 from the joints' bisection error: allow it (a 5e-11·L length error).
    tolerance = -1e-10 * length**2
    # F(x_b) < 0 unless a pinned base is off the wave by ≥ L; then the first root downstream
    # is where the wave enters the circle, so look for the first change of sign either way.
    outside_at_base = residual(xb[:, None])[:, 0] >= tolerance
    crossed = np.isfinite(F) & ((F >= tolerance) != outside_at_base[:, None])
    found = crossed.any(axis=1)
    if not found.all():
        j = int(np.flatnonzero(~found)[0])
        why = (f"the pinned base is {abs(wave.h(xb[j], times[j]) - yb[j])*1e3:.2f} mm from the wave, "
               "farther than L, and the circle never reaches the wave downstream; lengthen this link "
               "or let the base follow the wave" if outside_at_base[j] else
               f"the circle around its base at x = {xb[j]*1e3:.2f} mm leaves the body (which ends at "
               f"x = {x_end_domain*1e3:.2f} mm) or the wave's defined part before crossing the wave; "
               "shorten the links or lengthen the body")
        raise ValueError(
            f"link {link_index + 1} (L = {length*1e3:.2f} mm) does not meet the wave at time sample {j} "
            f"(t = {times[j]:.6g} s): {why}")
    k = np.argmax(crossed, axis=1)
    lo = np.where(k == 0, xb, xs[np.arange(T), k - 1])
    hi = xs[np.arange(T), k]
    for _ in range(60):  # bisection: F(lo) on the base's side of 0, F(hi) on the other
        mid = 0.5 * (lo + hi)
        f_mid = residual(mid[:, None])[:, 0]
        base_side = (f_mid >= 0) == outside_at_base
        lo = np.where(base_side, mid, lo)
        hi = np.where(base_side, hi, mid)
        if np.max(hi - lo) < 1e-15:
            break
    return 0.5 * (lo + hi)


def _link_end_velocity(wave, times, base_points, base_velocities, x_end):
    """(ẋ, ẏ) [T, 2] of a link's far end riding the wave at ``x_end``, from differentiating
    eq. (8) along the wave: Δx(ẋ_e − ẋ_b) + Δy(h_x ẋ_e + h_t − ẏ_b) = 0."""
    dx, dy = x_end - base_points[:, 0], wave.h(x_end, times) - base_points[:, 1]
    h_x, h_t = wave.dh_dx(x_end, times), wave.dh_dt(x_end, times)
    xb_dot, yb_dot = base_velocities[:, 0], base_velocities[:, 1]
    x_dot = (dx * xb_dot + dy * (yb_dot - h_t)) / (dx + dy * h_x)
    return np.stack([x_dot, h_x * x_dot + h_t], axis=-1)


def _link_and_joint_angles(points, velocities, lengths):
    """(γ, γ̇, θ, θ̇): each link's absolute angle and rate, and the relative joint angles
    (θ_1 = γ_1, θ_i = γ_i − γ_{i−1} wrapped) and rates of the chain's joint points."""
    deltas = np.diff(points, axis=1)
    delta_dots = np.diff(velocities, axis=1)
    gamma = np.arctan2(deltas[..., 1], deltas[..., 0])
    gamma_dot = (deltas[..., 0] * delta_dots[..., 1] - deltas[..., 1] * delta_dots[..., 0]) / lengths**2
    theta = np.concatenate([gamma[:, :1], _wrap(np.diff(gamma, axis=1))], axis=1)
    theta_dot = np.concatenate([gamma_dot[:, :1], np.diff(gamma_dot, axis=1)], axis=1)
    return gamma, gamma_dot, theta, theta_dot


def link_error_areas(wave, points, times, area_points=65):
    """∫_{x_b}^{x_e} |h(x, t) − g(x)| dx for each link (eq. 7), g the straight link.

    Composite trapezoid rule on ``area_points`` nodes per link. Returns (T, N) [m²]."""
    s = np.linspace(0.0, 1.0, area_points)
    base, end = points[:, :-1, :], points[:, 1:, :]  # (T, N, 2)
    x = base[..., 0, None] + s * (end[..., 0, None] - base[..., 0, None])  # (T, N, P)
    g = base[..., 1, None] + s * (end[..., 1, None] - base[..., 1, None])
    gap = np.abs(wave.h(x, np.asarray(times)[:, None, None]) - g)
    return np.trapezoid(gap, x, axis=-1)


def _trapezoid_weights(area_points):
    """Weights w_k on the unit interval's uniform nodes: ∫₀¹ f ds ≈ Σ w_k f(s_k)."""
    w = np.full(area_points, 1.0 / (area_points - 1))
    w[[0, -1]] *= 0.5
    return w


def _interpolated_abs_segments(a, b):
    """∫₀¹ |(1 − s) a + s b| ds and its partial derivatives in a and b (elementwise).

    Where a and b differ in sign the line crosses zero inside the segment:
    (a² + b²) / (2(|a| + |b|)); else (|a| + |b|)/2. The two agree, with their first
    derivatives, where a or b is 0, so the sum over segments is C¹ in the nodes' values
    (unlike the trapezoid rule on |·|, which has a kink wherever a node's gap is 0)."""
    total = np.abs(a) + np.abs(b)
    crossing = (a * b < 0)
    safe = np.where(crossing, total, 1.0)
    value = np.where(crossing, (a**2 + b**2) / (2 * safe), 0.5 * total)
    d_a = np.where(crossing, (2 * a * safe - (a**2 + b**2) * np.sign(a)) / (2 * safe**2), 0.5 * np.sign(a))
    d_b = np.where(crossing, (2 * b * safe - (a**2 + b**2) * np.sign(b)) / (2 * safe**2), 0.5 * np.sign(b))
    return value, d_a, d_b


def link_error_area_gradients(wave, points, point_derivatives, times, area_points=65, quadrature="trapezoid",
                              smoothing_m=0.0):
    """``link_error_areas`` and their derivatives with respect to M parameters.

    ``quadrature="smooth"``: the trapezoid rule on the smoothed gap √((h − g)² + δ²),
    δ = ``smoothing_m`` > 0: infinitely differentiable even where a link lies exactly on the
    wave (|h − g| ≡ 0 is a kink there), and an upper bound of both other rules (at most δ
    × the link's x span above the trapezoid's).

    ``quadrature="linear"`` integrates |·| of the gap's piecewise-linear interpolant on the
    same nodes exactly instead (``_interpolated_abs_segments``): within the quadrature error
    of the trapezoid rule, and continuously differentiable, which a gradient-based solver
    needs to certify an optimum where links cross the wave.

    ``point_derivatives`` (T, N+1, 2, M) holds ∂p/∂z of the chain's points. Each area is
    the trapezoid rule A = (x_e − x_b) Σ_k w_k |h(x_k, t) − g_k| on the nodes
    x_k = x_b + s_k (x_e − x_b), g_k = y_b + s_k (y_e − y_b), so its exact derivative is
    ∂A = ∂(x_e − x_b) Σ w_k |·| + (x_e − x_b) Σ w_k sign(h − g)_k (h_x(x_k) ∂x_k − ∂g_k)
    (the derivative of the same discretized area, defined wherever no node's gap is
    exactly zero). Returns ((T, N) [m²], (T, N, M) [m²/unit of z])."""
    points = np.asarray(points, dtype=float)
    dpoints = np.asarray(point_derivatives, dtype=float)
    times = np.asarray(times, dtype=float)
    s = np.linspace(0.0, 1.0, area_points)
    w = _trapezoid_weights(area_points)
    base, end = points[:, :-1, :], points[:, 1:, :]  # (T, N, 2)
    dbase, dend = dpoints[:, :-1], dpoints[:, 1:]  # (T, N, 2, M)
    span = end[..., 0] - base[..., 0]  # (T, N)
    x = base[..., 0, None] + s * span[..., None]  # (T, N, P)
    g = base[..., 1, None] + s * (end[..., 1, None] - base[..., 1, None])
    t = times[:, None, None]
    gap = wave.h(x, t) - g
    h_x = wave.dh_dx(x, t)
    dspan = dend[..., 0, :] - dbase[..., 0, :]  # (T, N, M)

    def weighted(c):
        """Σ_k w_k c_k (h_x,k ∂x_k − ∂g_k) for c (T, N, P): ∂x_k and ∂g_k are linear in s_k
        between the ends, so four node sums (T, N) times the ends' derivatives, without
        the (T, N, P, M) node derivatives."""
        cw, chw = c * w, c * h_x * w
        return (dbase[..., 0, :] * chw.sum(-1)[..., None] + (dend[..., 0, :] - dbase[..., 0, :]) * (chw @ s)[..., None]
                - dbase[..., 1, :] * cw.sum(-1)[..., None] - (dend[..., 1, :] - dbase[..., 1, :]) * (cw @ s)[..., None])

    if quadrature == "trapezoid":
        mean_gap = np.tensordot(np.abs(gap), w, axes=([-1], [0]))
        d_mean_gap = weighted(np.sign(gap))
    elif quadrature == "linear":
        # ∂x_k, ∂g_k: (T, N, P, M)
        dx = dbase[..., 0, None, :] + s[:, None] * (dend[..., 0, None, :] - dbase[..., 0, None, :])
        dg = dbase[..., 1, None, :] + s[:, None] * (dend[..., 1, None, :] - dbase[..., 1, None, :])
        d_signed_gap = h_x[..., None] * dx - dg
        segments, d_a, d_b = _interpolated_abs_segments(gap[..., :-1], gap[..., 1:])
        mean_gap = segments.sum(axis=-1) / (area_points - 1)
        d_mean_gap = (np.einsum("tnpm,tnp->tnm", d_signed_gap[..., :-1, :], d_a)
                      + np.einsum("tnpm,tnp->tnm", d_signed_gap[..., 1:, :], d_b)) / (area_points - 1)
    elif quadrature == "smooth":
        if not smoothing_m > 0:
            raise ValueError(f"smoothing_m = {smoothing_m!r}: quadrature 'smooth' needs a smoothing length > 0 m")
        soft = np.sqrt(gap**2 + smoothing_m**2)
        mean_gap = np.tensordot(soft, w, axes=([-1], [0]))
        d_mean_gap = weighted(gap / soft)
    else:
        raise ValueError(f"quadrature must be 'trapezoid', 'linear' or 'smooth', got {quadrature!r}")
    return span * mean_gap, dspan * mean_gap[..., None] + span[..., None] * d_mean_gap


def joint_length_derivatives(wave, chain):
    """∂p/∂L (T, N+1, 2, N) of the base, joints and tip of a ``discretize`` chain, by implicit
    differentiation of the circle–wave intersection (eq. 8).

    Joint i+1 = (x_e, h(x_e, t)) solves (x_e − x_b)² + (h(x_e, t) − y_b)² = L_i², so
    Δx (∂x_e − ∂x_b) + Δy (h_x(x_e) ∂x_e − ∂y_b) = L_i ∂L_i, i.e.
    ∂x_e = (L_i e_i + Δx ∂x_b + Δy ∂y_b) / (Δx + Δy h_x(x_e)),  ∂y_e = h_x(x_e) ∂x_e.
    The base is fixed (on the wave at x_0 or at the rig's axis), so ∂p_0 = 0. The
    denominator is the one of the joints' velocities: zero only where the circle touches
    the wave tangentially, where the joint does not move continuously with L either."""
    points, lengths, times = chain.points, chain.link_lengths, chain.times
    T, N = times.size, lengths.size
    derivatives = np.zeros((T, N + 1, 2, N))
    for i in range(N):
        xb, yb = points[:, i, 0], points[:, i, 1]
        xe, ye = points[:, i + 1, 0], points[:, i + 1, 1]
        dxb, dyb = derivatives[:, i, 0, :], derivatives[:, i, 1, :]
        delta_x, delta_y = xe - xb, ye - yb
        h_x = wave.dh_dx(xe, times)
        numerator = delta_x[:, None] * dxb + delta_y[:, None] * dyb
        numerator[:, i] += lengths[i]
        dxe = numerator / (delta_x + delta_y * h_x)[:, None]
        derivatives[:, i + 1, 0, :] = dxe
        derivatives[:, i + 1, 1, :] = h_x[:, None] * dxe
    return derivatives


def s_sum_length_gradient(wave, link_lengths, times, base="follow", scan_points=64, area_points=65):
    """Mean S_sum [m²] over ``times`` of the chain ``discretize`` fits to ``wave``, and its
    exact gradient d(mean S_sum)/dL (N,) [m] (``joint_length_derivatives`` through
    ``link_error_area_gradients``). The value equals ``discretize(...).mean_s_sum``."""
    chain = discretize(wave, link_lengths, times, base, scan_points, area_points)
    areas, gradients = link_error_area_gradients(wave, chain.points, joint_length_derivatives(wave, chain),
                                                 chain.times, area_points)
    return float(areas.sum(axis=1).mean()), gradients.sum(axis=1).mean(axis=0)


def planar_chain_points(theta, link_lengths, base_xy=(0.0, 0.0)):
    """Joint and tip positions of the planar chain from relative angles (eq. 10).

    ``theta`` has shape (..., N); returns (..., N+1, 2) [m], the base first."""
    theta = np.asarray(theta, dtype=float)
    lengths = np.asarray(link_lengths, dtype=float)
    gamma = np.cumsum(theta, axis=-1)
    steps = np.stack([lengths * np.cos(gamma), lengths * np.sin(gamma)], axis=-1)
    points = np.concatenate([np.zeros(theta.shape[:-1] + (1, 2)), np.cumsum(steps, axis=-2)], axis=-2)
    return points + np.asarray(base_xy, dtype=float)


def planar_chain_velocities(theta, theta_dot, link_lengths):
    """Velocities (..., N+1, 2) [m/s] of the base, joints and tip of the planar chain."""
    gamma = np.cumsum(np.asarray(theta, dtype=float), axis=-1)
    gamma_dot = np.cumsum(np.asarray(theta_dot, dtype=float), axis=-1)
    lengths = np.asarray(link_lengths, dtype=float)
    steps = np.stack([-lengths * np.sin(gamma) * gamma_dot, lengths * np.cos(gamma) * gamma_dot], axis=-1)
    return np.concatenate([np.zeros(gamma.shape[:-1] + (1, 2)), np.cumsum(steps, axis=-2)], axis=-2)


# Table 3.2: (d_j, a_j, α_j) for each row; a_j is the link length L_j.
THESIS_DH_ALPHAS = (np.pi, 0.0, 0.0)


def dh_transform(theta, d, a, alpha):
    """Standard (distal) Denavit–Hartenberg transform RotZ(θ)·TransZ(d)·TransX(a)·RotX(α).

    Table 3.2 lists a_j = L_j and α_j in the same row as θ_j, which is the distal form;
    eq. (18) prints the proximal (Craig) matrix, which with that table would put every
    link one row late."""
    ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
    return np.array([[ct, -st * ca, st * sa, a * ct],
                     [st, ct * ca, -ct * sa, a * st],
                     [0.0, sa, ca, d],
                     [0.0, 0.0, 0.0, 1.0]])


def dh_forward_kinematics(joint_variables, link_lengths, alphas=None, offsets_d=None):
    """Frames of the chain from its DH table. Returns a list of N+1 4×4 transforms
    X_0i (frame 0 is the fixed base; frame i sits at the end of link i)."""
    q = np.asarray(joint_variables, dtype=float).ravel()
    lengths = validate_link_lengths(link_lengths)
    n = lengths.size
    if q.size != n:
        raise ValueError(f"{q.size} joint variables given for {n} links")
    alphas = np.zeros(n) if alphas is None else np.asarray(alphas, dtype=float)
    d = np.zeros(n) if offsets_d is None else np.asarray(offsets_d, dtype=float)
    frames = [np.eye(4)]
    for i in range(n):
        frames.append(frames[-1] @ dh_transform(q[i], d[i], lengths[i], alphas[i]))
    return frames


def servo_to_dh(theta, alphas=THESIS_DH_ALPHAS):
    """DH joint variables of Table 3.2 from the planar chain's servo angles.

    α_1 = π turns frame 1 upside down, so every later joint turns about −z of the base:
    its DH variable is the servo angle times the product of cos α of the rows before it."""
    theta = np.asarray(theta, dtype=float)
    signs = np.concatenate([[1.0], np.cumprod(np.round(np.cos(alphas)))[: theta.shape[-1] - 1]])
    return theta * signs


def fit_harmonics(times, signal, frequency_hz, harmonics, at_times):
    """Least-squares fit of signal (K, N) sampled at ``times`` by its mean and harmonics 1 …
    ``harmonics`` of ``frequency_hz``, and that periodic fit's value and time derivative at
    ``at_times``: ((M, N), (M, N)). A motion's rate from its samples, at the samples' own
    instants (a discrete plant's logged velocity is the step's mean, half a step behind q)."""
    times, at = np.asarray(times, dtype=float), np.asarray(at_times, dtype=float)
    signal = np.asarray(signal, dtype=float)
    if signal.ndim == 1:
        signal = signal[:, None]
    orders = np.arange(1, int(harmonics) + 1)
    if signal.shape[0] < 2 * orders.size + 1:
        raise ValueError(f"fit_harmonics: {signal.shape[0]} samples cannot fit {orders.size} harmonics "
                         f"(need ≥ {2 * orders.size + 1})")
    w = 2 * np.pi * frequency_hz
    basis = np.concatenate([np.ones((times.size, 1)), np.sin(w * np.outer(times, orders)),
                            np.cos(w * np.outer(times, orders))], axis=1)
    coeffs, *_ = np.linalg.lstsq(basis, signal, rcond=None)
    arg = w * np.outer(at, orders)
    value = np.concatenate([np.ones((at.size, 1)), np.sin(arg), np.cos(arg)], axis=1) @ coeffs
    rate = np.concatenate([np.zeros((at.size, 1)), w * orders * np.cos(arg), -w * orders * np.sin(arg)], axis=1) @ coeffs
    return value, rate


def fit_first_harmonic(times, signal, frequency_hz):
    """Least-squares fit signal ≈ c + A·sin(2π f t + φ) per column.

    Returns (offset, amplitude, phase [rad, in (−π, π]]) arrays of shape (N,), using the
    same sine-with-phase form as eq. (3) and Table 5.1."""
    times = np.asarray(times, dtype=float)
    signal = np.asarray(signal, dtype=float)
    if signal.ndim == 1:
        signal = signal[:, None]
    w = 2 * np.pi * frequency_hz * times
    basis = np.stack([np.ones_like(w), np.sin(w), np.cos(w)], axis=1)
    coeffs, *_ = np.linalg.lstsq(basis, signal, rcond=None)
    offset, a_sin, a_cos = coeffs
    # A sin(w + φ) = A cos φ sin w + A sin φ cos w
    return offset, np.hypot(a_sin, a_cos), np.arctan2(a_cos, a_sin)
