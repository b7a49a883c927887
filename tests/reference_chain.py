"""An independent reference for the simulated tail: the pinned planar N-link chain driven
by the XM430's position law, in continuous time, integrated by SciPy's ``solve_ivp`` at
tight tolerances.

Written from the equations, not from the Drake diagram: the chain's mass matrix and
velocity-product terms by d'Alembert's principle over each link's centre of mass, the
servo law from the ROBOTIS e-Manual's unit conversions, the load cell from the chain's
momentum balance. Only the water's loads (``hydrodynamics.tail_loads``, itself held to
the Wing-shaped force systems through the MultibodyPlant in test_convergence.py) and the
drive's definition (``desired_trajectory``, ``ramped_state``) are shared with the package.

Per joint i, with g the goal and e = g − q:
    τ_i = clamp(K_p e_i + K_d (ġ_i − q̇_i) + K_i ∫e_i dt, ±τ_stall) − c q̇_i,
    K_p = P/128 · 4096/2π · τ_stall/885,  K_d = D/16 · 4096/2π · t_D · τ_stall/885,
    K_i = I/65536 · 4096/2π / t_I · τ_stall/885,  c = τ_stall/ω_no-load,
with t_D, t_I the servo's derivative and integral time units (1 ms by default).
"""

from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp

from fishdrake.hydrodynamics import tail_loads
from fishdrake.station import desired_trajectory, drag_panels, tail_design_from, virtual_mass_from
from fishdrake.trajectory_source import ramped_state

STALL_TORQUE = 4.1  # N·m, XM430-W350 at 12 V (e-Manual)
NO_LOAD_SPEED = 46.0 * 2 * np.pi / 60  # rad/s
PULSES_PER_RAD = 4096 / (2 * np.pi)
PWM_FULL = 885


def si_gains(p, i, d, derivative_unit_s=1e-3, integral_unit_s=1e-3):
    """(K_p [N·m/rad], K_i [N·m/(rad·s)], K_d [N·m·s/rad]) of Dynamixel gains."""
    torque_per_pwm = STALL_TORQUE / PWM_FULL
    return (np.asarray(p) / 128 * PULSES_PER_RAD * torque_per_pwm,
            np.asarray(i) / 65536 * PULSES_PER_RAD / integral_unit_s * torque_per_pwm,
            np.asarray(d) / 16 * PULSES_PER_RAD * derivative_unit_s * torque_per_pwm)


class PlanarChain:
    """Masses, centres and inertias of the links; the chain's dynamics in joint angles."""

    def __init__(self, design):
        self.lengths = np.asarray(design.link_lengths_m, dtype=float)
        inertials = [design.link_inertial(i) for i in range(len(self.lengths))]
        self.mass = np.array([m for m, _, _ in inertials])
        self.com = np.array([c[:2] for _, c, _ in inertials])  # in the link frame
        self.inertia = np.array([inertia[2, 2] for _, _, inertia in inertials])
        self.n = len(self.lengths)

    def _geometry(self, q, v):
        heading = np.cumsum(q)
        rate = np.cumsum(v)
        n = self.n
        origins = np.zeros((n, 2))
        for k in range(1, n):
            origins[k] = origins[k - 1] + self.lengths[k - 1] * np.array([np.cos(heading[k - 1]),
                                                                        np.sin(heading[k - 1])])
        c, s = np.cos(heading), np.sin(heading)
        centres = origins + np.stack([c * self.com[:, 0] - s * self.com[:, 1],
                                      s * self.com[:, 0] + c * self.com[:, 1]], axis=1)
        return heading, rate, origins, centres

    def dynamics_terms(self, q, v):
        """(M(q), b(q, v), J, a0): M q̈ + b = τ; J[k] the (2, N) Jacobian of link k's
        centre, a0[k] its acceleration at q̈ = 0 (the velocity-product part)."""
        n = self.n
        _, rate, origins, centres = self._geometry(q, v)
        J = np.zeros((n, 2, n))
        for k in range(n):
            for j in range(k + 1):
                r = centres[k] - origins[j]
                J[k, :, j] = (-r[1], r[0])  # ẑ × r
        # Accelerations with q̈ = 0: each link turns at ω_k with no angular acceleration.
        a0 = np.zeros((n, 2))
        a_origin = np.zeros(2)
        for k in range(n):
            a0[k] = a_origin - rate[k] ** 2 * (centres[k] - origins[k])
            if k + 1 < n:
                a_origin = a_origin - rate[k] ** 2 * (origins[k + 1] - origins[k])
        M = np.zeros((n, n))
        b = np.zeros(n)
        for k in range(n):
            ones = np.zeros(n)
            ones[:k + 1] = 1.0
            M += self.mass[k] * J[k].T @ J[k] + self.inertia[k] * np.outer(ones, ones)
            b += self.mass[k] * J[k].T @ a0[k]
        return M, b, J, a0

    def momentum_rate(self, J, a0, qdd):
        """dP/dt = Σ m_k a_k [N], the chain's linear momentum's rate."""
        return sum(self.mass[k] * (J[k] @ qdd + a0[k]) for k in range(self.n))


