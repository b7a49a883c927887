"""Planar swim dynamics of the fish body: surge, sway, yaw (thesis §3.2.3, eq. 22–28).

State s = (x, y, ψ, u, v, r): position [m] and heading [rad] of the body in the world,
surge and sway velocity [m/s] in the body frame (x_b forward, toward the head) and yaw
rate [rad/s]. Added mass stays inside these equations (the full mass matrix
diag(m_b − X_am, m_b − Y_am, J_bz − N_am) multiplies the accelerations), not applied as
a lagged force: Drake's MultibodyPlant has no added mass.

    (m_b − X_am) u̇ =  (m_b − Y_am) v r + F_cx − F_D         (22), (25) with α = 0, F_L = 0
    (m_b − Y_am) v̇ = −(m_b − X_am) u r + F_cy + Y_d(v)      (23), (26)
    (J_bz − N_am) ṙ = (Y_am − X_am) u v + M_hz + N_d(r)      (24), (27)
    F_D = ½ C_D ρ_w S_A u|u|                                  (28), signed to oppose u
    ẋ = u cos ψ − v sin ψ,  ẏ = u sin ψ + v cos ψ,  ψ̇ = r

Eq. (28) prints V_cx², which only opposes forward motion; u|u| keeps the drag
dissipative when the body coasts backwards.

Y_d and N_d (``lateral_damping``) are not in the thesis, which has no body lift or yaw
damping (M_D = 0): without them the Munk moment (Y_am − X_am)·u·v turns a free swimmer
broadside (a 40 s trevally run spun at ~4 rad/s). They are Fossen's diagonal
linear-plus-quadratic cross-flow damping of the body ahead of the tail, seen as a strip
of side area S_L and length l centred on the yaw axis with cross-flow coefficient C_L:

    Y_d = −q (U_0 + |v|) v,        N_d = −q (U_0 l²/12 + l³/32 |r|) r,   q = ½ ρ C_L S_L

(strip theory for pure sway and pure yaw; the cross terms, zero for the linear part of a
centred strip, are dropped for the quadratic one). U_0 sets the linear part: it equals
the quadratic one at a cross-flow of U_0. The linearised sway–yaw motion about a straight
course at speed u is stable while q²U_0² l²/12 > (m_b − X_am)(X_am − Y_am)·u²
(u < 0.45 m/s at the defaults), before the tail's own damping.

Eq. (22)–(24) are a rigid body's equations at its centre of mass G (no x_g terms), which
``SwimParams.center_of_mass_ahead_m`` (x_g) puts ahead of the tail's base (joint 1, the
rig's origin): the tail's base moves through the water at (u, v − x_g·r) (``rig_flow``).

Two forms of the same equations:

* ``SwimDynamics`` (continuous state) integrates them for a body driven by measured forces:
  the rig in the loop, and a tethered run's thrust after the run (``simulate_swim``).
* The simulated free swimmer (``station.add_swimmer``) is the tail on a forebody in the
  MultibodyPlant: the forebody, at G, carries m_b − X_am and J_bz − N_am as rigid inertia on
  a planar base joint (x, y, ψ), so the plant integrates eq. (22)–(24) for the whole
  swimmer — the tail's links carried by the body, their swing pushing it back, every
  fictitious force of the turning body on them included. ``forebody_loads`` adds what a
  rigid body cannot carry (eq. 28's drag, the damping, the sway added mass beyond X_am) and
  ``base_generalized_force`` moves the water's resultant on the tail to G. (A welded tail
  that only sent its momentum's rate to a separate body model left out those fictitious
  forces — several newtons at the recoil's yaw accelerations — and swam backwards with sway
  and yaw free.)

Table 3.4's N_am is printed with the opposite sign to X_am and Y_am (added inertia
reducing J_bz); ``SwimParams`` takes it with the added-mass sign, −1.0413e−4 kg·m².
"""

