"""An independent reference for the simulated free swimmer: the tail's planar chain on a
forebody free in surge, sway and yaw, driven by the XM430's position law, in continuous
time, integrated by SciPy's ``solve_ivp`` at tight tolerances.

Written from the equations, not from the Drake diagram (``station.add_swimmer``,
``forces.SwimmingTailHydrodynamics``, ``swim_dynamics.forebody_loads``): Lagrange's
equations in the generalized coordinates Q = (x, y, ψ, q_1 … q_N) — G the forebody's centre
of mass in the world, ψ its heading, q the tail's joints — or Q = (x, q) surge only. The
mass matrix and velocity-product terms come by d'Alembert's principle over each rigid
part's centre of mass, as in ``reference_chain`` (whose servo law this file reuses): the
tail's base (servo 1, read from the tail's URDF) and its links (``TailDesign``) ride on
the forebody, which turns about G, so x and y act as two sliders and ψ as a revolute
joint at G ahead of the tail's own joints.

The forebody (thesis eq. 22-28, Table 3.4, docs/free_swimming.md and the
``swim_dynamics`` docstring): a body at G of kinetic energy

    T_b = ½ (m_b − X_am) u² + ½ (m_b − Y_am) v² + ½ (J_bz − N_am) r²

with (u, v) = Rᵀ(ψ)(ẋ, ẏ) its surge and sway and r = ψ̇. Lagrange's equations of T_b give,
with D = diag(M_u, M_v), M_u = m_b − X_am, M_v = m_b − Y_am,

    (x, y):  R D Rᵀ (ẍ, ÿ) + (M_u − M_v) r R (v, u)        (eq. 22-23's m·v·r, m·u·r terms)
    ψ:       (J_bz − N_am) ψ̈ − (M_u − M_v) u v              (eq. 24: the Munk moment)

and the water's loads on it, at G in the body frame: eq. (28)'s drag −½ρ C_D S_A u|u| on u,
and Fossen's cross-flow damping of the package's documentation, q = ½ρ C_L S_L,
Y_d = −q (U_0 + |v|) v, N_d = −q (U_0 l²/12 + l³/32 |r|) r.

Only what ``reference_chain`` shares is shared with the package: the water's loads on the
tail (``hydrodynamics.tail_loads``, called in the tail's rig frame — x from head to tail,
the body's frame turned by π — with the water's velocity relative to joint 1 and the body's
yaw rate, as its docstring says) and the drive's definition (``desired_trajectory``,
``ramped_state``). The tail's resultant (F_x, F_y, M_z about joint 1, rig frame) enters
the base's equations as the force on every point of a rigid swimmer: the force turned into
the world on x and y, the moment about G on ψ.
"""

import math
import xml.etree.ElementTree as ElementTree
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp

from fishdrake.hydrodynamics import tail_loads
from fishdrake.station import desired_trajectory, drag_panels, tail_design_from, virtual_mass_from
from fishdrake.tail_model import make_tail_urdf
from fishdrake.trajectory_source import ramped_state
from reference_chain import NO_LOAD_SPEED, STALL_TORQUE, si_gains


def base_inertial_from_urdf(design):
    """(mass [kg], centre (x, y) in the tail_base frame [m], I_zz [kg·m²]) of the tail's
    base link (servo 1) as the tail's URDF states it: the base rides on the forebody."""
    root = ElementTree.fromstring(make_tail_urdf(design))
    link = next(link for link in root.iter("link") if link.get("name") == "tail_base")
    inertial = link.find("inertial")
    xyz = [float(value) for value in inertial.find("origin").get("xyz").split()]
    return (float(inertial.find("mass").get("value")), np.array(xyz[:2]),
            float(inertial.find("inertia").get("izz")))