@dataclass
class ReferenceResult:
    period_s: float
    times_s: np.ndarray  # one period, uniformly sampled (endpoint excluded)
    q: np.ndarray
    v: np.ndarray
    goal: np.ndarray
    load_cell_n: np.ndarray  # the weld's reaction R_x = dP_x/dt − F_x [N]
    lighthill_n: np.ndarray
    period_change: float  # max change of the load cell's mean and the joints' RMS over the last period

    @property
    def mean_load_cell_n(self):
        return float(self.load_cell_n.mean())

    @property
    def mean_lighthill_n(self):
        return float(self.lighthill_n.mean())

    def harmonic(self, signal):
        """(amplitude, phase) of each column's first harmonic, x ≈ A sin(ωt + φ)."""
        w = 2 * np.pi / self.period_s
        s, c = np.sin(w * self.times_s), np.cos(w * self.times_s)
        a = 2 * np.mean(signal * s[:, None], axis=0)
        b = 2 * np.mean(signal * c[:, None], axis=0)
        return np.hypot(a, b), np.arctan2(b, a)

    def amplitude_ratio_and_lag_deg(self):
        a_q, p_q = self.harmonic(self.q)
        a_g, p_g = self.harmonic(self.goal)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = a_q / a_g
        lag = np.rad2deg((p_g - p_q + np.pi) % (2 * np.pi) - np.pi)
        return ratio, lag


def simulate_reference(scenario, periods_after_ramp=4, samples_per_period=2000, rtol=1e-10, atol=1e-12):
    """The scenario's tethered tail (U = 0) in continuous time: the last of
    ``periods_after_ramp`` periods after the ramp, sampled uniformly."""
    design = tail_design_from(scenario)
    chain = PlanarChain(design)
    n = chain.n
    trajectory = desired_trajectory(scenario)
    period = trajectory.period_s
    s = scenario.servo
    kp, ki, kd = si_gains(s.p_gains, s.i_gains, s.d_gains, s.derivative_time_unit_s)
    c = STALL_TORQUE / NO_LOAD_SPEED
    limit = design.joint_limit_rad
    hydro = scenario.hydro
    names = [f"link_{i + 1}" for i in range(n)]
    panels = [(names.index(p.body_name), p.start_m, p.end_m, p.normal_area_m2, p.axial_area_m2, p.normal_cd,
               p.axial_cd) for p in drag_panels(design, hydro)]
    m = virtual_mass_from(scenario) if hydro.enable_thrust else 0.0

    def goal(t):
        state = ramped_state(trajectory, scenario.ramp_s, np.atleast_1d(t))[0]
        g, g_dot = state[:n], state[n:]
        clipped = np.abs(g) > limit
        return np.clip(g, -limit, limit), np.where(clipped, 0.0, g_dot)

    integrating = np.flatnonzero(ki != 0)  # ∫e only where it acts (a state nothing reads stalls Radau)

    def evaluate(t, x):
        q, v = x[:n], x[n:2 * n]
        z = np.zeros(n)
        z[integrating] = x[2 * n:]
        g, g_dot = goal(t)
        effort = np.clip(kp * (g - q) + kd * (g_dot - v) + ki * z, -STALL_TORQUE, STALL_TORQUE)
        tau_hydro, net, _, thrust, _ = tail_loads(chain.lengths, q, v, (0.0, 0.0), panels, m, hydro.thrust_form,
                                                  hydro.water_density_kg_m3, hydro.enable_drag)
        M, b, J, a0 = chain.dynamics_terms(q, v)
        qdd = np.linalg.solve(M, effort - c * v + np.asarray(tau_hydro) - b)
        return qdd, g, net, thrust, J, a0

    def rhs(t, x):
        qdd, g, *_ = evaluate(t, x)
        return np.concatenate([x[n:2 * n], qdd, (g - x[:n])[integrating]])

    start = scenario.ramp_s + (periods_after_ramp - 2) * period
    end = scenario.ramp_s + periods_after_ramp * period
    times = start + np.arange(2 * samples_per_period) * period / samples_per_period
    solution = solve_ivp(rhs, (0.0, end), np.zeros(2 * n + integrating.size), method="Radau", t_eval=times, rtol=rtol, atol=atol)
    if solution.status != 0:
        raise RuntimeError(f"reference integration failed: {solution.message}")
    load_cell, lighthill, goals = [], [], []
    for t, x in zip(solution.t, solution.y.T):
        qdd, g, net, thrust, J, a0 = evaluate(t, x)
        load_cell.append(chain.momentum_rate(J, a0, qdd)[0] - net[0])
        lighthill.append(thrust)
        goals.append(g)
    load_cell, lighthill, goals = np.array(load_cell), np.array(lighthill), np.array(goals)
    q = solution.y[:n].T
    last = slice(samples_per_period, None)
    earlier = slice(0, samples_per_period)
    rms_last, rms_earlier = np.sqrt(np.mean(q[last] ** 2, axis=0)), np.sqrt(np.mean(q[earlier] ** 2, axis=0))
    swing = max(np.ptp(load_cell[last]), 1e-12)
    change = max(abs(load_cell[last].mean() - load_cell[earlier].mean()) / swing,
                 float(np.max(np.abs(rms_last - rms_earlier))) / max(float(rms_last.max()), 1e-12))
    return ReferenceResult(period, times[last] - times[samples_per_period], q[last], solution.y[n:2 * n].T[last],
                           goals[last], load_cell[last], lighthill[last], change)