import math
from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from fishdrake.hydrodynamics import WATER_DENSITY_KG_M3
from fishdrake.tail_design import TAIL_LENGTH_M, TOTAL_MASS_KG


@dataclass
class SwimParams:
    """Table 3.4's constants and the body mass the thesis does not list."""

    # m_b: not in Table 3.4; the built tail's 1.1876 kg (Table 4.1) as the body ahead of the
    # tail (the free swimmer's forebody; the tail's own links come on top of it).
    body_mass_kg: float = TOTAL_MASS_KG
    X_am_kg: float = -0.0621
    Y_am_kg: float = -0.2299
    N_am_kg_m2: float = -1.0413e-4  # Table 3.4's magnitude with the added-mass sign (module docstring)
    J_bz_kg_m2: float = 5.0797e-4
    drag_coefficient: float = 0.09  # C_D of an ellipsoid
    reference_area_m2: float = 0.0102  # S_A
    water_density_kg_m3: float = WATER_DENSITY_KG_M3
    # Sway and yaw damping (module docstring); cross_flow_cd = 0 is the thesis's model.
    cross_flow_cd: float = 1.0
    lateral_area_m2: float = math.pi / 4 * TAIL_LENGTH_M * math.sqrt(4 * 0.0102 / math.pi)  # outline of eq. (28)'s ellipsoid
    lateral_length_m: float = TAIL_LENGTH_M  # the body ahead of the tail: half the 505 mm fish
    linear_damping_speed_m_s: float = 0.25  # U_0: about Table 5.1's trevally speed
    # Where eq. (22)-(24) hold: the body's centre of mass, this far ahead of the tail's base
    # (joint 1) [m]; the thesis does not say. The middle of the body ahead of the tail.
    center_of_mass_ahead_m: float = TAIL_LENGTH_M / 2

    def __post_init__(self):
        for name, value in (("body_mass_kg", self.body_mass_kg), ("drag_coefficient", self.drag_coefficient),
                            ("reference_area_m2", self.reference_area_m2),
                            ("water_density_kg_m3", self.water_density_kg_m3)):
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")
        for name, value in (("cross_flow_cd", self.cross_flow_cd), ("center_of_mass_ahead_m", self.center_of_mass_ahead_m),
                            ("linear_damping_speed_m_s", self.linear_damping_speed_m_s)):
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be finite and ≥ 0, got {value!r}")
        for name, value in (("lateral_area_m2", self.lateral_area_m2), ("lateral_length_m", self.lateral_length_m)):
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")
        for name, value in (("m_b − X_am", self.surge_mass), ("m_b − Y_am", self.sway_mass),
                            ("J_bz − N_am", self.yaw_inertia)):
            if value <= 0:
                raise ValueError(f"{name} = {value!r} must be > 0 for the swim dynamics to be well posed")

    @property
    def surge_mass(self):
        return self.body_mass_kg - self.X_am_kg

    @property
    def sway_mass(self):
        return self.body_mass_kg - self.Y_am_kg

    @property
    def yaw_inertia(self):
        return self.J_bz_kg_m2 - self.N_am_kg_m2

    @property
    def drag_factor(self):
        """½ ρ C_D S_A [kg/m]: F_D = drag_factor · u|u|."""
        return 0.5 * self.water_density_kg_m3 * self.drag_coefficient * self.reference_area_m2

    @property
    def damping_coefficients(self):
        """(Y_v [N·s/m], Y_vv [kg/m], N_r [N·m·s], N_rr [kg·m²]) of ``lateral_damping``:
        Y_d = −(Y_v + Y_vv|v|) v, N_d = −(N_r + N_rr|r|) r."""
        q = 0.5 * self.water_density_kg_m3 * self.cross_flow_cd * self.lateral_area_m2
        l, u0 = self.lateral_length_m, self.linear_damping_speed_m_s
        return q * u0, q, q * u0 * l * l / 12.0, q * l**3 / 32.0