class PlanarSwimmer:
    """The swimmer's rigid parts and its equations of motion in Q (module docstring)."""

    def __init__(self, design, swim, water_density_kg_m3, lateral=True):
        self.lateral = bool(lateral)
        self.nb = 3 if self.lateral else 1  # base coordinates: (x, y, ψ) or x
        self.lengths = np.asarray(design.link_lengths_m, dtype=float)
        self.n = len(self.lengths)
        inertials = [design.link_inertial(i) for i in range(self.n)]
        self.link_mass = np.array([m for m, _, _ in inertials])
        self.link_com = np.array([c[:2] for _, c, _ in inertials])  # in the link frame
        self.link_inertia = np.array([inertia[2, 2] for _, _, inertia in inertials])
        self.base_mass, self.base_com, self.base_inertia = base_inertial_from_urdf(design)
        self.x_g = swim.center_of_mass_ahead_m
        self.surge_mass = swim.body_mass_kg - swim.X_am_kg  # M_u
        self.sway_mass = swim.body_mass_kg - swim.Y_am_kg  # M_v
        self.yaw_inertia = swim.J_bz_kg_m2 - swim.N_am_kg_m2
        rho = water_density_kg_m3
        self.drag_factor = 0.5 * rho * swim.drag_coefficient * swim.reference_area_m2  # eq. (28)
        q = 0.5 * rho * swim.cross_flow_cd * swim.lateral_area_m2
        l, u0 = swim.lateral_length_m, swim.linear_damping_speed_m_s
        self.sway_linear, self.sway_quadratic = q * u0, q
        self.yaw_linear, self.yaw_quadratic = q * u0 * l * l / 12.0, q * l**3 / 32.0

    def _base_pose(self, Q):
        if self.lateral:
            return Q[0], Q[1], Q[2]
        return Q[0], 0.0, 0.0

    def body_velocity(self, Q, Qd):
        """(u, v, r): the forebody's surge and sway at G in its frame, and its yaw rate."""
        if not self.lateral:
            return Qd[0], 0.0, 0.0
        c, s = math.cos(Q[2]), math.sin(Q[2])
        return c * Qd[0] + s * Qd[1], -s * Qd[0] + c * Qd[1], Qd[2]

    def dynamics_terms(self, Q, Qd):
        """(M(Q), b(Q, Q̇)) with M Q̈ + b the generalized inertia forces of every part."""
        nb, n = self.nb, self.n
        nq = nb + n
        x, y, psi = self._base_pose(Q)
        r = Qd[2] if self.lateral else 0.0
        c, s = math.cos(psi), math.sin(psi)
        gx, gy = x, y
        ox, oy = gx - self.x_g * c, gy - self.x_g * s  # joint 1
        # Pivots a point turns about, with the column of Q that turns it: G (ψ), joint j (q_j).
        pivots = [(2, gx, gy)] if self.lateral else []
        # The parts: the tail's base (servo 1), rigid on the forebody, then the links.
        # Each: (mass, I_zz, centre, pivots it turns about, its velocity-product acceleration).
        parts = []
        rig = psi + math.pi  # the tail's rig frame: the body's turned by π
        cr, sr = math.cos(rig), math.sin(rig)
        bx, by = self.base_com
        px, py = ox + cr * bx - sr * by, oy + sr * bx + cr * by
        parts.append((self.base_mass, self.base_inertia, px, py, len(pivots), -r * r * (px - gx), -r * r * (py - gy)))
        ax, ay = -r * r * (ox - gx), -r * r * (oy - gy)  # joint 1's acceleration at Q̈ = 0
        heading, rate = rig, r
        for k in range(n):
            heading += Q[nb + k]
            rate += Qd[nb + k]  # ω_k = r + Σ_{j≤k} q̇_j
            pivots.append((nb + k, ox, oy))
            ck, sk = math.cos(heading), math.sin(heading)
            cx, cy = self.link_com[k]
            px, py = ox + ck * cx - sk * cy, oy + sk * cx + ck * cy
            w2 = rate * rate
            parts.append((self.link_mass[k], self.link_inertia[k], px, py, len(pivots),
                          ax - w2 * (px - ox), ay - w2 * (py - oy)))
            nx, ny = ox + self.lengths[k] * ck, oy + self.lengths[k] * sk
            ax, ay = ax - w2 * (nx - ox), ay - w2 * (ny - oy)
            ox, oy = nx, ny
        # d'Alembert: M = Σ m Jᵀ J + I aᵀ a, b = Σ m Jᵀ a0 over the parts' centres (J the
        # centre's Jacobian, a its angular velocity's, a0 its acceleration at Q̈ = 0).
        rows, weights, accelerations = [], [], []
        slide_y = [0.0, 1.0] if self.lateral else []
        for mass, inertia, px, py, count, a0x, a0y in parts:
            jx, jy, ja = [1.0] + [0.0] * (nq - 1), [0.0] * nq, [0.0] * nq
            jy[:len(slide_y)] = slide_y
            for col, qx, qy in pivots[:count]:
                jx[col], jy[col], ja[col] = qy - py, px - qx, 1.0  # ẑ × (p − pivot)
            rows += (jx, jy, ja)
            weights += (mass, mass, inertia)
            accelerations += (a0x, a0y, 0.0)
        J = np.array(rows)
        weighted = J.T * weights
        M = weighted @ J
        b = weighted @ accelerations
        # The forebody at G (module docstring).
        if self.lateral:
            u, v = c * Qd[0] + s * Qd[1], -s * Qd[0] + c * Qd[1]
            mu, mv = self.surge_mass, self.sway_mass
            M[0, 0] += mu * c * c + mv * s * s  # R D Rᵀ
            M[0, 1] += (mu - mv) * c * s
            M[1, 0] += (mu - mv) * c * s
            M[1, 1] += mu * s * s + mv * c * c
            M[2, 2] += self.yaw_inertia
            excess = mu - mv
            b[0] += excess * r * (c * v - s * u)  # (M_u − M_v) r R (v, u)
            b[1] += excess * r * (s * v + c * u)
            b[2] += -excess * u * v
        else:
            M[0, 0] += self.surge_mass
        return M, b

    def water_on_body(self, u, v, r):
        """(F_u, F_v [N] at G in the body frame, N [N·m]): eq. (28)'s drag and the
        cross-flow damping (module docstring)."""
        drag = -self.drag_factor * u * abs(u)
        if not self.lateral:
            return drag, 0.0, 0.0
        return (drag, -(self.sway_linear + self.sway_quadratic * abs(v)) * v,
                -(self.yaw_linear + self.yaw_quadratic * abs(r)) * r)

    def base_forces(self, Q, body_load, tail_resultant):
        """Generalized forces on the base coordinates of the forebody's load (body frame, at
        G) and the tail's resultant (F_x, F_y, M_z about joint 1 in the rig frame)."""
        psi = self._base_pose(Q)[2]
        c, s = math.cos(psi), math.sin(psi)
        fu, fv, nz = body_load
        fx_rig, fy_rig, mz = tail_resultant
        # The rig's x is −(cos ψ, sin ψ) in the world, its y −(−sin ψ, cos ψ).
        fx, fy = -(c * fx_rig - s * fy_rig), -(s * fx_rig + c * fy_rig)
        if not self.lateral:
            return np.array([fx + fu])
        arm_x, arm_y = -self.x_g * c, -self.x_g * s  # joint 1 from G
        return np.array([fx + c * fu - s * fv, fy + s * fu + c * fv, nz + mz + arm_x * fy - arm_y * fx])


