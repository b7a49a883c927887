"""What the study measures on a design: the joint motion over one period, the error area
S_sum (eq. 7) against the wave with its exact gradient, and the servo check (peak torque,
speed and motor duty against the XM430's limits, the predicted thrust and speed)."""

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from fishdrake.hydrodynamics import lighthill_mean_thrust
from fishdrake.kinematics import discretize, link_error_area_gradients, period_times, planar_chain_points
from fishdrake.planar_dynamics import Dual, chain_inverse_dynamics, value_of
from fishdrake.study.models import PlanarTail, ServoLimits
from fishdrake.swim_dynamics import SwimParams, periodic_surge
from fishdrake.waves import HarmonicDrive

#: The fine check's allowance on the motor line (the solver holds 0.99 of it at K samples).
LINE_TOLERANCE = 1e-6
#: ``swimming_speed`` stops when U and the surge's period mean agree within this [m/s].
SWIM_SPEED_TOLERANCE_M_S = 1e-9
#: ``swimming_speed``'s step in the flow [m/s] for the tail's force as a quadratic in the
#: surge speed about its mean (the thrust forms are exactly quadratic in it).
SURGE_FLOW_STEP_M_S = 0.05
#: ... and the range of u − U [m/s] it is used over: beyond it the force is held at the
#: range's end (the thrust front's swing is within ±0.15 m/s; a secant trial far from U
#: would otherwise meet a quadratic that outgrows the body's drag).
SURGE_FLOW_RANGE_M_S = 0.3


@dataclass
class JointTrajectory:
    """Joint motion over one period at uniform samples: (K,) times and (K, N) θ, θ̇, θ̈."""

    times: np.ndarray
    q: np.ndarray
    v: np.ndarray
    vdot: np.ndarray
    period_s: float


def harmonic_trajectory(drive, samples):
    """``drive``'s joint motion at ``samples`` instants over one period."""
    times = np.arange(samples) * drive.period_s / samples
    return JointTrajectory(times, drive.positions(times), drive.velocities(times), drive.accelerations(times),
                           drive.period_s)