def body_drag(u, params):
    """F_D of eq. (28) [N], signed like u."""
    return params.drag_factor * u * np.abs(u)


def steady_speed(thrust_n, params):
    """Forward speed at which eq. (28)'s drag balances a constant thrust: √(2T/(ρ C_D S_A))."""
    thrust_n = np.asarray(thrust_n, dtype=float)
    return np.sign(thrust_n) * np.sqrt(np.abs(thrust_n) / params.drag_factor)


def periodic_surge(thrust_n, period_s, params, tolerance_m_s=1e-9, max_iterations=30):
    """The periodic steady surge u(t) of eq. (22) with v = r = 0, (m_b − X_am) u̇ = F(t) −
    ½ρ C_D S_A u|u|, under a periodic thrust F sampled at K uniform instants of one period
    ``thrust_n`` (K,) [N] (a periodic first-order hold through them, as ``simulate_swim``
    feeds a recorded thrust). When F swings (a rig's load cell carries the links' momentum
    change, many times its mean), the mean speed falls below ``steady_speed`` of the mean
    thrust: the drag is convex in u. Integrated with classical RK4 at K steps per period; the periodic start u₀ (the period's
    map P(u₀) = u₀) is found by the secant method from the steady speed of the mean (P is
    smooth and its slope is exp(−∫2k|u|/m dt) < 1, so the root is unique), to within
    ``tolerance_m_s``. Returns u (K,) [m/s] at the sample instants."""
    force = np.asarray(thrust_n, dtype=float).ravel()
    k = force.size
    if k < 2 or not np.all(np.isfinite(force)):
        raise ValueError(f"periodic_surge needs ≥ 2 finite thrust samples, got {force!r}")
    if not np.isfinite(period_s) or period_s <= 0:
        raise ValueError(f"period_s = {period_s!r} must be finite and > 0")
    h, mass, drag = period_s / k, params.surge_mass, params.drag_factor
    half = 0.5 * (force + np.roll(force, -1))  # the hold at each step's middle

    def rate(u, f):
        return (f - drag * u * abs(u)) / mass

    def one_period(u, out=None):
        for i in range(k):
            if out is not None:
                out[i] = u
            f0, fm, f1 = force[i], half[i], force[(i + 1) % k]
            k1 = rate(u, f0)
            k2 = rate(u + 0.5 * h * k1, fm)
            k3 = rate(u + 0.5 * h * k2, fm)
            k4 = rate(u + h * k3, f1)
            u = u + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        return u

    a = float(steady_speed(force.mean(), params))
    b = a + max(1e-3, 1e-2 * abs(a))
    ga, gb = one_period(a) - a, one_period(b) - b
    for _ in range(int(max_iterations)):
        if abs(gb) <= tolerance_m_s or gb == ga:
            break
        a, b, ga = b, b - gb * (b - a) / (gb - ga), gb
        gb = one_period(b) - b
    if abs(gb) > tolerance_m_s:
        raise RuntimeError(f"periodic_surge: no periodic speed within {tolerance_m_s:g} m/s after "
                           f"{max_iterations} secant steps (last miss {gb:.3g} m/s)")
    out = np.empty(k)
    one_period(b, out)
    return out


def thrust_for_speed(speed_m_s, params):
    """The constant thrust that holds ``speed_m_s`` against eq. (28)'s drag [N]."""
    return params.drag_factor * np.asarray(speed_m_s) ** 2


def lateral_damping(v, r, params):
    """(Y_d [N], N_d [N·m]): the body's sway force and yaw moment of cross-flow damping
    (module docstring), each opposing its own rate, so they never add energy."""
    y_v, y_vv, n_r, n_rr = params.damping_coefficients
    return -(y_v + y_vv * abs(v)) * v, -(n_r + n_rr * abs(r)) * r