class DriveTable:
    """The drive's goal (g, ġ) [rad, rad/s] at any t in [0, end_s]: the scenario's drive
    (``ramped_state``: the trajectory faded in over ``ramp_s``) tabulated with its rates at
    ``samples_per_period`` knots per period and read by cubic Hermite interpolation (error
    O((2π/K)⁴) in g, 10⁻¹³ of the amplitude at the default; ġ is the interpolant's
    derivative, O((2π/K)³)), clamped at the joint limit as the station clamps its command
    (ġ = 0 where clamped). One table lookup per right-hand side instead of the drive's
    NumPy evaluation, which cost as much as the rest of the swimmer's equations."""

    def __init__(self, trajectory, ramp_s, end_s, limit_rad, samples_per_period=2000):
        period = trajectory.period_s
        count = int(np.ceil(end_s / period * samples_per_period)) + 1
        self.spacing = end_s / (count - 1)
        times = np.arange(count + 1) * self.spacing  # one knot past the end
        state = ramped_state(trajectory, ramp_s, times)
        n = trajectory.num_joints
        self.values = state[:, :n].tolist()
        self.rates = (state[:, n:] * self.spacing).tolist()  # per knot interval
        self.limit = float(limit_rad)
        self.last = count - 1

    def __call__(self, t):
        """(g, ġ) as lists of plain floats (the integrator's hot path)."""
        i = min(max(int(t / self.spacing), 0), self.last)
        s = t / self.spacing - i
        s2, s3 = s * s, s * s * s
        h00, h10, h01, h11 = 2 * s3 - 3 * s2 + 1, s3 - 2 * s2 + s, 3 * s2 - 2 * s3, s3 - s2
        d00, d10, d11 = (6 * s2 - 6 * s) / self.spacing, (3 * s2 - 4 * s + 1) / self.spacing, \
            (3 * s2 - 2 * s) / self.spacing
        g, g_dot = [], []
        for y0, y1, m0, m1 in zip(self.values[i], self.values[i + 1], self.rates[i], self.rates[i + 1]):
            value = h00 * y0 + h10 * m0 + h01 * y1 + h11 * m1
            if abs(value) > self.limit:  # clamped as the station clamps its command
                g.append(math.copysign(self.limit, value))
                g_dot.append(0.0)
            else:
                g.append(value)
                g_dot.append(d00 * (y0 - y1) + d10 * m0 + d11 * m1)
        return g, g_dot