def _spectral_derivative(values, period_s):
    """d/dt of periodic samples (K, N) over one period, by FFT."""
    k = values.shape[0]
    freqs = np.fft.fftfreq(k, d=period_s / k)
    spectrum = np.fft.fft(values, axis=0) * (2j * np.pi * freqs)[:, None]
    if k % 2 == 0:
        spectrum[k // 2] = 0.0  # the Nyquist term has no well-defined derivative
    return np.real(np.fft.ifft(spectrum, axis=0))


def wave_trajectory(wave, lengths, samples, base="pinned"):
    """The discretized wave's joint motion (eq. 8–13): θ and the analytic θ̇ of
    ``kinematics.discretize``; θ̈ by spectral differentiation of θ̇ over the period."""
    times = period_times(wave, samples)
    chain = discretize(wave, lengths, times, base=base)
    return JointTrajectory(times, chain.theta, chain.theta_dot, _spectral_derivative(chain.theta_dot, wave.period_s),
                           wave.period_s), chain


def chain_s_sum(wave, points, times, area_points=33, quadrature="linear"):
    """Period-mean S_sum [m²] (eq. 7) of a chain at ``points`` (K, N+1, 2): the study's one
    measure for every design it compares (see ``kinematics.link_error_area_gradients``)."""
    points = np.asarray(points, dtype=float)
    areas, _ = link_error_area_gradients(wave, points, np.zeros(points.shape + (0,)), times, area_points,
                                         quadrature)
    return float(areas.sum(axis=1).mean())


def driven_s_sum(wave, lengths, theta, times, base="pinned", area_points=33, quadrature="linear"):
    """Period-mean S_sum [m²] (eq. 7) of the chain driven at joint angles ``theta`` (K, N):
    the area between each straight link and the wave over the link's x span."""
    x0 = wave.tail_start_m
    points = planar_chain_points(theta, lengths, (x0, 0.0))
    if base == "follow":
        points = points + np.stack([np.zeros_like(times), wave.h(x0, times)], axis=-1)[:, None, :]
    return chain_s_sum(wave, points, times, area_points, quadrature)


def driven_s_sum_gradient(wave, lengths, drive, times, base="pinned", area_points=33, quadrature="linear",
                          smoothing_m=0.0):
    """``driven_s_sum`` of the chain driven by the harmonic ``drive`` (θ_i = A_i sin(2π f t + φ_i)),
    and its exact gradient with respect to (L (N,) [m], A (N,) [rad], φ (N,) [rad]): (3N,).

    The chain's points are p_k = p_0 + Σ_{m<k} L_m (cos γ_m, sin γ_m), γ_m = Σ_{j≤m} θ_j, so
    ∂p_k/∂L_m = (cos γ_m, sin γ_m) for m < k and ∂p_k/∂θ_j = (−(y_k − y_j), x_k − x_j) for j < k
    (a turn about joint j); θ's derivatives are sin(·) for A and A cos(·) for φ. These go
    through ``kinematics.link_error_area_gradients``; the base p_0 does not depend on z."""
    lengths = np.asarray(lengths, dtype=float)
    n, times = lengths.size, np.asarray(times, dtype=float)
    arg = 2 * np.pi * drive.frequency_hz * times[:, None] + drive.phases_rad  # (T, N)
    theta = drive.offsets_rad + drive.amplitudes_rad * np.sin(arg)
    x0 = wave.tail_start_m
    points = planar_chain_points(theta, lengths, (x0, 0.0))
    if base == "follow":
        points = points + np.stack([np.zeros_like(times), wave.h(x0, times)], axis=-1)[:, None, :]
    gamma = np.cumsum(theta, axis=-1)
    T = times.size
    later = (np.arange(n + 1)[:, None] > np.arange(n)[None, :]).astype(float)  # (N+1, N): point k after link/joint m
    d_length = np.zeros((T, n + 1, 2, n))
    d_length[:, :, 0, :] = later * np.cos(gamma)[:, None, :]
    d_length[:, :, 1, :] = later * np.sin(gamma)[:, None, :]
    d_theta = np.zeros((T, n + 1, 2, n))
    d_theta[:, :, 0, :] = -later * (points[:, :, None, 1] - points[:, None, :n, 1])
    d_theta[:, :, 1, :] = later * (points[:, :, None, 0] - points[:, None, :n, 0])
    d_points = np.concatenate([d_length, d_theta * np.sin(arg)[:, None, None, :],
                               d_theta * (drive.amplitudes_rad * np.cos(arg))[:, None, None, :]], axis=-1)
    areas, gradients = link_error_area_gradients(wave, points, d_points, times, area_points, quadrature, smoothing_m)
    return float(areas.sum(axis=1).mean()), gradients.sum(axis=1).mean(axis=0)


@dataclass
class DesignCheck:
    """A design's fine check: lengths, S_sum, each joint's peak torque, speed and motor duty, the
    thrusts, the speed and the verdict."""
    lengths_m: np.ndarray
    s_sum_m2: float
    peak_torque_nm: np.ndarray  # per joint
    peak_speed_rad_s: np.ndarray  # per joint
    peak_motor_duty: np.ndarray  # per joint: max (|τ| + τ_stall |ω|/ω_no-load)/τ_stall (> 1: off the line)
    mean_thrust_n: float  # eq. (20), U = 0: Lighthill's mean thrust
    speed_m_s: float  # the free swimmer's speed U (``swimming_speed``: thrust and drag at U)
    feasible: bool
    reason: str = ""  # why the servos cannot drive it ("" when feasible)
    net_thrust_n: float = math.nan  # Lighthill's mean minus the panels' mean drag along x (the load cell's mean)
    tip_rms_m_s: float = math.nan  # the tip's RMS lateral velocity [m/s] (what eq. 20's thrust is quadratic in)
    # The tethered rig's speed: eq. (22)'s periodic surge under the load cell's force at U = 0
    # (``periodic_surge``), what the tethered swim diagram's SwimDynamics integrates.
    tethered_speed_m_s: float = math.nan
    swimming_thrust_n: float = math.nan  # Lighthill's mean thrust at U = speed_m_s
    swimming_net_thrust_n: float = math.nan  # its mean less the panels' mean drag at U (= the body's mean drag)


def check_trajectory(loads, trajectory, limits=ServoLimits(), s_sum_m2=math.nan, swim=None):
    """Peak joint torque and speed of ``trajectory`` on the design of ``loads`` (a
    PlanarTail), against ``limits`` and the motor's torque–speed line; predicted thrust
    (tethered, U = 0) and speed (swimming: ``swimming_speed``; the tethered rig's too).
    ``swim``: the body's SwimParams (default: the scenario's). The verdict names every
    limit exceeded."""
    chain = loads.chain_loads(trajectory.q, trajectory.v, trajectory.vdot)
    tau = chain.tau
    peak_tau = np.max(np.abs(tau), axis=0)
    peak_speed = np.max(np.abs(trajectory.v), axis=0)
    duty = np.max((np.abs(tau) + limits.torque_nm * np.abs(trajectory.v) / limits.speed_rad_s)
                  / limits.torque_nm, axis=0)
    thrust = lighthill_mean_thrust(chain.tip_lateral_velocity, loads.virtual_mass_kg_m)
    net = float(thrust - np.mean(chain.drag_x))
    # The rig's body under the load cell's periodic force (its swing, the links' momentum change,
    # is many times its mean): the periodic surge's mean, below eq. (28)'s speed of the mean.
    tethered = float(np.mean(periodic_surge(value_of(chain.rig_thrust), trajectory.period_s,
                                            SwimParams() if swim is None else swim)))
    # The swimmer at its own speed: thrust and drag at U (``swimming_speed``; nan where it has none).
    try:
        speed, _, swim_thrust, swim_net = swimming_speed(loads.lengths, trajectory.q, trajectory.v, trajectory.vdot,
                                                         1.0 / trajectory.period_s, loads.params, swim)
    except NoSteadySwimming:
        speed = swim_thrust = swim_net = math.nan
    reasons = []
    for i in range(loads.num_links):
        if peak_tau[i] > limits.torque_nm:
            reasons.append(f"joint {i + 1} torque {peak_tau[i]:.2f} N·m > {limits.torque_nm:.2f} N·m stall")
        if peak_speed[i] > limits.speed_rad_s:
            reasons.append(f"joint {i + 1} speed {peak_speed[i]:.2f} rad/s > {limits.speed_rad_s:.2f} rad/s no-load")
        if peak_tau[i] <= limits.torque_nm and peak_speed[i] <= limits.speed_rad_s and \
                duty[i] > limits.usable_line * (1 + LINE_TOLERANCE):
            margin = "" if limits.line_margin == 0 else f" (the line less its {limits.line_margin * 100:g} % margin)"
            reasons.append(f"joint {i + 1} beyond the motor line: |τ|/τ_stall + |ω|/ω₀ = {duty[i]:.3f} > "
                           f"{limits.usable_line:g}{margin}")
    tip_rms = float(np.sqrt(np.mean(np.square(value_of(chain.tip_lateral_velocity)))))
    return DesignCheck(np.asarray(loads.design.link_lengths_m), s_sum_m2, peak_tau, peak_speed, duty, thrust, speed,
                       not reasons, "; ".join(reasons), net, tip_rms, tethered, swim_thrust, swim_net)


def shape_drive(drive, wave):
    """The drive at the wave's frequency: S_sum compares shapes at equal phase of the
    beat, so a chain beating at f is scored against the wave run at f (eq. 4–6 depend on
    t only through 2π f t)."""
    return HarmonicDrive(drive.amplitudes_rad, drive.phases_rad, wave.frequency_hz, drive.offsets_rad)


def check_drive(link_lengths_m, drive, limits=ServoLimits(), wave=None, samples=128, hydro=None,
                virtual_mass_kg_m=None, base="pinned"):
    """``check_trajectory`` for a harmonic drive on a tail with these link lengths (S_sum
    against ``wave`` when given, at equal phase of the beat)."""
    trajectory = harmonic_trajectory(drive, samples)
    loads = PlanarTail(link_lengths_m, hydro, virtual_mass_kg_m)
    s = math.nan
    if wave is not None:
        times = period_times(wave, samples)
        s = driven_s_sum(wave, link_lengths_m, shape_drive(drive, wave).positions(times), times, base)
    return check_trajectory(loads, trajectory, limits, s)


def surge_mean_speed(force, frequency_hz, swim=None):
    """The mean of ``swim_dynamics.periodic_surge``'s periodic speed [m/s] under the load
    cell's force ``force`` (K,) at K uniform samples of one period 1/f, with its derivatives
    when ``force`` or ``frequency_hz`` are Duals (M directions): (value, gradient (M,)).

    The same RK4 steps as ``periodic_surge`` run once more over the period on Duals from its
    periodic start u₀, with u₀ as one more direction; the period's map P(u₀, z) = u₀ then
    gives du₀/dz = P_z / (1 − P_u) (P_u = exp(−∫2k|u|/m dt) < 1), and each sample's speed
    u_i(u₀, z) its total derivative ∂u_i/∂z + ∂u_i/∂u₀ du₀/dz."""
    swim = SwimParams() if swim is None else swim
    values = value_of(force)
    k = values.size
    size = next((x.deriv.shape[-1] for x in (force, frequency_hz) if isinstance(x, Dual)), 0)
    period = 1.0 / float(value_of(frequency_hz))
    speeds = periodic_surge(values, period, swim)
    if size == 0:
        return float(np.mean(speeds)), np.zeros(0)

    def padded(x, shape):  # the Dual x with one more direction (u₀'s), or a constant
        if isinstance(x, Dual):
            return Dual(x.value.reshape(shape), np.concatenate([x.deriv.reshape(shape + (size,)),
                                                                np.zeros(shape + (1,))], axis=-1))
        return Dual(np.asarray(x, dtype=float).reshape(shape), np.zeros(shape + (size + 1,)))

    f = padded(force, (k,))
    h = padded(frequency_hz, ()).__rtruediv__(1.0) * (1.0 / k)
    mass, drag = swim.surge_mass, swim.drag_factor

    def rate(u, load):
        return (load - u * abs(u) * drag) * (1.0 / mass)

    u = Dual(np.array(speeds[0]), np.eye(size + 1)[size])
    total = u * 0.0
    for i in range(k):
        total = total + u
        f0, f1 = f[i], f[(i + 1) % k]
        fm = (f0 + f1) * 0.5
        k1 = rate(u, f0)
        k2 = rate(u + h * k1 * 0.5, fm)
        k3 = rate(u + h * k2 * 0.5, fm)
        k4 = rate(u + h * k3, f1)
        u = u + h * (k1 + k2 * 2 + k3 * 2 + k4) * (1.0 / 6.0)
    start_rate = u.deriv[:size] / (1.0 - u.deriv[size])  # du₀/dz
    gradient = (total.deriv[:size] + total.deriv[size] * start_rate) / k
    return float(np.mean(speeds)), gradient


def _with_directions(x, size, extra):
    """The Dual (or constant) x with ``size`` directions and ``extra`` more, zero along them."""
    if isinstance(x, Dual):
        return Dual(x.value, np.concatenate([x.deriv, np.zeros(x.value.shape + (extra,))], axis=-1))
    value = np.asarray(x, dtype=float)
    return Dual(value, np.zeros(value.shape + (size + extra,)))


def free_swim_params(params, swim=None):
    """The swim constants of the free swimmer's surge: ``swim`` (SwimParams, default the
    scenario's) with the tail's own mass (``params.total_mass_kg``) carried on top of the
    forebody's m_b, as the free swim diagram's plant carries the links on its base joint."""
    swim = SwimParams() if swim is None else swim
    return dataclasses.replace(swim, body_mass_kg=swim.body_mass_kg + params.total_mass_kg)


class NoSteadySwimming(RuntimeError):
    """The motion has no periodic steady swimming speed under the force model."""


#: What ``DesignProblem.speed`` returns for a solver's iterate with no steady swimming speed
#: (a trial beyond the heading bound, where eq. 20's thesis form grows without bound) [m/s]:
#: far below any design's, so the line search steps back, with a zero gradient.
NO_STEADY_SPEED_M_S = -10.0


def _root(g, a, b, tolerance, max_iterations, bracket, max_step=math.inf, ga=None):
    """The root of the decreasing function g: the secant method from (a, b), each step at most
    ``max_step`` and kept within ``bracket``; where that does not reach |g| ≤ ``tolerance``,
    Brent's method on ``bracket`` widened until g changes sign across it. ``ga``: g(a), when
    the caller has it."""
    from scipy.optimize import brentq

    low, high = bracket
    ga, gb = (g(a) if ga is None else ga), g(b)
    for _ in range(int(max_iterations)):
        if abs(gb) <= tolerance:
            return b
        if gb == ga or not (np.isfinite(ga) and np.isfinite(gb)):
            break
        step = -gb * (b - a) / (gb - ga)
        a, b, ga = b, min(max(b + min(max(step, -max_step), max_step), low), high), gb
        gb = g(b)
    width = max(high - low, 1e-3)
    for _ in range(60):  # a bracket across the root: g(low) > 0 > g(high)
        g_low, g_high = g(low), g(high)
        if g_low > 0 > g_high:
            return brentq(g, low, high, xtol=tolerance, rtol=4 * np.finfo(float).eps, maxiter=200)
        if not g_low > 0:
            low -= width
        if not g_high < 0:
            high += width
        width *= 2
    raise NoSteadySwimming(f"swimming_speed: no root of the surge's balance in [{low:.3g}, {high:.3g}] m/s (the "
                           f"swimmer has no periodic steady speed: e.g. eq. 20's −U² tan² γ past 90° of the tip)")


def _surge_period(u, coefficients, offset, h, mass, drag, out=None):
    """One period of eq. (22)'s surge from u (float or Dual), RK4 at K steps of h, under the
    force F_k(u) = c0_k + c1_k (u − U) + c2_k (u − U)² at the K sample instants
    (``coefficients`` (c0, c1, c2), each (K,), arrays or Duals; ``offset`` U), held linearly
    between them. Returns the speed at the period's end; ``out`` (a list) collects the
    speed at each sample."""
    c0, c1, c2 = coefficients
    k = value_of(c0).size
    bound = SURGE_FLOW_RANGE_M_S

    def force(i, j, weight, u):  # F at the instant (1 − weight) of sample i and weight of sample j
        x = u - offset
        x_value = float(value_of(x))
        if abs(x_value) > bound:  # the quadratic held at its range's end (a secant trial far off U)
            x = math.copysign(bound, x_value)
        at_i = c0[i] + (c1[i] + c2[i] * x) * x
        if weight == 0.0:
            return at_i
        at_j = c0[j] + (c1[j] + c2[j] * x) * x
        return at_i * (1.0 - weight) + at_j * weight

    def rate(u, f):
        return (f - u * abs(u) * drag) * (1.0 / mass)

    for i in range(k):
        if out is not None:
            out.append(u)
        j = (i + 1) % k
        k1 = rate(u, force(i, j, 0.0, u))
        u2 = u + h * k1 * 0.5
        k2 = rate(u2, force(i, j, 0.5, u2))
        u3 = u + h * k2 * 0.5
        k3 = rate(u3, force(i, j, 0.5, u3))
        u4 = u + h * k3
        k4 = rate(u4, force(j, j, 0.0, u4))
        u = u + h * (k1 + k2 * 2 + k3 * 2 + k4) * (1.0 / 6.0)
    return u


def _surge_period_values(u, c0, c1, c2, offset, h, mass, drag, bound):
    """``_surge_period`` on floats, returning (the speed at the period's end, the period mean
    of the speeds at the samples): the same operations in the same order, compiled
    (``_surge_period_kernel``) for the root searches, which call it thousands of times."""
    k = c0.size
    total = 0.0
    for i in range(k):
        total += u
        j = (i + 1) % k
        x = min(max(u - offset, -bound), bound)
        k1 = ((c0[i] + (c1[i] + c2[i] * x) * x) - u * abs(u) * drag) * (1.0 / mass)
        u2 = u + h * k1 * 0.5
        x = min(max(u2 - offset, -bound), bound)
        f2 = (c0[i] + (c1[i] + c2[i] * x) * x) * 0.5 + (c0[j] + (c1[j] + c2[j] * x) * x) * 0.5
        k2 = (f2 - u2 * abs(u2) * drag) * (1.0 / mass)
        u3 = u + h * k2 * 0.5
        x = min(max(u3 - offset, -bound), bound)
        f3 = (c0[i] + (c1[i] + c2[i] * x) * x) * 0.5 + (c0[j] + (c1[j] + c2[j] * x) * x) * 0.5
        k3 = (f3 - u3 * abs(u3) * drag) * (1.0 / mass)
        u4 = u + h * k3
        x = min(max(u4 - offset, -bound), bound)
        k4 = ((c0[j] + (c1[j] + c2[j] * x) * x) - u4 * abs(u4) * drag) * (1.0 / mass)
        u = u + h * (k1 + k2 * 2 + k3 * 2 + k4) * (1.0 / 6.0)
    return u, total / k


def _compiled_surge_period():
    from fishdrake.loads_kernel import njit

    return njit(_surge_period_values)


_surge_period_kernel = _compiled_surge_period()


def swimming_speed(lengths, q, v, vdot, frequency_hz, params, swim=None, tolerance_m_s=SWIM_SPEED_TOLERANCE_M_S,
                   max_iterations=40, flow_step_m_s=SURGE_FLOW_STEP_M_S):
    """The free swimmer's speed U [m/s] with the tail on the motion (q, v, v̇) (K, N) at K
    uniform samples of one period 1/f: the period mean of eq. (22)'s periodic surge u(t)
    with v = r = 0, the body's mass the forebody's and the tail's (``free_swim_params``),
    under the tail's forward force on its base with the water streaming past it at the
    body's own speed u(t) (``chain_inverse_dynamics`` with ``flow_x``: the panels' eq. 19
    drag and the tip's reactive force at u, the links' momentum change), less eq. (28)'s
    drag. So the mean balance ⟨T(u) − D_tail(u)⟩ = ½ρ C_D S_A ⟨u|u|⟩, with the surge's swing
    in both sides, as the free swim diagram integrates it: on the thrust front the links'
    momentum swings the body by a good share of U, and the force at the mean speed alone put
    those designs 5–26 % below the free swim diagram.

    The force at sample k is taken as a quadratic in u about the mean U, from the chain at
    U − δ, U, U + δ (δ = ``flow_step_m_s``; the thesis form's and the large-amplitude form's
    thrust are exactly quadratic in u, the panels' drag piecewise so). The periodic start
    u₀ is the secant method's root of P(u₀) = u₀ (the period's map), and U the secant
    method's root of mean u = U, from the tethered balance. With Duals (M directions) in
    ``lengths``, q, v, v̇ or ``frequency_hz``, the gradient by the implicit function theorem:
    one more period on Duals with U and u₀ as directions M + 1 and M + 2, du₀ = P_dir /
    (1 − P_u₀) and dU/dz = S_z / (1 − S_U) for the period mean S. Returns (U, gradient (M,)
    (empty without Duals), Lighthill's mean thrust at U [N] and the net thrust ⟨T − D_tail⟩
    at U [N], both floats)."""
    swim = free_swim_params(params, swim)
    plain = [value_of(x) for x in (lengths, q, v, vdot)]
    balance = _SurgeBalance(params, swim, float(value_of(frequency_hz)), plain[1].shape[0], tolerance_m_s,
                            max_iterations, flow_step_m_s)
    # U: the root of G(U) = S(U) − U (S the surge's period mean), from the tethered balance S(0).
    with np.errstate(over="ignore", invalid="ignore"):  # a far trial overflows; the root search steps back
        first = balance.mean_speed(plain, 0.0)[0]
        speed = _root(lambda u: balance.mean_speed(plain, u)[0] - u, 0.0, first, tolerance_m_s, max_iterations,
                      (min(0.0, 2 * first), max(0.0, 2 * first)), max_step=max(0.1, abs(first)), ga=first)
    chain = chain_inverse_dynamics(*plain, params, speed)
    thrust, net = float(np.mean(value_of(chain.thrust))), float(np.mean(value_of(chain.thrust - chain.drag_x)))
    size = next((x.deriv.shape[-1] for x in (lengths, q, v, vdot, frequency_hz) if isinstance(x, Dual)), 0)
    if size == 0:
        return speed, np.zeros(0), thrust, net
    gradient = _swimming_speed_gradient(balance, plain, (lengths, q, v, vdot), frequency_hz, speed, size)
    return speed, gradient, thrust, net


class _SurgeBalance:
    """The surge's period at a mean flow U for ``swimming_speed``: the force's quadratic in u
    about U at each sample (``coefficients``), the periodic start u₀ (``periodic_start``) and
    the period mean of u from it (``mean_speed``)."""

    def __init__(self, params, swim, frequency_hz, samples, tolerance_m_s, max_iterations, flow_step_m_s):
        self.params, self.mass, self.drag = params, swim.surge_mass, swim.drag_factor
        self.samples, self.h = samples, 1.0 / (frequency_hz * samples)
        self.tolerance_m_s, self.max_iterations, self.delta = tolerance_m_s, max_iterations, float(flow_step_m_s)

    def coefficients(self, lengths, q, v, vdot, flow):
        delta = self.delta
        low, mid, high = (chain_inverse_dynamics(lengths, q, v, vdot, self.params, flow + d).rig_thrust
                          for d in (-delta, 0.0, delta))
        return mid, (high - low) * (0.5 / delta), (high - mid * 2.0 + low) * (0.5 / delta**2)

    def _period(self, start, values, offset):
        return _surge_period_kernel(float(start), *values, float(offset), self.h, self.mass, self.drag,
                                    SURGE_FLOW_RANGE_M_S)

    def periodic_start(self, values, offset):
        # The secant on g(u₀) = P(u₀) − u₀ (P: the period's map), its trials kept within the
        # quadratic's range about U (the orbit's start lies within the swing of its mean);
        # where it does not settle, Brent's method on a bracket (P is increasing with a
        # slope below 1, so g falls through one root). ``values``: the force's coefficients as
        # contiguous float arrays (``mean_speed``).
        return _root(lambda u: self._period(u, values, offset)[0] - u, offset,
                     offset + max(1e-3, 1e-2 * abs(offset)), self.tolerance_m_s * 1e-2, self.max_iterations,
                     (offset - SURGE_FLOW_RANGE_M_S, offset + SURGE_FLOW_RANGE_M_S))

    def mean_speed(self, plain, offset):
        """(the period mean of u from the periodic start at mean flow ``offset``, that start, the
        force's coefficients) for the plain motion ``plain`` = (lengths, q, v, v̇)."""
        coeffs = self.coefficients(*plain, offset)
        values = [np.ascontiguousarray(value_of(c), dtype=float) for c in coeffs]
        start = self.periodic_start(values, offset)
        return float(self._period(start, values, offset)[1]), start, coeffs


def _swimming_speed_gradient(balance, plain, motion, frequency_hz, speed, size):
    """dU/dz (M,) by the implicit function theorem at the root U = ``speed``: one more period on
    Duals with U and u₀ as directions M + 1 and M + 2 (``swimming_speed``'s docstring)."""
    _, start, _ = balance.mean_speed(plain, speed)
    flow = Dual(np.array(speed), np.eye(size + 2)[size])
    padded = [_with_directions(x, size, 2) for x in motion]
    coeffs = balance.coefficients(*padded, flow)
    frequency = _with_directions(frequency_hz, size, 2)
    h_dual = frequency.__rtruediv__(1.0) * (1.0 / balance.samples)
    u0 = Dual(np.array(start), np.eye(size + 2)[size + 1])
    out = []
    end = _surge_period(u0, coeffs, flow, h_dual, balance.mass, balance.drag, out)
    start_rate = end.deriv[:size + 1] / (1.0 - end.deriv[size + 1])  # du₀/d(z, U)
    total = out[0]
    for u in out[1:]:
        total = total + u
    mean_rate = (total.deriv[:size + 1] + total.deriv[size + 1] * start_rate) / balance.samples  # dS/d(z, U)
    return mean_rate[:size] / (1.0 - mean_rate[size])