def moment_about_center_of_mass(force_y, moment_z, params):
    """The tail's yaw moment about the body's centre of mass [N·m] from its lateral force
    F_cy [N] and its moment M_hz about joint 1 [N·m]: joint 1 lies x_g behind G."""
    return moment_z - params.center_of_mass_ahead_m * force_y


def rig_flow(state, params):
    """The water's velocity relative to the tail's base in the rig frame (x from head to
    tail, y = −y_body) [m/s]: the base (joint 1) moves at (u, v − x_g·r) in the body frame."""
    return state[3], state[4] - params.center_of_mass_ahead_m * state[5]


def swim_derivatives(state, force_x, force_y, moment_z, params, cos=math.cos, sin=math.sin):
    """ṡ of eq. (22)–(28) for s = (x, y, ψ, u, v, r) of the centre of mass and the tail's
    F_cx, F_cy and M_hz about joint 1 (``moment_about_center_of_mass``), with the body's
    sway and yaw damping (``lateral_damping``).

    One sample in plain floats (the integrator's hot path); with ``pydrake.symbolic``'s
    ``cos`` and ``sin`` the same lines build the symbolic dynamics of
    ``symbolic_swim_dynamics``."""
    _, _, psi, u, v, r = state
    surge_mass, sway_mass = params.surge_mass, params.sway_mass
    sway_damping, yaw_damping = lateral_damping(v, r, params)
    moment = moment_about_center_of_mass(force_y, moment_z, params)
    u_dot = (sway_mass * v * r + force_x - params.drag_factor * u * abs(u)) / surge_mass
    v_dot = (-surge_mass * u * r + force_y + sway_damping) / sway_mass
    r_dot = ((params.Y_am_kg - params.X_am_kg) * u * v + moment + yaw_damping) / params.yaw_inertia
    c, s = cos(psi), sin(psi)
    return np.array([u * c - v * s, u * s + v * c, r, u_dot, v_dot, r_dot])


def base_swim_state(q_base, v_base):
    """The swim state s = (x, y, ψ, u, v, r) of the body's centre of mass G from the
    free swimmer's base joint in the plant (``station``): a ``PlanarJoint`` (q = x, y, ψ in
    W; v = ẋ, ẏ, ψ̇ in W) or, surge only, a ``PrismaticJoint`` along x (q = x, v = ẋ). The
    body-frame velocities are the world's turned by −ψ."""
    if len(q_base) == 1:
        return [q_base[0], 0.0, 0.0, v_base[0], 0.0, 0.0]
    x, y, psi = q_base
    xd, yd, r = v_base
    c, s = math.cos(psi), math.sin(psi)
    return [x, y, psi, c * xd + s * yd, c * yd - s * xd, r]


def forebody_loads(state, sway_acceleration, params):
    """The water's loads on the body ahead of the tail, in the body frame at G: (F_x [N],
    F_y [N], M_z [N·m]) for s = (x, y, ψ, u, v, r) and the sway acceleration v̇ [m/s²].

    Eq. (28)'s drag on u, the sway and yaw damping (``lateral_damping``), and the part of
    the added mass that a rigid body cannot carry. The plant's forebody carries
    m_b − X_am in every direction and J_bz − N_am in yaw as rigid inertia, which gives
    eq. (22)–(24)'s left sides and their m·v·r, m·u·r terms for that mass; the rest of
    eq. (22)–(24) is the sway excess ΔY = Y_am − X_am (< 0):

        F_x = −ΔY·v·r − ½ρ C_D S_A u|u|,   F_y = ΔY·v̇ + Y_d(v),   M_z = ΔY·u·v + N_d(r)

    (the last is the Munk moment). v̇ is the step's previous acceleration (explicit, first
    order: |ΔY| is 7 % of the swimmer's sway inertia, so the lag is stable)."""
    _, _, _, u, v, r = state
    excess = params.Y_am_kg - params.X_am_kg
    sway_damping, yaw_damping = lateral_damping(v, r, params)
    return (-excess * v * r - params.drag_factor * u * abs(u), excess * sway_acceleration + sway_damping,
            excess * u * v + yaw_damping)