@dataclass
class SwimmerResult:
    period_s: float
    times_s: np.ndarray
    swim: np.ndarray  # (K, 6): s = (x, y, ψ, u, v, r) of G, the package's swim state
    q: np.ndarray  # (K, N) joint angles [rad]

    def last_period(self):
        """Mask of the samples in the last period, both ends included: [end − T, end]."""
        return self.times_s >= self.times_s[-1] - self.period_s * (1 + 1e-9)

    def _mean(self, column):
        """Time mean over the last period (trapezoid: the speed still drifts, so the ends count half)."""
        last = self.last_period()
        return float(np.trapezoid(self.swim[last, column], self.times_s[last]) / self.period_s)

    def _swing(self, column):
        return float(np.ptp(self.swim[self.last_period(), column]))

    @property
    def mean_speed_m_s(self):
        """Mean surge speed u over the last period [m/s]."""
        return self._mean(3)

    @property
    def heading_swing_rad(self):
        """Peak-to-peak heading ψ over the last period [rad]: the recoil in yaw."""
        return self._swing(2)

    @property
    def sway_swing_m_s(self):
        """Peak-to-peak sway speed v over the last period [m/s]: the recoil in sway."""
        return self._swing(4)

    @property
    def mean_heading_rad(self):
        """Mean heading ψ over the last period [rad]."""
        return self._mean(2)