def base_generalized_force(state, tail_resultant, forebody, params):
    """The generalized force (F_x, F_y [N] in W, M_z [N·m] about G) on the free swimmer's
    planar base joint from the water's resultant on the tail ``tail_resultant`` (F_x, F_y,
    M_z about joint 1, in the rig frame of ``TailHydrodynamics``: x from head to tail, y =
    −y_body, so the rig is the body frame turned by π) and the forebody's loads
    ``forebody`` (``forebody_loads``, body frame at G). Joint 1 lies x_g behind G."""
    psi = state[2]
    c, s = math.cos(psi), math.sin(psi)
    fx_rig, fy_rig, mz = tail_resultant
    fx, fy = -(c * fx_rig - s * fy_rig), -(s * fx_rig + c * fy_rig)  # the rig's axes in W: −(cos ψ, sin ψ), …
    dx, dy = -params.center_of_mass_ahead_m * c, -params.center_of_mass_ahead_m * s  # joint 1 from G, in W
    body_x, body_y, body_z = forebody
    return (fx + c * body_x - s * body_y, fy + s * body_x + c * body_y, mz + dx * fy - dy * fx + body_z)


def symbolic_swim_dynamics(params):
    """Eq. (22)–(28) driven by the thrust alone (F_cy = M_hz = 0, the tethered case) as
    Drake's C++ ``SymbolicVectorSystem``: input F_cx [N], state and output
    s = (x, y, ψ, u, v, r). The expressions come from ``swim_derivatives`` itself, so they
    are the Python ``SwimDynamics``' equations; the simulator evaluates them without a
    Python call per derivative (about 3× faster after a tethered run)."""
    from pydrake.symbolic import MakeVectorVariable, Variable
    from pydrake.symbolic import cos as symbolic_cos
    from pydrake.symbolic import sin as symbolic_sin
    from pydrake.systems.primitives import SymbolicVectorSystem

    state = MakeVectorVariable(6, "s")
    thrust = Variable("F_cx")
    dynamics = swim_derivatives(state, thrust, 0.0, 0.0, params, symbolic_cos, symbolic_sin)
    return SymbolicVectorSystem(state=state, input=[thrust], dynamics=dynamics, output=state)


class SwimDynamics(LeafSystem):
    """Rigid-body surge–sway–yaw dynamics with added mass, thesis eq. (22)–(28).

    .. pydrake_system::

        name: SwimDynamics
        input_ports:
        - thrust
        - lateral_force (optional)
        - yaw_moment (optional)
        output_ports:
        - state
        - forward_speed
        - flow_velocity
        - yaw_rate

    Inputs: ``thrust`` F_cx [N] along the body's forward axis (the tail's thrust);
    ``lateral_force`` F_cy [N] and ``yaw_moment`` M_hz [N·m] default to zero when
    unconnected (the thesis neglects them, §3.2.3). A force that is not finite (the rig's
    load cell before its first sample) counts as zero.
    Outputs: ``state`` (x, y, ψ, u, v, r); ``forward_speed`` u [m/s];
    ``flow_velocity`` (2) the water's velocity relative to the tail's base in the rig frame
    (x from head to tail, y = −y_body): (u, v − x_g·r) [m/s] (``rig_flow``), for the tail's
    hydrodynamics; ``yaw_moment`` is about joint 1;
    ``yaw_rate`` r [rad/s] (z is shared by the body and rig frames).
    Continuous state, so the simulator's integrator advances it.
    """

    def __init__(self, params=None, initial_state=None):
        super().__init__()
        self.params = SwimParams() if params is None else params
        initial = np.zeros(6) if initial_state is None else np.asarray(initial_state, dtype=float)
        if initial.shape != (6,) or not np.all(np.isfinite(initial)):
            raise ValueError(f"initial_state must be 6 finite numbers (x, y, ψ, u, v, r), got {initial_state!r}")
        self._state_index = self.DeclareContinuousState(BasicVector(initial), 3, 3, 0)
        self._thrust = self.DeclareVectorInputPort("thrust", 1)
        self._lateral = self.DeclareVectorInputPort("lateral_force", 1)
        self._moment = self.DeclareVectorInputPort("yaw_moment", 1)
        self.DeclareStateOutputPort("state", self._state_index)
        self.DeclareVectorOutputPort("forward_speed", 1, self._calc_speed,
                                     prerequisites_of_calc={self.xc_ticket()})
        self.DeclareVectorOutputPort("flow_velocity", 2, self._calc_flow,
                                     prerequisites_of_calc={self.xc_ticket()})
        self.DeclareVectorOutputPort("yaw_rate", 1,
                                     lambda c, o: o.SetAtIndex(0, c.get_continuous_state_vector().GetAtIndex(5)),
                                     prerequisites_of_calc={self.xc_ticket()})

    @staticmethod
    def _force(port, context):
        # Unconnected → 0; not finite (the rig's load cell before its first sample) → 0,
        # so a missing measurement neither poisons the state nor stalls an integrator.
        if not port.HasValue(context):
            return 0.0
        value = port.Eval(context)[0]
        return value if math.isfinite(value) else 0.0

    def DoCalcTimeDerivatives(self, context, derivatives):
        """The state's time derivative from ``swim_derivatives`` (eq. 22–28) with the thrust,
        lateral force and yaw moment inputs (unconnected: zero)."""
        state = context.get_continuous_state_vector().CopyToVector()
        ds = swim_derivatives(state, self._force(self._thrust, context), self._force(self._lateral, context),
                              self._force(self._moment, context), self.params)
        derivatives.get_mutable_vector().SetFromVector(ds)

    def _calc_speed(self, context, output):
        output.SetAtIndex(0, context.get_continuous_state_vector().GetAtIndex(3))

    def _calc_flow(self, context, output):
        output.SetFromVector(rig_flow(context.get_continuous_state_vector().CopyToVector(), self.params))


def _surge_only_on_samples(times_s, initial, sample_times_s, step_s):
    """Whether ``simulate_swim`` may take its compiled surge-only path: the body starts
    with no sway, yaw or heading (the thrust alone then keeps them zero), the state is
    asked at the thrust's own sample times, one integrator step per sample interval."""
    if np.any(initial[[1, 2, 4, 5]] != 0.0) or sample_times_s.shape != times_s.shape:
        return False
    spacing = np.diff(times_s)
    return bool(np.array_equal(sample_times_s, times_s) and np.all(spacing <= step_s * (1 + 1e-9)))