def simulate_swimmer(scenario, samples_per_period=1000, rtol=1e-8, atol=1e-10, method="Radau"):
    """The scenario's free swimmer (``coupling: free``; ``swim.lateral_dynamics`` picks
    Q = (x, y, ψ, q) or (x, q)) over [0, duration_s] in continuous time from rest at the
    origin facing +x (u = ``swim.initial_speed_m_s``), sampled ``samples_per_period`` times
    per drive period.

    ``solve_ivp``'s ``method`` and tolerances: the swimmer is stiff (joint 3's servo, P 3000
    on the tail's lightest link: an explicit DOP853 took 11× Radau's evaluations). On the
    20 s trevally_free run BDF at rtol 1e-7 is within 1e-5 (relative) of Radau at 1e-9 on the
    mean speed, the heading swing and the sway swing, at half Radau's 1e-6 cost.

    Only what the free swimmer's diagram can be asked for: the XM430 law (``servo.controller:
    dynamixel``) and the tail's whole resultant on the body (``thrust_source: load_cell``)."""
    for name, value, allowed in (("coupling", scenario.coupling, "free"),
                                 ("thrust_source", scenario.thrust_source, "load_cell"),
                                 ("servo.controller", scenario.servo.controller, "dynamixel")):
        if value != allowed:
            raise ValueError(f"the reference swimmer models {name} = {allowed!r}; got {value!r}")
    design = tail_design_from(scenario)
    hydro, swim = scenario.hydro, scenario.swim
    model = PlanarSwimmer(design, swim, hydro.water_density_kg_m3, swim.lateral_dynamics)
    n, nb = model.n, model.nb
    nq = nb + n
    lengths = tuple(float(x) for x in design.link_lengths_m)
    trajectory = desired_trajectory(scenario)
    period = trajectory.period_s
    s = scenario.servo
    kp, ki, kd = si_gains(s.p_gains, s.i_gains, s.d_gains, s.derivative_time_unit_s)
    back_emf = STALL_TORQUE / NO_LOAD_SPEED
    limit = design.joint_limit_rad
    names = [f"link_{i + 1}" for i in range(n)]
    panels = [(names.index(p.body_name), p.start_m, p.end_m, p.normal_area_m2, p.axial_area_m2, p.normal_cd,
               p.axial_cd) for p in drag_panels(design, hydro)]
    m = virtual_mass_from(scenario) if hydro.enable_thrust else 0.0
    integrating = np.flatnonzero(ki != 0)

    drive = DriveTable(trajectory, scenario.ramp_s, scenario.duration_s, limit)

    kp, ki, kd = kp.tolist(), ki.tolist(), kd.tolist()
    flow_args = (panels, m, hydro.thrust_form, hydro.water_density_kg_m3, hydro.enable_drag)

    def rhs(t, x):
        Q, Qd = x[:nq], x[nq:2 * nq]
        q, qd = Q[nb:].tolist(), Qd[nb:].tolist()
        z = [0.0] * n
        for k, i in enumerate(integrating):
            z[i] = x[2 * nq + k]
        g, g_dot = drive(t)
        effort = [min(max(kp[i] * (g[i] - q[i]) + kd[i] * (g_dot[i] - qd[i]) + ki[i] * z[i], -STALL_TORQUE),
                      STALL_TORQUE) - back_emf * qd[i] for i in range(n)]
        u, v, r = model.body_velocity(Q, Qd)
        # The water relative to joint 1 in the rig frame: joint 1 moves at (u, v − x_g r) in
        # the body frame, and the rig's axes are the body's turned by π.
        tau, resultant, _, _, _ = tail_loads(lengths, q, qd, (u, v - model.x_g * r), *flow_args, r,
                                             hydro.dh_dt_reading, hydro.lateral_reactive_force)
        M, bias = model.dynamics_terms(Q, Qd)
        forces = np.concatenate([model.base_forces(Q, model.water_on_body(u, v, r), resultant),
                                 [e + h for e, h in zip(effort, tau)]])
        Qdd = np.linalg.solve(M, forces - bias)
        out = np.empty(x.size)
        out[:nq], out[nq:2 * nq] = Qd, Qdd
        for k, i in enumerate(integrating):
            out[2 * nq + k] = g[i] - q[i]
        return out

    # Sampled back from the end at T/K, so the last period's window holds whole samples.
    spacing = period / samples_per_period
    times = scenario.duration_s - spacing * np.arange(int(scenario.duration_s / spacing + 1e-9), -1, -1)
    times[0] = max(times[0], 0.0)
    x0 = np.zeros(2 * nq + integrating.size)
    x0[nq] = swim.initial_speed_m_s
    solution = solve_ivp(rhs, (0.0, scenario.duration_s), x0, method=method, t_eval=times, rtol=rtol, atol=atol)
    if solution.status != 0:
        raise RuntimeError(f"reference swimmer integration failed: {solution.message}")
    Q, Qd = solution.y[:nq].T, solution.y[nq:2 * nq].T
    states = np.zeros((times.size, 6))
    for k in range(times.size):
        u, v, r = model.body_velocity(Q[k], Qd[k])
        states[k] = (*model._base_pose(Q[k]), u, v, r)
    return SwimmerResult(period, times, states, Q[:, nb:])