def simulate_swim(params, times_s, thrust_n, initial_state, sample_times_s, step_s=None):
    """Integrates the swim dynamics alone, fed by a recorded thrust F_cx(t) (a first-order
    hold through the samples, Drake's ``TrajectorySource``), and returns the state at
    ``sample_times_s`` (samples, 6). For a tethered tail, whose motion never depends on
    the swim state, these are the in-loop ``SwimDynamics``' equations (as
    ``symbolic_swim_dynamics``), integrated after the tail's run.

    Integrator: Drake's third-order Runge–Kutta at a fixed step, by default the thrust's
    sample spacing (``step_s``), so each step sees one linear piece of the hold. The body
    responds on a time scale m/(2 k u) of seconds, against a step of milliseconds:
    ``tests/test_swim_dynamics.py`` holds it to the closed-form tanh response and to a
    tight reference. (An error-controlled integrator at 10⁻⁷ took 3× the derivative
    evaluations for the same figures: the hold's kinks at every sample cap its steps.)"""
    from pydrake.systems.analysis import ApplySimulatorConfig, Simulator, SimulatorConfig
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import LogVectorOutput, TrajectorySource
    from pydrake.trajectories import PiecewisePolynomial

    times_s = np.asarray(times_s, dtype=float)
    thrust_n = np.asarray(thrust_n, dtype=float).reshape(1, -1)
    thrust_n = np.where(np.isfinite(thrust_n), thrust_n, 0.0)  # a missing sample counts as zero, as in SwimDynamics
    initial = np.asarray(initial_state, dtype=float)
    if initial.shape != (6,) or not np.all(np.isfinite(initial)):
        raise ValueError(f"initial_state must be 6 finite numbers (x, y, ψ, u, v, r), got {initial_state!r}")
    sample_times_s = np.asarray(sample_times_s, dtype=float)
    if times_s.size < 2 or thrust_n.shape[1] != times_s.size:
        raise ValueError(f"simulate_swim needs ≥ 2 thrust samples with one time each, got {times_s.size} times "
                         f"and {thrust_n.shape[1]} samples")
    if step_s is None:
        step_s = float(np.min(np.diff(times_s)))
    if not np.isfinite(step_s) or step_s <= 0:
        raise ValueError(f"simulate_swim: step_s = {step_s!r} must be finite and > 0 s (the thrust's times must "
                         "increase)")
    if _surge_only_on_samples(times_s, initial, sample_times_s, step_s):
        # The tethered case after a run: the same equations and integrator, compiled
        # (``loads_kernel.surge_on_hold_rk3``; 25 ms → 0.1 ms for a 20 s log at 10 ms).
        from fishdrake.loads_kernel import surge_on_hold_rk3

        surge = np.empty((times_s.size, 2))
        surge_on_hold_rk3(times_s, np.ascontiguousarray(thrust_n[0]), initial[0], initial[3], params.surge_mass,
                          params.drag_factor, surge)
        states = np.zeros((times_s.size, 6))
        states[:, 0], states[:, 3] = surge[:, 0], surge[:, 1]
        return states
    builder = DiagramBuilder()
    source = builder.AddSystem(TrajectorySource(PiecewisePolynomial.FirstOrderHold(times_s, thrust_n)))
    swim = builder.AddSystem(symbolic_swim_dynamics(params))
    builder.Connect(source.get_output_port(), swim.get_input_port())
    # A grid that starts at 0 and is uniform is logged by Drake's VectorLogSink in the same
    # run; any other set of times is stepped to one by one.
    spacing = np.diff(sample_times_s)
    uniform = sample_times_s.size >= 2 and abs(sample_times_s[0]) < 1e-12 and spacing.min() > 0 and \
        np.allclose(sample_times_s, np.arange(sample_times_s.size) * spacing[0], rtol=0, atol=1e-9)
    if uniform:
        logger = LogVectorOutput(swim.get_output_port(), builder, float(spacing[0]))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    ApplySimulatorConfig(SimulatorConfig(integration_scheme="runge_kutta3", max_step_size=step_s,
                                         use_error_control=False), simulator)
    context = simulator.get_mutable_context()
    swim_context = swim.GetMyContextFromRoot(context)
    swim_context.SetContinuousState(initial)
    if uniform:  # one AdvanceTo; the C++ logger samples the state on the grid
        simulator.AdvanceTo(sample_times_s[-1])
        log = logger.FindLog(context)
        if log.num_samples() == sample_times_s.size:
            return log.data().T.copy()
        raise RuntimeError(f"simulate_swim: the logger kept {log.num_samples()} samples for a grid of "
                           f"{sample_times_s.size}")
    states = np.empty((sample_times_s.size, 6))
    for k, t in enumerate(sample_times_s):
        if t > context.get_time():
            simulator.AdvanceTo(t)
        states[k] = swim_context.get_continuous_state_vector().CopyToVector()
    return states
